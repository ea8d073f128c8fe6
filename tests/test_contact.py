"""Contact model against the independent quad/brentq reference and analytic limits.

Tolerances are the accuracy contract of `tj.DEFAULT_NODES` and
`tj.REFERENCE_NODES`: forces are compared relative to the normal force (the
load), the scale every wheel force is measured against; the torque relative
to load * radius. At a prescribed sinkage F_z is no scale (for snow at tiny
sinkage and a near-locked wheel it is ~0 or even negative while F_x is
several newtons), so there the errors are relative to the largest of
|F_x|, |F_y|, |F_z|. The default level is 1e-7 in float64 and 1e-4 in float32,
the reference grade 1e-10.
"""

import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
import terrajax as tj

FORCES = ("drawbar_pull", "side_force", "normal_force", "torque")
REGOLITH = tj.soils.get("ishigami2006-regolith")
PAPER_WHEEL = tj.Wheel(radius=0.09, width=0.11)
DEFAULT_TOL, REFERENCE_TOL, FLOAT32_TOL = 1e-7, 1e-10, 1e-4


def ref_soil(name):
    """The reference's own copy of a preset (typed independently from SPEC §1)."""
    key = {"wong-snow-us": "wong_snow"}.get(name, name.replace("-", "_"))
    return ref.PRESETS[key]


def _random_soils(rng, count):
    """Every preset in turn, each third one with a random soil in its place.

    The random soils draw n in [0.5, 1.5] and the other fields around the
    presets' ranges (the reference takes the same dicts).
    """
    soils = [dict(ref_soil(tj.soils.names()[i % len(tj.soils.names())])) for i in range(count)]
    for d in soils[2::3]:
        a1 = rng.uniform(-0.2, 0.2)
        d.update(
            c=rng.uniform(0, 5e3),
            phi=np.radians(rng.uniform(10, 45)),
            kc=rng.uniform(0, 2e4),
            kphi=10 ** rng.uniform(5, 6.3),
            n=rng.uniform(0.5, 1.5),
            kx0=rng.uniform(0.005, 0.05),
            kx1=rng.uniform(0, 0.05),
            ky0=rng.uniform(0.005, 0.05),
            ky1=rng.uniform(0, 0.05),
            rho=rng.uniform(800, 2000),
            a0=rng.uniform(abs(a1) + 0.05, 0.9 - abs(a1)),
            a1=a1,
            lam=rng.uniform(0, 1),
        )
    return soils


def _stack(soils):
    return tj.Soil(**{k: np.array([d[k] for d in soils]) for k in soils[0]})


def _random_states(rng, count):
    """Random operating points over the envelope of the accuracy contract."""
    soils = _random_soils(rng, count)
    slip = rng.uniform(-1, 1, count)
    slip[count // 2 :] = rng.uniform(-1, -0.9, count - count // 2)  # braking to locked
    slip[:6] = [-1.0, -1.0, 0.0, 0.0, 1.0, -0.999]
    beta = np.radians(rng.uniform(-60, 60, count))
    beta[6:9] = 0.0
    radius = rng.uniform(0.05, 0.5, count)
    width = rng.uniform(0.05, 0.3, count)
    return soils, slip, beta, radius, width


def _scale_errors(ours, theirs, radius, scale=None):
    """|ours - theirs| / scale per force (torque / radius); scale: the load by default."""
    scale = np.abs(theirs["normal_force"]) if scale is None else scale
    errs = {k: np.abs(np.asarray(getattr(ours, k)) - theirs[k]) / scale for k in FORCES}
    errs["torque"] = errs["torque"] / radius
    return errs


def _reference_batch(fn, soils, *args):
    out = [fn(d, *a) for d, *a in zip(soils, *args)]
    return {k: np.array([o[k] for o in out]) for k in out[0]}


def _f32(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), tree)


