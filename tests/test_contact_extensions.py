"""The wheel-model extensions (issue 12) against the independent reference.

Slip- and skid-sinkage, the Wong-Reece skid reversal, grousers and front
bulldozing, each against `tests/reference.py`, each default the paper model
exactly, and each switch changing only what it should.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
import terrajax as tj
from contact_cases import (
    DEFAULT_TOL,
    FLOAT32_TOL,
    FORCES,
    PAPER_WHEEL,
    REFERENCE_TOL,
    REGOLITH,
    random_states,
    reference_batch,
    scale_errors,
    stack,
)


def _extended_cases(count=60, seed=1212):
    """Random states with every extension switched on (some at its edges)."""
    rng = np.random.default_rng(seed)
    soils, slip, beta, radius, width = random_states(rng, count)
    for i, d in enumerate(soils):
        d.update(
            n1=rng.uniform(0, 0.6),
            skid_transition=[1.0, 0.0, rng.uniform(0, 1)][i % 3],
            lam_s=rng.uniform(0, 1),
            n1_skid=[0.0, rng.uniform(0, 1.2)][i % 2],
            front_bulldozing=[rng.uniform(0, 4), 0.0][(i // 2) % 2],
        )
    grouser = radius * rng.uniform(0, 0.15, count)
    grouser[::5] = 0.0
    sinkage = radius * np.exp(rng.uniform(np.log(0.003), np.log(0.6), count))
    theirs = [
        ref.forces_at_sinkage(d, r, b, h, s, a, grouser_height=g)
        for d, r, b, h, s, a, g in zip(soils, radius, width, sinkage, slip, beta, grouser)
    ]
    theirs = {k: np.array([o[k] for o in theirs]) for k in theirs[0]}
    theirs["scale"] = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    wheel = tj.Wheel(
        radius=radius,
        width=width,
        grouser_height=grouser,
        grouser_count=np.where(grouser > 0, 12.0, 0.0),
    )
    return stack(soils), wheel, sinkage, slip, beta, theirs


#: Measured limits with a skid reversal near a locked wheel (-1 < s < -0.9,
#: skid_transition > 0), where the shear layers at theta_f and on both sides of
#: theta_t get panels of their own (`terrajax._reversal`): worst seen on 2400
#: random such states with 1 + s log-uniform in [1e-8, 0.1] (scratch script of
#: session 23, the states of `_near_locked_reversals`): 1.8e-6 of the load at 8
#: nodes (8.5 % of the states beyond 1e-7), 5.9e-8 at 24 (26 % beyond 1e-10).
#: Before these panels: 8.2e-4 and 1.4e-5.
REVERSAL_NEAR_LOCKED_TOL = {tj.DEFAULT_NODES: 3e-6, tj.REFERENCE_NODES: 1e-7}


#: Light braking with a skid reversal (-0.9 < s < 0), where theta_t can lie
#: close to theta_f: worst seen on 1600 such states (s in [-0.9, 0], [-1, 1],
#: [-0.5, 0], [-0.01, 0]; session 24): 2.2e-6 of the load at 8 nodes (67
#: beyond 1e-7), 2.0e-9 at 24 (1 beyond 1e-10; 78 before front panel 1 was
#: graded there, `terrajax._rules.reversal_graded_rules`).
REVERSAL_LIGHT_BRAKING_TOL = {tj.DEFAULT_NODES: 3e-6, tj.REFERENCE_NODES: 1e-10}


def _near_locked_reversals(count, seed, near=(1e-8, 0.1)):
    """Braking with a skid reversal (skid_transition in [0.05, 1]), 1 + s
    log-uniform in `near` (next to a locked wheel by default), h / r
    log-uniform in [0.003, 0.6]."""
    rng = np.random.default_rng(seed)
    soils, _, beta, radius, width = random_states(rng, count)
    slip = -1.0 + np.exp(rng.uniform(*np.log(near), count))
    for d in soils:
        d["skid_transition"] = rng.uniform(0.05, 1.0)
    sinkage = radius * np.exp(rng.uniform(np.log(0.003), np.log(0.6), count))
    return soils, slip, beta, radius, width, sinkage


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, tj.REFERENCE_NODES])
def test_extensions_match_reference_float64(nodes):
    soil, wheel, sinkage, slip, beta, theirs = _extended_cases()
    ours = tj.forces_at_sinkage(soil, wheel, sinkage, slip, beta, nodes=nodes)
    hard = (np.asarray(soil.skid_transition) > 0) & (slip < -0.9) & (slip > -1)
    level = DEFAULT_TOL if nodes == tj.DEFAULT_NODES else REFERENCE_TOL
    tol = np.where(hard, REVERSAL_NEAR_LOCKED_TOL[nodes], level)
    for k, e in scale_errors(ours, theirs, wheel.radius, theirs["scale"]).items():
        assert np.all(e <= tol), (k, e.max(), int(np.argmax(e / tol)))


def test_extension_defaults_are_the_paper_model_exactly():
    rng = np.random.default_rng(7)
    soils, slip, beta, radius, width = random_states(rng, 64)
    sinkage = radius * rng.uniform(0.01, 0.5, 64)
    plain = {k: v for k, v in stack(soils).as_dict().items() if k not in tj.Soil.EXTENSION_FIELDS}
    paper = tj.Soil(**plain)
    explicit = paper.replace(  # lam_s idle: no grousers
        n1=0.0, skid_transition=0.0, lam_s=0.3, n1_skid=0.0, front_bulldozing=0.0
    )
    a = tj.forces_at_sinkage(paper, tj.Wheel(radius=radius, width=width), sinkage, slip, beta)
    b = tj.forces_at_sinkage(
        explicit, tj.Wheel(radius, width, grouser_height=0.0, grouser_count=0), sinkage, slip, beta
    )
    for k in FORCES:
        np.testing.assert_array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))
    # and each default reproduces the reference's paper model
    theirs = reference_batch(
        ref.forces_at_sinkage,
        [{k: v for k, v in d.items()} for d in soils],
        radius,
        width,
        sinkage,
        slip,
        beta,
    )
    scale = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    for k, e in scale_errors(b, theirs, radius, scale).items():
        assert e.max() <= DEFAULT_TOL, k


def test_extension_switches_change_what_they_should():
    # Skid reversal: driving untouched, braking changed; slip-sinkage: softer at |s| > 0;
    # grousers: more thrust when driving.
    wheel = PAPER_WHEEL
    g_wheel = tj.Wheel(0.09, 0.11, grouser_height=0.01, grouser_count=16)
    s = np.array([-0.6, 0.0, 0.4])
    base = tj.forces_at_sinkage(REGOLITH, wheel, 0.02, s, 0.1)
    rev = tj.forces_at_sinkage(REGOLITH.replace(skid_transition=1.0), wheel, 0.02, s, 0.1)
    assert np.all(np.asarray(rev.drawbar_pull)[1:] == np.asarray(base.drawbar_pull)[1:])
    assert abs(float(rev.drawbar_pull[0] - base.drawbar_pull[0])) > 1.0
    soft = tj.forces_at_sinkage(REGOLITH.replace(n1=0.5), wheel, 0.02, s, 0.1)
    assert float(soft.normal_force[1]) == float(base.normal_force[1])
    assert float(soft.normal_force[2]) < float(base.normal_force[2])
    grip = tj.forces_at_sinkage(REGOLITH, g_wheel, 0.02, s, 0.1)
    assert float(grip.drawbar_pull[2]) > float(base.drawbar_pull[2])
    # Skid-sinkage: braking softer, driving and s = 0 bitwise untouched.
    skid = tj.forces_at_sinkage(REGOLITH.replace(n1_skid=0.5), wheel, 0.02, s, 0.1)
    assert float(skid.normal_force[0]) < float(base.normal_force[0])
    for k in FORCES:
        np.testing.assert_array_equal(
            np.asarray(getattr(skid, k))[1:], np.asarray(getattr(base, k))[1:]
        )


def test_front_bulldozing_is_hegedus_on_the_front_face():
    # Closed form, derived here: F_x drops by b D1 (c h_b + rho g D2 h_b^2 / 2),
    # h_b = front_bulldozing h; F_y, F_z and the torque are unchanged.
    wheel, h, k = PAPER_WHEEL, 0.02, 1.7
    s = np.array([-0.6, 0.0, 0.4])
    base = tj.forces_at_sinkage(REGOLITH, wheel, h, s, 0.1)
    bull = tj.forces_at_sinkage(REGOLITH.replace(front_bulldozing=k), wheel, h, s, 0.1)
    phi, c, rho = (float(getattr(REGOLITH, f)) for f in ("phi", "c", "rho"))
    xc = np.pi / 4 - phi / 2
    d1 = 1 / np.tan(xc) + np.tan(xc + phi)
    d2 = 1 / np.tan(xc) + np.tan(phi) / np.tan(xc) ** 2
    hb = k * h
    expected = 0.11 * d1 * (c * hb + 0.5 * d2 * rho * 9.80665 * hb**2)
    np.testing.assert_allclose(
        np.asarray(base.drawbar_pull - bull.drawbar_pull), expected, rtol=1e-12
    )
    for f in ("side_force", "normal_force", "torque"):
        np.testing.assert_array_equal(np.asarray(getattr(bull, f)), np.asarray(getattr(base, f)))


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, tj.REFERENCE_NODES])
def test_skid_reversal_near_a_locked_wheel_matches_reference(nodes):
    """The boundary layers of width ~(1 + s) / k_x at theta_t and theta_f: the
    default level's fixed front panels missed up to 8e-4 of the load here."""
    soils, slip, beta, radius, width, sinkage = _near_locked_reversals(40, 2323)
    theirs = reference_batch(ref.forces_at_sinkage, soils, radius, width, sinkage, slip, beta)
    scale = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    wheel = tj.Wheel(radius=radius, width=width)
    ours = tj.forces_at_sinkage(stack(soils), wheel, sinkage, slip, beta, nodes=nodes)
    for k, e in scale_errors(ours, theirs, radius, scale).items():
        assert e.max() <= REVERSAL_NEAR_LOCKED_TOL[nodes], (k, e.max(), int(np.argmax(e)))


