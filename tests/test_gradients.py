"""Derivatives: forward and reverse against finite differences, implicit sinkage gradients.

Soil and wheel inputs are perturbed relatively (field * (1 + e)), so that a
finite-difference step is equally meaningful for c ~ 1e3 Pa and kx0 ~ 0.04 m,
and so that a field at its domain edge (lam = 0, c = 0) stays there.
Everything is checked in one batched function so that the expensive
compilations (primal, its JVP and its VJP) happen once, in a module fixture that
several tests, check_grads' among them, assert on.
"""

import jax
import jax.test_util
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj

REGOLITH = tj.soils.get("ishigami2006-regolith")
ALL_FIELDS = tuple(REGOLITH.as_dict())
#: The paper's fields; the extensions' (tj.Soil.EXTENSION_FIELDS; at their
#: defaults, lam_s on its upper bound) are checked by the tests at the end.
FIELDS = tuple(f for f in ALL_FIELDS if f not in tj.Soil.EXTENSION_FIELDS)

# Columns: slip, slip angle, lam, c, rho, and whether slip / slip angle may be
# perturbed. Rows: ordinary points and the edges s = 0, s = -1, beta = 0, lam = 0.
#   beta = 0 with c, rho > 0: F_y jumps there (bulldozing has sign(beta)), so
#   beta is not perturbed; with c = rho = 0 (last row) F_y is smooth at 0.
STATES = np.array(
    [
        # slip  beta  lam    c      rho   d_slip d_beta
        [0.3, 0.2, 0.9, 800.0, 1600.0, 1, 1],
        [0.0, 0.2, 0.9, 800.0, 1600.0, 1, 1],  # driving/braking switch
        [-1.0, 0.3, 0.9, 800.0, 1600.0, 0, 1],  # locked wheel
        [0.4, 0.0, 0.9, 800.0, 1600.0, 1, 0],  # beta = 0
        [0.5, -0.3, 0.0, 800.0, 1600.0, 1, 1],  # lam = 0
        [-0.4, 0.5, 0.9, 800.0, 1600.0, 1, 1],  # braking
        [0.3, 0.0, 0.9, 0.0, 0.0, 1, 1],  # beta = 0, no bulldozing
    ]
)
SLIP, BETA, LAM, COH, RHO, D_SLIP, D_BETA = (jnp.asarray(STATES[:, i]) for i in range(7))
N = len(STATES)


def _soil(scales):
    fields = {
        k: getattr(REGOLITH, k) * (1.0 + scales[k])
        if k in FIELDS
        else jnp.full(N, getattr(REGOLITH, k))
        for k in ALL_FIELDS
    }
    fields.update(
        lam=LAM * (1.0 + scales["lam"]),
        c=COH * (1.0 + scales["c"]),
        rho=RHO * (1.0 + scales["rho"]),
    )
    return jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(REGOLITH), [fields[k] for k in ALL_FIELDS]
    )


def _inputs(scales, d_slip, d_beta):
    wheel = tj.Wheel(radius=0.09 * (1 + scales["radius"]), width=0.11 * (1 + scales["width"]))
    return _soil(scales), wheel, SLIP + D_SLIP * d_slip, BETA + D_BETA * d_beta


def _zeros():
    return {k: jnp.zeros(()) for k in FIELDS + ("radius", "width", "load")}


def all_outputs(scales, d_slip, d_beta):
    soil, wheel, slip, beta = _inputs(scales, d_slip, d_beta)
    loaded = tj.wheel_forces(soil, wheel, 64.7 * (1 + scales["load"]), slip, beta)
    fixed_h = tj.forces_at_sinkage(soil, wheel, 0.015 * (1 + scales["load"]), slip, beta)
    return jnp.stack(
        [
            loaded.drawbar_pull,
            loaded.side_force,
            loaded.torque,
            loaded.sinkage * 1e3,
            fixed_h.drawbar_pull,
            fixed_h.side_force,
            fixed_h.normal_force,
            fixed_h.torque,
        ]
    )