@pytest.fixture(scope="module")
def at_sinkage_cases():
    rng = np.random.default_rng(20061)
    soils, slip, beta, radius, width = _random_states(rng, 240)
    # Sinkage log-uniform over h/r in [0.003, 0.6]: small sinkage is the hard end.
    sinkage = radius * np.exp(rng.uniform(np.log(0.003), np.log(0.6), len(soils)))
    theirs = _reference_batch(ref.forces_at_sinkage, soils, radius, width, sinkage, slip, beta)
    theirs["scale"] = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    return soils, slip, beta, radius, width, sinkage, theirs


def test_presets_match_reference_soils():
    # The reference carries its own copy of the presets, typed from SPEC §1.
    for name in tj.soils.names():
        ours = tj.soils.get(name).as_dict()
        theirs = ref_soil(name)
        for k, v in theirs.items():
            assert ours[k] == pytest.approx(v, rel=1e-12), (name, k)


@pytest.mark.parametrize(
    "nodes, tol", [(tj.DEFAULT_NODES, DEFAULT_TOL), (tj.REFERENCE_NODES, REFERENCE_TOL)]
)
def test_forces_at_sinkage_match_reference_float64(at_sinkage_cases, nodes, tol):
    soils, slip, beta, radius, width, sinkage, theirs = at_sinkage_cases
    ours = tj.forces_at_sinkage(
        _stack(soils), tj.Wheel(radius=radius, width=width), sinkage, slip, beta, nodes=nodes
    )
    assert ours.drawbar_pull.dtype == jnp.float64
    for k, e in _scale_errors(ours, theirs, radius, theirs["scale"]).items():
        assert e.max() <= tol, (k, e.max(), int(e.argmax()))
    for k in ("theta_f", "theta_r", "theta_m"):
        np.testing.assert_allclose(getattr(ours, k), theirs[k], rtol=1e-13, atol=1e-15)


def test_forces_at_sinkage_float32(at_sinkage_cases):
    soils, slip, beta, radius, width, sinkage, theirs = at_sinkage_cases
    ours = tj.forces_at_sinkage(
        _f32(_stack(soils)),
        _f32(tj.Wheel(radius=radius, width=width)),
        *_f32((sinkage, slip, beta)),
    )
    assert ours.drawbar_pull.dtype == jnp.float32
    for k, e in _scale_errors(ours, theirs, radius, theirs["scale"]).items():
        assert e.max() <= FLOAT32_TOL, (k, e.max())


@pytest.fixture(scope="module")
def load_cases():
    rng = np.random.default_rng(7)
    soils, slip, beta, radius, width = _random_states(rng, 60)
    capacity = np.array(
        [ref.max_load(d, r, b, s, bt) for d, r, b, s, bt in zip(soils, radius, width, slip, beta)]
    )
    # Loads from 1 N to 95 % of what the wheel carries, log-uniform.
    load = np.exp(rng.uniform(0.0, np.log(0.95 * capacity)))
    theirs = _reference_batch(ref.wheel_forces, soils, radius, width, load, slip, beta)
    return soils, slip, beta, radius, width, load, theirs


@pytest.mark.parametrize(
    "nodes, tol", [(tj.DEFAULT_NODES, DEFAULT_TOL), (tj.REFERENCE_NODES, REFERENCE_TOL)]
)
def test_wheel_forces_match_reference(load_cases, nodes, tol):
    soils, slip, beta, radius, width, load, theirs = load_cases
    ours = tj.wheel_forces(
        _stack(soils), tj.Wheel(radius=radius, width=width), load, slip, beta, nodes=nodes
    )
    assert np.all(np.asarray(ours.status) == tj.RESULTS.successful)
    for k, e in _scale_errors(ours, theirs, radius).items():
        assert e.max() <= tol, (k, e.max())
    np.testing.assert_allclose(ours.sinkage, theirs["sinkage"], rtol=tol)
    # F_z meets the load to the solve's own residual tolerance.
    np.testing.assert_allclose(
        ours.normal_force, load, rtol=tj.residual_tolerance(jnp.float64, nodes)
    )


