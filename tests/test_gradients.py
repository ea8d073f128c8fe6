"""Derivatives: check_grads (forward and reverse) and implicit sinkage gradients.

Soil and wheel inputs are perturbed relatively (field * (1 + e)), so that a
finite-difference step is equally meaningful for c ~ 1e3 Pa and kx0 ~ 0.04 m,
and so that a field at its domain edge (lam = 0, c = 0) stays there.
Everything is checked in one batched function so that the expensive
compilations (primal, JVP, VJP) happen once.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import terrajax as tj

REGOLITH = tj.soils.get("ishigami2006-regolith")
FIELDS = tuple(REGOLITH.as_dict())

# Columns: slip, slip angle, lam, c, rho, and whether slip / slip angle may be
# perturbed. Rows: ordinary points and the edges s = 0, s = -1, beta = 0, lam = 0.
#   beta = 0 with c, rho > 0: F_y jumps there (bulldozing has sign(beta)), so
#   beta is not perturbed; with c = rho = 0 (last row) F_y is smooth at 0.
STATES = np.array([
    # slip  beta  lam    c      rho   d_slip d_beta
    [0.3,   0.2,  0.9,  800.0, 1600.0, 1, 1],
    [0.0,   0.2,  0.9,  800.0, 1600.0, 1, 1],    # driving/braking switch
    [-1.0,  0.3,  0.9,  800.0, 1600.0, 0, 1],    # locked wheel
    [0.4,   0.0,  0.9,  800.0, 1600.0, 1, 0],    # beta = 0
    [0.5,  -0.3,  0.0,  800.0, 1600.0, 1, 1],    # lam = 0
    [-0.4,  0.5,  0.9,  800.0, 1600.0, 1, 1],    # braking
    [0.3,   0.0,  0.9,    0.0,    0.0, 1, 1],    # beta = 0, no bulldozing
])
SLIP, BETA, LAM, COH, RHO, D_SLIP, D_BETA = (jnp.asarray(STATES[:, i]) for i in range(7))
N = len(STATES)


def _soil(scales):
    fields = {k: getattr(REGOLITH, k) * (1.0 + scales[k]) for k in FIELDS}
    fields.update(lam=LAM * (1.0 + scales["lam"]), c=COH * (1.0 + scales["c"]),
                  rho=RHO * (1.0 + scales["rho"]))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(REGOLITH),
                                        [fields[k] for k in FIELDS])


def _inputs(scales, d_slip, d_beta):
    wheel = tj.Wheel(radius=0.09 * (1 + scales["radius"]), width=0.11 * (1 + scales["width"]))
    return _soil(scales), wheel, SLIP + D_SLIP * d_slip, BETA + D_BETA * d_beta


def _zeros():
    return {k: jnp.zeros(()) for k in FIELDS + ("radius", "width", "load")}


def all_outputs(scales, d_slip, d_beta):
    soil, wheel, slip, beta = _inputs(scales, d_slip, d_beta)
    loaded = tj.wheel_forces(soil, wheel, 64.7 * (1 + scales["load"]), slip, beta)
    fixed_h = tj.forces_at_sinkage(soil, wheel, 0.015 * (1 + scales["load"]), slip, beta)
    return jnp.stack([loaded.drawbar_pull, loaded.side_force, loaded.torque,
                      loaded.sinkage * 1e3, fixed_h.drawbar_pull, fixed_h.side_force,
                      fixed_h.normal_force, fixed_h.torque])


def test_check_grads_forward_and_reverse():
    check_grads(jax.jit(all_outputs), (_zeros(), jnp.zeros(N), jnp.zeros(N)), order=1,
                modes=("fwd", "rev"), eps=1e-6, rtol=2e-5, atol=2e-5)


def test_side_force_derivative_at_zero_slip_angle_is_the_shear_stiffness():
    # Row 6: beta = 0 without bulldozing. The sign/abs form of Janosi's law
    # would give 0 here; the true derivative is positive.
    grad = jax.jacfwd(lambda d: all_outputs(_zeros(), jnp.zeros(N), d)[1])(jnp.zeros(N))
    assert float(grad[6, 6]) > 0
    assert np.all(np.isfinite(np.asarray(grad)))


SINKAGE_PARAMS = ("load", "slip", "c", "phi", "n", "width", "kphi", "kx0", "lam")


def _sinkage(p):
    soil = REGOLITH.replace(c=p[2], phi=p[3], n=p[4], kphi=p[6], kx0=p[7], lam=p[8])
    return tj.wheel_forces(soil, tj.Wheel(radius=0.09, width=p[5]), p[0], p[1], 0.2).sinkage


def test_implicit_sinkage_gradient_matches_finite_difference():
    """dh/dp from the implicit function theorem vs central differences.

    Steps are 1e-4 relative: small enough for truncation (~1e-8) and large
    enough that the solver's 1e-13 convergence is not amplified.
    """
    p0 = np.array([64.7, 0.3, REGOLITH.c, REGOLITH.phi, REGOLITH.n, 0.11, REGOLITH.kphi,
                   REGOLITH.kx0, REGOLITH.lam])
    grad = np.asarray(jax.jit(jax.grad(_sinkage))(jnp.asarray(p0)))
    fwd = np.asarray(jax.jit(jax.jacfwd(_sinkage))(jnp.asarray(p0)))
    np.testing.assert_allclose(fwd, grad, rtol=1e-10)
    for i, name in enumerate(SINKAGE_PARAMS):
        step = 1e-4 * abs(p0[i])
        up, down = p0.copy(), p0.copy()
        up[i] += step
        down[i] -= step
        fd = (float(_sinkage(up)) - float(_sinkage(down))) / (2 * step)
        assert grad[i] == pytest.approx(fd, rel=1e-6), name


def test_gradients_finite_at_edges():
    """Every input, including lam at lam = 0 and slip at s = -1, has a finite gradient."""

    def total(scales, slip, beta):
        soil, wheel, _, _ = _inputs(scales, 0.0, 0.0)
        out = tj.wheel_forces(soil, wheel, 64.7 * (1 + scales["load"]), slip, beta)
        return jnp.sum(out.drawbar_pull + out.side_force + out.torque + out.sinkage)

    grads = jax.jit(jax.grad(total, argnums=(0, 1, 2)))(_zeros(), SLIP, BETA)
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(np.asarray(leaf)))