def _basis(tree):
    """One-hot tangents of a pytree of arrays: (leaf index, element index, tangent)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    for i, leaf in enumerate(leaves):
        for j in np.ndindex(np.shape(leaf)):
            hot = [np.zeros(np.shape(x)) for x in leaves]
            hot[i][j] = 1.0
            yield i, j, jax.tree_util.tree_unflatten(treedef, [jnp.asarray(h) for h in hot])


def _jacobian_forward(f, args):
    """Jacobian of `f` at `args` column by column, one `jax.jvp` per input element.

    As `jax.jacfwd`, but through the very function `jax.jvp(f, ...)` that
    `jax.test_util.check_grads` differentiates, so that both share one compiled
    JVP (jacfwd's batched JVP would be a second compilation of the same kernel).
    """
    out_shape = jax.eval_shape(f, *args).shape
    leaves, treedef = jax.tree_util.tree_flatten(args)
    jac = [np.zeros(out_shape + np.shape(x)) for x in leaves]
    for i, j, tangent in _basis(args):
        _, column = jax.jvp(f, args, tuple(tangent))
        jac[i][(...,) + j] = np.asarray(column)
    return jax.tree_util.tree_unflatten(treedef, jac)


def _jacobian_reverse(f, args):
    """Jacobian of `f` at `args` row by row, one call of `jax.vjp`'s function per output
    element (as `jax.jacrev`, sharing check_grads' compiled VJP)."""
    out, vjp = jax.vjp(f, *args)
    leaves, treedef = jax.tree_util.tree_flatten(args)
    jac = [np.zeros(out.shape + np.shape(x)) for x in leaves]
    for k in np.ndindex(out.shape):
        row = jax.tree_util.tree_leaves(vjp(jnp.zeros(out.shape).at[k].set(1.0)))
        for i, r in enumerate(row):
            jac[i][k] = np.asarray(r)
    return jax.tree_util.tree_unflatten(treedef, jac)


@pytest.fixture(scope="module")
def jacobians():
    """all_outputs (compiled) at the states, and its Jacobians in forward and in reverse
    mode, through the compiled JVP and VJP that check_grads uses (compiled once)."""
    args = (_zeros(), jnp.zeros(N), jnp.zeros(N))
    primal = jax.jit(all_outputs)
    return primal, args, _jacobian_forward(primal, args), _jacobian_reverse(primal, args)


def _directional(jac, tangent):
    """J t for a Jacobian pytree (output (8, N) x each argument) and a tangent pytree."""
    leaves = jax.tree_util.tree_leaves(tangent)
    blocks = jax.tree_util.tree_leaves(jac)
    return sum(
        np.tensordot(np.asarray(j), np.asarray(t), axes=np.ndim(t)) for j, t in zip(blocks, leaves)
    )


def test_forward_and_reverse_match_finite_differences(jacobians):
    """jacfwd and jacrev against central differences along random directions (as
    jax.test_util.check_grads does: eps 1e-6, rtol = atol = 2e-5), and each other."""
    primal, args, fwd, rev = jacobians
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(3):
        t = jax.tree_util.tree_map(lambda x: rng.standard_normal(np.shape(x)), args)
        up = jax.tree_util.tree_map(lambda x, d: x + eps * d, args, t)
        dn = jax.tree_util.tree_map(lambda x, d: x - eps * d, args, t)
        fd = (np.asarray(primal(*up)) - np.asarray(primal(*dn))) / (2 * eps)
        np.testing.assert_allclose(_directional(fwd, t), fd, rtol=2e-5, atol=2e-5)
        np.testing.assert_allclose(_directional(rev, t), fd, rtol=2e-5, atol=2e-5)
    for a, b in zip(jax.tree_util.tree_leaves(fwd), jax.tree_util.tree_leaves(rev)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-9)


def test_side_force_derivative_at_zero_slip_angle_is_the_shear_stiffness(jacobians):
    # Row 6: beta = 0 without bulldozing. The sign/abs form of Janosi's law
    # would give 0 here; the true derivative is positive.
    _, _, fwd, _ = jacobians
    d_side_d_beta = np.asarray(fwd[2])[1]  # (state, d_beta)
    assert float(d_side_d_beta[6, 6]) > 0
    assert np.all(np.isfinite(d_side_d_beta))


def test_gradients_finite_at_edges(jacobians):
    """Every input, including lam at lam = 0 and slip at s = -1, has a finite derivative,
    forward and reverse. (Where an edge row's input is held, d_slip or d_beta = 0, its
    column is 0 * derivative: NaN if the derivative were not finite.)"""
    _, _, fwd, rev = jacobians
    for leaf in jax.tree_util.tree_leaves((fwd, rev)):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_check_grads_at_the_default_level(jacobians):
    """jax.test_util.check_grads itself (order 1, forward and reverse, its own
    tolerances) on the loaded wheel's and the fixed-sinkage forces as functions of
    every soil field, the wheel, the load, the slip and the slip angle, at the states
    above (driving, braking, s = 0, s = -1, beta = 0, lam = 0). It differentiates the
    fixture's compiled function, so it shares its compiled JVP and VJP."""
    primal, args, _, _ = jacobians
    # Step 1e-6 (as the test above), not check_grads' 1e-4: the last state sits at
    # beta = 0, where F_y is smooth but its second derivative jumps, so central
    # differences there are off by O(step): 2.5e-4 relative at 1e-4, beyond the
    # tolerance; 2.5e-6 at 1e-6.
    jax.test_util.check_grads(primal, args, order=1, modes=("fwd", "rev"), eps=1e-6)


#: Inputs of the sinkage check: all_outputs' perturbation scales (relative) and the slip.
SINKAGE_PARAMS = ("load", "slip", "c", "phi", "n", "width", "kphi", "kx0", "lam")
SINKAGE_ROW = 3  # all_outputs' row of the load-solved sinkage (mm)


def test_implicit_sinkage_gradient_matches_finite_difference(jacobians):
    """dh/dp from the implicit function theorem vs central differences, at state 0
    (slip 0.3, slip angle 0.2, the paper's soil and wheel, 64.7 N).

    The derivatives are the fixture's forward and reverse Jacobians of the sinkage;
    the differences are of the fixture's compiled function, each input moved alone.
    Steps are 1e-4 relative: small enough for truncation (~1e-8) and large
    enough that the solver's 1e-13 convergence is not amplified.
    """
    primal, args, fwd, rev = jacobians
    slip_step = 1e-4 * float(SLIP[0])
    for name in SINKAGE_PARAMS:
        if name == "slip":
            derivs = [np.asarray(j[1])[SINKAGE_ROW, 0, 0] for j in (fwd, rev)]
            step = slip_step
            e = jnp.zeros(N).at[0].set(step)
            up, down = (args[0], e, args[2]), (args[0], -e, args[2])
        else:
            derivs = [np.asarray(j[0][name])[SINKAGE_ROW, 0] for j in (fwd, rev)]
            step = 1e-4  # relative: the scales multiply the fields (1 + scale)
            # The zeros' own type (not a weak Python scalar): no new compilation.
            moved = lambda h, name=name: dict(args[0], **{name: args[0][name] + h})
            up, down = (moved(step), *args[1:]), (moved(-step), *args[1:])
        fd = (float(primal(*up)[SINKAGE_ROW, 0]) - float(primal(*down)[SINKAGE_ROW, 0])) / (
            2 * step
        )
        assert derivs[0] == pytest.approx(derivs[1], rel=1e-10), name  # forward = reverse
        assert derivs[0] == pytest.approx(fd, rel=1e-6), name


def test_second_derivatives_match_differences_of_the_gradient():
    """The Hessian of drawbar pulls and sinkages with respect to (n, phi), through both
    implicit rules (the sinkage's root, then the forces at it), against central
    differences of the compiled gradient: each rule must see the root move with the
    parameters when it is differentiated again. Step 1e-5 in n and phi (truncation
    ~1e-10 relative), tolerance 1e-6 of the Hessian's largest entry (measured 1.8e-8)."""
    wheel = tj.Wheel(0.09, 0.11)
    load, slip, beta = jnp.array([40.0, 60.0]), jnp.array([0.3, -0.5]), jnp.array([0.2, 0.0])

    def objective(p):
        out = tj.kernels.wheel_forces(REGOLITH.replace(n=p[0], phi=p[1]), wheel, load, slip, beta)
        return jnp.sum(out.drawbar_pull * jnp.array([1.0, 0.7])) + 100.0 * jnp.sum(out.sinkage)

    p0 = jnp.array([float(REGOLITH.n), float(REGOLITH.phi)])
    hessian = np.asarray(jax.jit(jax.hessian(objective))(p0))
    grad = jax.jit(jax.grad(objective))
    step = 1e-5
    differences = np.stack(
        [(grad(p0 + step * e) - grad(p0 - step * e)) / (2 * step) for e in np.eye(2)], axis=1
    )
    assert np.all(np.isfinite(hessian))
    assert np.max(np.abs(hessian - differences)) <= 1e-6 * np.max(np.abs(differences))


# --------------------------------------------------------------------------
# Extensions (issue 12): slip-sinkage n1, skid reversal, grousers, skid-sinkage,
# front bulldozing.

EXT_SOIL = REGOLITH.replace(
    n1=0.3, skid_transition=0.7, lam_s=0.6, n1_skid=0.4, front_bulldozing=1.5
)
EXT_SLIPS = jnp.array([0.4, 0.0, -0.5, -1.0, -0.05])  # s = 0 and s = -1 are the edges
EXT_PARAMS = (
    "n1",
    "skid_transition",
    "lam_s",
    "grouser_height",
    "slip",
    "load",
    "n1_skid",
    "front_bulldozing",
)


def _ext_outputs(p, slip, grouser_count):
    soil = EXT_SOIL.replace(
        n1=p[0], skid_transition=p[1], lam_s=p[2], n1_skid=p[6], front_bulldozing=p[7]
    )
    wheel = tj.Wheel(radius=0.09, width=0.11, grouser_height=p[3], grouser_count=grouser_count)
    out = tj.wheel_forces(soil, wheel, p[5], slip + p[4], 0.2)
    return jnp.stack([out.drawbar_pull, out.side_force, out.torque, out.sinkage * 1e3])


@pytest.fixture(scope="module")
def ext_derivatives():
    """Compiled primal, jacfwd and jacrev of `_ext_outputs` (the grouser count traced, so
    the extension point and the defaults share them)."""
    return (
        jax.jit(_ext_outputs),
        jax.jit(jax.jacfwd(_ext_outputs)),
        jax.jit(jax.jacrev(_ext_outputs)),
    )


def test_extension_gradients_match_finite_differences(ext_derivatives):
    """d(forces)/d(n1, skid_transition, lam_s, grouser_height, slip, load) vs central
    differences, at driving, s = 0, braking and the locked wheel (slip not perturbed
    there: s = -1 is the end of the domain)."""
    f, jacfwd, jacrev = ext_derivatives
    p0 = np.array([0.3, 0.7, 0.6, 0.008, 0.0, 64.7, 0.4, 1.5])
    count = jnp.asarray(12.0)
    jac = np.asarray(jacfwd(jnp.asarray(p0), EXT_SLIPS, count))
    rev = np.asarray(jacrev(jnp.asarray(p0), EXT_SLIPS, count))
    np.testing.assert_allclose(jac, rev, rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(jac))
    for i, name in enumerate(EXT_PARAMS):
        step = 1e-5 * max(abs(p0[i]), 1.0 if name == "slip" else 1e-3)
        up, down = p0.copy(), p0.copy()
        up[i] += step
        down[i] -= step
        fd = (np.asarray(f(up, EXT_SLIPS, count)) - np.asarray(f(down, EXT_SLIPS, count))) / (
            2 * step
        )
        cols = slice(None) if name != "slip" else slice(0, 3)  # not across s = -1
        scale = np.max(np.abs(fd[:, cols])) + 1e-9
        np.testing.assert_allclose(jac[:, cols, i], fd[:, cols], atol=2e-5 * scale, err_msg=name)


def test_extension_gradients_finite_at_defaults_and_edges(ext_derivatives):
    """At the defaults (n1 = 0, skid_transition = 0, lam_s = 1, n1_skid = 0,
    front_bulldozing = 0, no grousers: height and count 0), s = 0 and s = -1 the
    derivatives with respect to every new field, the slip and the load are finite,
    forward and reverse."""
    _, jacfwd, jacrev = ext_derivatives
    defaults = jnp.array([0.0, 0.0, 1.0, 0.0, 0.0, 64.7, 0.0, 0.0])
    for jac in (jacfwd, jacrev):
        assert np.all(np.isfinite(np.asarray(jac(defaults, EXT_SLIPS, jnp.asarray(0.0)))))