def test_wheel_forces_float32(load_cases):
    soils, slip, beta, radius, width, load, theirs = load_cases
    ours = tj.wheel_forces(
        _f32(_stack(soils)), _f32(tj.Wheel(radius=radius, width=width)), *_f32((load, slip, beta))
    )
    assert ours.sinkage.dtype == jnp.float32
    assert np.all(np.asarray(ours.status) == tj.RESULTS.successful)
    for k, e in _scale_errors(ours, theirs, radius).items():
        assert e.max() <= FLOAT32_TOL, (k, e.max())


def test_large_batches_are_blocked_without_changing_results():
    # More states than one block (tj.CHUNK_STATES): mapped block by block,
    # padded at the end; each state must equal its own unblocked evaluation.
    n = tj.CHUNK_STATES + 37
    rng = np.random.default_rng(3)
    load, slip, beta = rng.uniform(10, 80, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    big = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, beta)
    idx = np.array([0, 1, tj.CHUNK_STATES - 1, tj.CHUNK_STATES, n - 1])
    small = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load[idx], slip[idx], beta[idx])
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(np.asarray(getattr(big, k))[idx], getattr(small, k), rtol=1e-13)


def test_concrete_batches_run_padded_to_shared_sizes():
    """Concrete calls run as a flat batch padded to a few sizes (`terrajax._buckets`), the
    padding a copy of the last state: batches of 1, 7 and 199 states share the 256-state
    compilation and give bitwise the results of the same states in a 200-state call;
    per-state soil or wheel fields share one compilation whichever vary; the padding
    never changes a status or raises; results agree with the unpadded kernel to
    rounding (XLA vectorises other shapes differently)."""
    from terrajax import _sinkage  # private on purpose: the compiled kernel's cache size

    rng = np.random.default_rng(11)
    n = 200
    load, slip, beta = rng.uniform(10, 80, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    whole = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, beta)
    compiled = _sinkage.wheel_forces_jit._cache_size()
    for m in (1, 7, 199):
        part = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load[:m], slip[:m], beta[:m])
        for k in part._fields:
            np.testing.assert_array_equal(getattr(part, k), np.asarray(getattr(whole, k))[:m], k)
    one = tj.wheel_forces(REGOLITH, PAPER_WHEEL, float(load[0]), float(slip[0]), float(beta[0]))
    assert one.drawbar_pull.shape == () and float(one.sinkage) == float(whole.sinkage[0])
    grid = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load[:3, None], slip[:4], 0.1)  # (3, 4)
    assert grid.torque.shape == grid.status.shape == (3, 4)
    assert _sinkage.wheel_forces_jit._cache_size() == compiled  # no new compilation
    unpadded = tj.jit(tj.kernels.wheel_forces)(REGOLITH, PAPER_WHEEL, load, slip, beta)
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(getattr(whole, k), getattr(unpadded, k), rtol=1e-13)
    np.testing.assert_array_equal(whole.status, unpadded.status)
    # The last state (copied into the padding) is beyond capacity: only it fails.
    capacity = ref.max_load(ref_soil("ishigami2006-regolith"), 0.09, 0.11, 0.2, 0.0)
    over = np.array([40.0, 64.7, 1.5 * capacity])
    out = tj.wheel_forces(REGOLITH, PAPER_WHEEL, over, 0.2, 0.0, throw=False)
    assert np.asarray(out.status).tolist() == [0, 0, tj.RESULTS.load_exceeds_capacity]
    with pytest.raises(RuntimeError, match=r"at index \(2,\); 1 of 3 states failed"):
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, over, 0.2, 0.0)
    # A good last state padding a batch whose first state fails: no failure added.
    out = tj.wheel_forces(REGOLITH, PAPER_WHEEL, over[::-1], 0.2, 0.0, throw=False)
    assert np.asarray(out.status).tolist() == [tj.RESULTS.load_exceeds_capacity, 0, 0]
    # Per-state soil or wheel fields: whichever vary, one compilation.
    by_c = tj.wheel_forces(REGOLITH.replace(c=[800.0, 900.0]), PAPER_WHEEL, 50.0, 0.2, 0.0)
    compiled = _sinkage.wheel_forces_jit._cache_size()
    by_b = tj.wheel_forces(REGOLITH, tj.Wheel(0.09, [0.11, 0.2]), 50.0, 0.2, 0.0)
    assert _sinkage.wheel_forces_jit._cache_size() == compiled
    alone = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 50.0, 0.2, 0.0)
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(getattr(by_c, k)[0], getattr(alone, k), rtol=1e-13)
        np.testing.assert_allclose(getattr(by_b, k)[0], getattr(alone, k), rtol=1e-13)
    # forces_at_sinkage takes the same path.
    h = rng.uniform(0.002, 0.03, n)
    at_h = tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, h, slip, beta)
    few = tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, h[:5], slip[:5], beta[:5])
    np.testing.assert_array_equal(few.drawbar_pull, np.asarray(at_h.drawbar_pull)[:5])