def test_skid_reversal_near_a_locked_wheel_float32():
    """Float32 to FLOAT32_TOL against the reference at the same float32-rounded
    inputs (1 + s below 6e-8 rounds to a locked wheel; worst seen on 400 such
    states: 3.3e-5 of the load, session 24)."""
    states = _near_locked_reversals(40, 2324)
    soils, slip, beta, radius, width, sinkage = (
        [{k: float(np.float32(v)) for k, v in d.items()} for d in x]
        if i == 0
        else np.asarray(x, np.float32)
        for i, x in enumerate(states)
    )
    wide = [np.asarray(x, np.float64) for x in (radius, width, sinkage, slip, beta)]
    theirs = reference_batch(ref.forces_at_sinkage, soils, *wide)
    scale = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    soil = tj.Soil(**{k: np.asarray(v, np.float32) for k, v in stack(soils).as_dict().items()})
    ours = tj.forces_at_sinkage(soil, tj.Wheel(radius=radius, width=width), sinkage, slip, beta)
    assert ours.drawbar_pull.dtype == np.float32
    for k, e in scale_errors(ours, theirs, wide[0], scale).items():
        assert e.max() <= FLOAT32_TOL, (k, e.max(), int(np.argmax(e)))


def test_skid_reversal_near_a_locked_wheel_slip_derivative():
    """d(forces)/ds forward-mode against central differences of the reference
    (step 1e-3 (1 + s)), at 1 + s from 1e-8 to 0.1, to 1e-3 of the largest
    |dF/ds| of the state (worst seen on 60 such states: 3.0e-4; before the
    near-locked panels, 0.8 at 8 nodes and 0.86 at 24, session 24). The panels
    move with the slip but carry no gradient, so the derivative is the
    integrand's; finite in both modes for the slip and skid_transition."""
    soils, slip, beta, radius, width, sinkage = _near_locked_reversals(6, 77)
    slip[:3] = -1.0 + np.array([1e-8, 3e-6, 1e-3])
    wheel = tj.Wheel(radius=radius, width=width)

    def forces(s, transition):
        soil = stack(soils).replace(skid_transition=transition)
        out = tj.forces_at_sinkage(soil, wheel, sinkage, s, beta)
        return jnp.stack([getattr(out, k) for k in FORCES])

    transition = jnp.asarray([d["skid_transition"] for d in soils])
    ones = jnp.ones_like(transition)
    _, ad = jax.jvp(lambda s: forces(s, transition), (jnp.asarray(slip),), (ones,))
    step = 1e-3 * (1.0 + slip)
    up, down = (
        reference_batch(
            ref.forces_at_sinkage, soils, radius, width, sinkage, slip + sign * step, beta
        )
        for sign in (1.0, -1.0)
    )
    fd = np.stack([(up[k] - down[k]) / (2 * step) for k in FORCES])
    scale = np.max(np.abs(fd[:3]), axis=0)
    np.testing.assert_allclose(np.asarray(ad) / scale, fd / scale, rtol=0, atol=1e-3)
    rev = jax.jacrev(lambda s, t: forces(s, t).sum(axis=0), argnums=(0, 1))
    for d in rev(jnp.asarray(slip), transition):
        assert np.all(np.isfinite(np.asarray(d)))


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, tj.REFERENCE_NODES])
def test_skid_reversal_at_light_braking_matches_reference(nodes):
    """-0.03 < s < 0: theta_t within ~1e-3 t of theta_f, where the stress is
    singular, ends a front panel many times wider than c_t (before its
    grading, 70 of 400 such states beyond 1e-10 at the reference grade)."""
    soils, slip, beta, radius, width, sinkage = _near_locked_reversals(40, 2325, near=(0.97, 1.0))
    theirs = reference_batch(ref.forces_at_sinkage, soils, radius, width, sinkage, slip, beta)
    scale = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    wheel = tj.Wheel(radius=radius, width=width)
    ours = tj.forces_at_sinkage(stack(soils), wheel, sinkage, slip, beta, nodes=nodes)
    for k, e in scale_errors(ours, theirs, radius, scale).items():
        assert e.max() <= REVERSAL_LIGHT_BRAKING_TOL[nodes], (k, e.max(), int(np.argmax(e)))