# ---------------------------------------------------------------- analytic limits


def test_side_force_zero_at_zero_slip_angle_and_odd():
    slips = jnp.linspace(-1.0, 1.0, 9)
    f0 = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, slips, 0.0)
    assert np.all(np.asarray(f0.side_force) == 0.0)
    beta = jnp.radians(jnp.array([3.0, 17.0, 45.0]))[:, None]
    plus = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, slips, beta)
    minus = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, slips, -beta)
    np.testing.assert_array_equal(plus.side_force, -minus.side_force)
    assert np.all(np.asarray(plus.side_force) > 0)
    # Everything else is even in beta.
    for k in ("drawbar_pull", "torque", "sinkage"):
        np.testing.assert_array_equal(getattr(plus, k), getattr(minus, k))


def _closed_form_normal_only(soil, wheel, h, slip):
    """F_x, F_z for c = 0, phi -> 0, n = 1 (no shear): integrals in closed form.

    Front: int (cos t - cf) {sin t, cos t} dt; rear: the same at the
    equivalent angle te = tf - k (t - tr), k = (tf - tm)/(tm - tr), using
    product-to-sum identities on linear arguments.
    """
    r, b = wheel.radius, wheel.width
    tf = math.acos(1 - h / r)
    tr = -math.acos(1 - soil.lam * h / r)
    tm = (soil.a0 + soil.a1 * slip) * tf
    cf = math.cos(tf)
    modulus = soil.kc / b + soil.kphi
    # Front region.
    fx_front = -((math.cos(tm) - cf) ** 2) / 2
    fz_front = (
        0.5 * (tf - tm)
        + 0.25 * (math.sin(2 * tf) - math.sin(2 * tm))
        - cf * (math.sin(tf) - math.sin(tm))
    )
    # Rear region: cos(te) sin t = [sin(t + te) + sin(t - te)]/2, te = A - k t.
    k = (tf - tm) / (tm - tr)
    a = tf + k * tr

    def int_sin(p, q):  # int_tr^tm sin(p t + q) dt
        return -(math.cos(p * tm + q) - math.cos(p * tr + q)) / p

    def int_cos(p, q):
        return (math.sin(p * tm + q) - math.sin(p * tr + q)) / p

    i_cos_te_sin = 0.5 * (int_sin(1 - k, a) + int_sin(1 + k, -a))
    i_cos_te_cos = 0.5 * (int_cos(1 - k, a) + int_cos(1 + k, -a))
    i_sin = math.cos(tr) - math.cos(tm)
    i_cos = math.sin(tm) - math.sin(tr)
    fx_rear = -(i_cos_te_sin - cf * i_sin)
    fz_rear = i_cos_te_cos - cf * i_cos
    scale = r * b * modulus * r
    return scale * (fx_front + fx_rear), scale * (fz_front + fz_rear)


#: The integrands are analytic here (n = 1). Measured worst: 6.9e-11 at 8
#: nodes (the graded end panels raise their polynomial degree), 9.8e-12 at 24
#: (F_x keeps a shear of order tan(1e-12) that the closed form leaves out).
CLOSED_FORM_RTOL = {tj.DEFAULT_NODES: 2e-10, tj.REFERENCE_NODES: 3e-11}


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, tj.REFERENCE_NODES])
def test_shear_vanishes_without_cohesion_and_friction(nodes):
    soil = REGOLITH.replace(c=0.0, phi=1e-12, n=1.0)
    for slip, h in [(0.3, 0.012), (-0.6, 0.02), (1.0, 0.03)]:
        f = tj.forces_at_sinkage(soil, PAPER_WHEEL, h, slip, 0.2, nodes=nodes)
        fx, fz = _closed_form_normal_only(soil, PAPER_WHEEL, h, slip)
        assert abs(float(f.torque)) < 1e-9 * float(f.normal_force) * 0.09
        assert float(f.drawbar_pull) == pytest.approx(fx, rel=CLOSED_FORM_RTOL[nodes])
        assert float(f.normal_force) == pytest.approx(fz, rel=CLOSED_FORM_RTOL[nodes])


def test_bulldozing_zero_at_zero_slip_angle_only():
    no_shear = REGOLITH.replace(ky0=1e3, ky1=0.0)  # tau_y ~ 0: side force is bulldozing
    tiny = tj.forces_at_sinkage(no_shear, PAPER_WHEEL, 0.015, 0.2, 1e-9).side_force
    zero = tj.forces_at_sinkage(no_shear, PAPER_WHEEL, 0.015, 0.2, 0.0).side_force
    assert float(zero) == 0.0
    assert float(tiny) > 0.0


# ---------------------------------------------------------------- Fig. 5 trends


@pytest.fixture(scope="module")
def fig5_grid():
    # 17 x 7 = 119 points in blocks of 10: the last block is shifted back to
    # end at the last point (it recomputes one point of the block before).
    return tj.sweep(
        REGOLITH,
        PAPER_WHEEL,
        load=np.array([64.7]),
        slip=np.linspace(0.0, 0.8, 17),
        slip_angle=np.radians(np.arange(0.0, 31.0, 5.0)),
        chunk=10,
    )


def test_fig5_trends(fig5_grid):
    """Paper Fig. 5 / §3.3, for s in [0, 0.8] and beta in [0, 30] deg (Table 1 soil).

    In this model each trend holds over that whole range, except that the
    side force is zero (not rising) at beta = 0.
    """
    g = fig5_grid
    assert np.all(np.asarray(g.status) == 0)
    dp, fy, tq = (np.asarray(a)[0] for a in (g.drawbar_pull, g.side_force, g.torque))
    assert np.all(np.diff(dp, axis=0) > 0)  # rises with slip
    assert np.all(np.diff(dp, axis=1) < 0)  # falls with slip angle
    assert np.all(np.diff(fy[:, 1:], axis=0) < 0)  # side force falls with slip (beta > 0)
    assert np.all(np.diff(fy, axis=1) > 0)  # and rises with slip angle
    assert np.all(np.diff(tq, axis=0) > 0)  # torque rises with slip
    assert np.all(np.diff(tq, axis=1) < 0)  # and falls with slip angle


def test_sweep_matches_pointwise_calls(fig5_grid):
    g = fig5_grid
    s, b = np.meshgrid(g.coords["slip"], g.coords["slip_angle"], indexing="ij")
    direct = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, s, b)
    for k in ("drawbar_pull", "side_force", "torque", "sinkage"):
        np.testing.assert_allclose(
            np.asarray(getattr(g, k))[0], getattr(direct, k), rtol=1e-12, atol=1e-12
        )


def test_sweep_with_slope_axis_uses_normal_load():
    slope = np.radians([0.0, 20.0])
    g = tj.sweep(
        REGOLITH,
        PAPER_WHEEL,
        load=np.array([60.0]),
        slip=np.array([0.3]),
        slip_angle=np.array([0.1]),
        slope=slope,
        chunk=1,
    )
    assert g.dims == ("load", "slip", "slip_angle", "slope")
    direct = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 60.0 * np.cos(slope), 0.3, 0.1)
    np.testing.assert_allclose(np.asarray(g.drawbar_pull)[0, 0, 0], direct.drawbar_pull, rtol=1e-12)
    np.testing.assert_allclose(g.normal_load()[0, 0, 0], 60.0 * np.cos(slope))


# ---------------------------------------------------------------- transformations


def test_jit_vmap_eager_agree():
    loads = jnp.array([20.0, 64.7, 150.0])
    slips = jnp.array([-1.0, 0.2, 0.7])
    betas = jnp.array([0.0, -0.3, 0.5])
    eager = tj.wheel_forces(REGOLITH, PAPER_WHEEL, loads, slips, betas)
    jitted = jax.jit(lambda *a: tj.wheel_forces(REGOLITH, PAPER_WHEEL, *a))(loads, slips, betas)
    vmapped = jax.vmap(lambda *a: tj.wheel_forces(REGOLITH, PAPER_WHEEL, *a))(loads, slips, betas)
    single = [
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, float(l), float(s), float(b))
        for l, s, b in zip(loads, slips, betas)
    ]
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(getattr(jitted, k), getattr(eager, k), rtol=1e-13)
        np.testing.assert_allclose(getattr(vmapped, k), getattr(eager, k), rtol=1e-13)
        np.testing.assert_allclose(
            [float(getattr(o, k)) for o in single], getattr(eager, k), rtol=1e-12
        )


def test_tj_jit_compiles_at_top_level_and_stages_inside_traces():
    """`tj.jit`'s compile options apply to a top-level call only (JAX rejects them on a
    staged jit): inside `jit`, `scan`, `vmap` and `grad` it stages as a plain jit."""
    f = tj.jit(lambda x: jnp.sum(jnp.sin(x) * x))
    x = jnp.linspace(0.1, 1.0, 5)
    xs = np.asarray(x)
    expected = float(np.sum(np.sin(xs) * xs))
    assert float(f(x)) == pytest.approx(expected, rel=1e-14)
    assert float(jax.jit(f)(x)) == pytest.approx(expected, rel=1e-14)
    _, scanned = jax.lax.scan(lambda c, k: (c, f(k * x)), 0.0, jnp.ones(2))
    np.testing.assert_allclose(scanned, expected, rtol=1e-14)
    np.testing.assert_allclose(jax.vmap(f)(jnp.stack([x, x])), expected, rtol=1e-14)
    np.testing.assert_allclose(jax.grad(f)(x), np.sin(xs) + xs * np.cos(xs), rtol=1e-14)
    # White box (the wrapper's optioned jit): compiled once, by the top-level call;
    # the traced calls above staged the plain one. A copy keeps working.
    assert f._top._cache_size() == 1
    assert float(copy.deepcopy(f)(x)) == pytest.approx(expected, rel=1e-14)


def test_gradient_with_integer_valued_inputs():
    """Python ints among the state inputs (load, slip, gravity) have no tangent space
    (float0): the implicit derivative must still differentiate the float ones. Checked
    against a central difference of the same function (both compiled: the ints stay
    Python ints inside, closed over)."""

    def pull(c):
        soil = REGOLITH.replace(c=c)
        return tj.kernels.wheel_forces(soil, PAPER_WHEEL, 30, 0, 0.1, 10, tj.DEFAULT_NODES)

    step = 1e-2
    value = jax.jit(lambda c: pull(c).drawbar_pull)
    fd = (value(800.0 + step) - value(800.0 - step)) / (2 * step)
    grad = jax.jit(jax.grad(lambda c: pull(c).drawbar_pull))(800.0)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


@pytest.mark.slow
def test_second_derivative_through_the_sinkage_root():
    """d^2 F_x / dW^2: a second derivative differentiates the forces' custom_jvp rule,
    which needs the sinkage's own implicit derivative inside it (it was 0 without).
    Forward-over-reverse and reverse-over-reverse against a central difference of the
    gradient (slow: two more compilations of the kernel's derivatives)."""
    grad = jax.grad(lambda w: tj.wheel_forces(REGOLITH, PAPER_WHEEL, w, 0.3, 0.1).drawbar_pull)
    step = 1e-3
    fd = (grad(40.0 + step) - grad(40.0 - step)) / (2 * step)
    assert abs(float(fd)) > 1e-4  # a curvature to find
    np.testing.assert_allclose(jax.grad(grad)(40.0), fd, rtol=1e-6)
    np.testing.assert_allclose(jax.jacfwd(grad)(40.0), fd, rtol=1e-6)


def test_soil_and_wheel_are_pytrees_that_vmap():
    widths = jnp.array([0.08, 0.11, 0.2])
    wheels = tj.Wheel(radius=jnp.full(3, 0.09), width=widths)
    out = jax.vmap(lambda w: tj.wheel_forces(REGOLITH, w, 64.7, 0.3, 0.1).sinkage)(wheels)
    direct = tj.wheel_forces(REGOLITH, tj.Wheel(radius=0.09, width=widths), 64.7, 0.3, 0.1)
    np.testing.assert_allclose(out, direct.sinkage, rtol=1e-13)
    assert np.all(np.diff(np.asarray(out)) < 0)  # wider wheel sinks less
    leaves = jax.tree_util.tree_leaves(REGOLITH)
    assert (
        len(leaves) == 18
    )  # 13 paper fields + n1, skid_transition, lam_s, n1_skid, front_bulldozing


# ---------------------------------------------------------------- status


def test_overload_is_reported_not_hidden():
    capacity = ref.max_load(ref_soil("ishigami2006-regolith"), 0.09, 0.11, 0.2, 0.0)
    out = tj.wheel_forces(
        REGOLITH, PAPER_WHEEL, jnp.array([64.7, 1.5 * capacity]), 0.2, 0.0, throw=False
    )
    assert list(np.asarray(out.status)) == [tj.RESULTS.successful, tj.RESULTS.load_exceeds_capacity]
    with pytest.raises(RuntimeError, match="load_exceeds_capacity"):
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, 1.5 * capacity, 0.2, 0.0)


def test_traced_invalid_input_gives_status_not_silent_nan():
    f = jax.jit(lambda s: tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, s, 0.0))
    out = f(1.5)
    assert int(out.status) == tj.RESULTS.invalid_input
    assert np.isnan(float(out.drawbar_pull))


BAD_SOIL_FIELDS = [
    ("phi", 0.0),
    ("phi", -0.2),
    ("phi", 1.6),
    ("n", 0.0),
    ("c", -500.0),
    ("lam", 1.5),
    ("lam", -0.5),
    ("kx0", 0.0),
    ("rho", -1.0),
    ("a0", 0.9),
    ("kphi", -1e7),
]


def test_traced_out_of_domain_soil_is_invalid_input():
    # Inside jit the Soil constructor cannot check its fields: the kernels do.
    # One batch: row i has BAD_SOIL_FIELDS[i] out of its domain; the last row
    # is the valid preset.
    base = REGOLITH.as_dict()
    rows = [dict(base, **{k: v}) for k, v in BAD_SOIL_FIELDS] + [base]
    fields = {k: jnp.array([r[k] for r in rows]) for k in base}

    @jax.jit
    def run(fields):
        soil = REGOLITH.replace(**fields)
        return (
            tj.wheel_forces(soil, PAPER_WHEEL, 64.7, 0.3, 0.1),
            tj.forces_at_sinkage(soil, PAPER_WHEEL, 0.01, 0.3, 0.1),
        )

    for out in run(fields):
        status = np.asarray(out.status)
        assert list(status[:-1]) == [tj.RESULTS.invalid_input] * len(BAD_SOIL_FIELDS), status
        assert np.all(np.isnan(np.asarray(out.drawbar_pull)[:-1]))
        assert status[-1] == tj.RESULTS.successful and np.isfinite(out.drawbar_pull[-1])


def test_friendly_inputs_lists_empty_and_named_shape_errors():
    # Issue 14: lists are arrays, empty batches are empty results, shape
    # mismatches and a too-deep sinkage name the offending argument and value.
    lists = tj.wheel_forces(REGOLITH, PAPER_WHEEL, [40.0, 64.7], [0.1, 0.3], (0.0, 0.2))
    arrays = tj.wheel_forces(
        REGOLITH, PAPER_WHEEL, np.array([40.0, 64.7]), np.array([0.1, 0.3]), np.array([0.0, 0.2])
    )
    np.testing.assert_array_equal(lists.drawbar_pull, arrays.drawbar_pull)
    empty = tj.wheel_forces(REGOLITH, PAPER_WHEEL, np.zeros((0, 3)) + 40.0, 0.2, 0.1)
    assert empty.drawbar_pull.shape == (0, 3) and empty.status.shape == (0, 3)
    assert tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, [], 0.2, 0.1).sinkage.shape == (0,)
    with pytest.raises(ValueError, match=r"load \(3,\), slip \(4,\)"):
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, np.full(3, 40.0), np.zeros(4), 0.1)
    with pytest.raises(ValueError, match=r"got 0.2 at index \(1,\)"):
        tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, [0.01, 0.2, 0.03], 0.1, 0.1)


# --------------------------------------------------------------------------
# Extensions (issue 12): slip-sinkage, skid reversal, grousers.


def _extended_cases(count=60, seed=1212):
    """Random states with every extension switched on (some at its edges)."""
    rng = np.random.default_rng(seed)
    soils, slip, beta, radius, width = _random_states(rng, count)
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
    return _stack(soils), wheel, sinkage, slip, beta, theirs


#: Measured limits with a skid reversal near a locked wheel (-1 < s < -0.9,
#: skid_transition > 0): the shear layers at theta_f and on both sides of
#: theta_t share the three front cuts (worst seen on 120 such random states:
#: 1.0e-4 of the load at 8 nodes, 2.8e-9 at 24; 4.5e-6 at 12, 1.6e-10 at 32).
REVERSAL_NEAR_LOCKED_TOL = {tj.DEFAULT_NODES: 2e-4, tj.REFERENCE_NODES: 5e-9}


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, tj.REFERENCE_NODES])
def test_extensions_match_reference_float64(nodes):
    soil, wheel, sinkage, slip, beta, theirs = _extended_cases()
    ours = tj.forces_at_sinkage(soil, wheel, sinkage, slip, beta, nodes=nodes)
    hard = (np.asarray(soil.skid_transition) > 0) & (slip < -0.9) & (slip > -1)
    level = DEFAULT_TOL if nodes == tj.DEFAULT_NODES else REFERENCE_TOL
    tol = np.where(hard, REVERSAL_NEAR_LOCKED_TOL[nodes], level)
    for k, e in _scale_errors(ours, theirs, wheel.radius, theirs["scale"]).items():
        assert np.all(e <= tol), (k, e.max(), int(np.argmax(e / tol)))


def test_extension_defaults_are_the_paper_model_exactly():
    rng = np.random.default_rng(7)
    soils, slip, beta, radius, width = _random_states(rng, 64)
    sinkage = radius * rng.uniform(0.01, 0.5, 64)
    plain = {k: v for k, v in _stack(soils).as_dict().items() if k not in tj.Soil.EXTENSION_FIELDS}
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
    theirs = _reference_batch(
        ref.forces_at_sinkage,
        [{k: v for k, v in d.items()} for d in soils],
        radius,
        width,
        sinkage,
        slip,
        beta,
    )
    scale = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    for k, e in _scale_errors(b, theirs, radius, scale).items():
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
