"""Tests for terrajax._limits: max_slope against a brute-force scan, its
derivatives against finite differences, and the Moon/Earth comparison."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from terrajax.kernels import wheel_forces as _wheel_forces  # validation-free, traceable

SOIL = tj.soils.get("ishigami2006-regolith")
NODES = tj.DEFAULT_NODES


@jax.jit
def _grid_forces(soil, rover, alphas, slips):
    """Sum of drawbar pulls and per-wheel torques on an (alpha, slip) grid."""
    loads = tj.wheel_loads(rover, alphas, 0.0)[:, None, :]  # (A, 1, N)
    slip = jnp.broadcast_to(slips[None, :, None], loads.shape[:1] + slips.shape + loads.shape[2:])
    load = jnp.broadcast_to(loads, slip.shape)
    f = _wheel_forces(soil, rover.wheel, load, slip, jnp.zeros_like(slip), rover.gravity, NODES)
    return jnp.sum(f.drawbar_pull, -1), f.torque, jnp.min(loads, -1)[:, 0]


def brute_force(rover, alphas, slips):
    """First alpha on the grid that violates a limit: (last ok alpha, limit name).

    Independent of max_slope's root finding: for each alpha the steady slip is
    the first slip-grid crossing of sum F_x = m g sin(alpha) (linear
    interpolation), and the torques are interpolated there.
    """
    pull, torque, min_load = (np.asarray(a) for a in _grid_forces(SOIL, rover, alphas, slips))
    w = float(rover.mass * rover.gravity)
    tau = float(np.max(rover.torque_limit))
    last = None
    for i, a in enumerate(np.asarray(alphas)):
        if min_load[i] <= 0:
            return last, "tipover"
        need = w * math.sin(a)
        above = np.nonzero(pull[i] >= need)[0]
        if len(above) == 0:
            return last, "trafficability"
        k = above[0]
        if k == 0:
            t = torque[i, 0]
        else:
            u = (need - pull[i, k - 1]) / (pull[i, k] - pull[i, k - 1])
            t = torque[i, k - 1] + u * (torque[i, k] - torque[i, k - 1])
        if np.max(t) >= tau:
            return last, "mobility"
        last = a
    return last, "none"


SLIPS = jnp.linspace(-0.1, 1.0, 111)
COARSE = jnp.radians(jnp.arange(0.0, 36.0, 1.0))
FINE_STEP = math.radians(0.05)


@pytest.mark.parametrize(
    "motor,shift", [("A", 0.0), ("A", 0.03), ("A", 0.015), ("B", 0.0), ("B", 0.03)]
)
def test_max_slope_matches_brute_force(motor, shift):
    rover = tj.rovers.ishigami2006(motor, cg_shift=shift)
    res = tj.max_slope(SOIL, rover)
    coarse, _ = brute_force(rover, COARSE, SLIPS)
    # Covers one coarse step (20 fine steps); as many points as the coarse grid, so that
    # both grids share one compiled _grid_forces.
    fine = jnp.asarray(coarse) + FINE_STEP * jnp.arange(0, COARSE.shape[0])
    last, limit = brute_force(rover, fine, SLIPS)
    assert res.limit == limit
    # The limit lies in [last, last + step] on the fine grid; slip-grid
    # interpolation adds a little.
    assert float(last) - 1e-4 <= float(res.slope) <= float(last) + FINE_STEP + 1e-4
    assert int(res.status) == 0


def test_mechanism_of_table_2():
    a_a = tj.max_slope(SOIL, tj.rovers.ishigami2006("A", "A"))
    a_b = tj.max_slope(SOIL, tj.rovers.ishigami2006("A", "B"))
    b_a = tj.max_slope(SOIL, tj.rovers.ishigami2006("B", "A"))
    b_b = tj.max_slope(SOIL, tj.rovers.ishigami2006("B", "B"))
    assert a_a.limit == a_b.limit == "mobility"
    assert b_a.limit == b_b.limit == "trafficability"
    assert float(a_b.slope) > float(a_a.slope) + math.radians(1.0)  # forward shift helps
    assert abs(float(b_b.slope) - float(b_a.slope)) < math.radians(0.3)  # ... not Motor-B
    assert float(b_a.operating_point.slip) == pytest.approx(1.0, abs=1e-6)
    # Climbing straight up there is no side force: the soil beside the wheels holds.
    for res in (a_a, a_b, b_a, b_b):
        assert float(res.soil_failure_slope) == 0.5 * math.pi


def _slope_of(p):
    soil = SOIL.replace(c=p["c"], phi=p["phi"])
    base = tj.rovers.ishigami2006()
    rover = tj.Rover(
        mass=p["mass"],
        wheel=tj.Wheel(radius=0.09, width=p["width"]),
        wheel_positions=base.wheel_positions,
        cg_height=base.cg_height,
        torque_limit=p["torque"],
        gravity=base.gravity,
    ).shift_cg(p["shift"])
    return tj.max_slope(soil, rover).slope


_grad = jax.jit(jax.grad(_slope_of))


@pytest.mark.parametrize("motor,torque", [("A", 2.0), ("B", 10.0)])
def test_gradient_matches_finite_differences(motor, torque):
    p0 = {
        "c": 800.0,
        "phi": float(SOIL.phi),
        "mass": 35.0,
        "width": 0.11,
        "torque": torque,
        "shift": 0.01,
    }
    grad = _grad({k: jnp.asarray(v) for k, v in p0.items()})
    for name in p0:
        h = 1e-4 * abs(p0[name])
        up = dict(p0, **{name: p0[name] + h})
        dn = dict(p0, **{name: p0[name] - h})
        # Eager calls with Python floats (the presets' types) reuse max_slope's compiled
        # climbing search of the tests above.
        fd = float(_slope_of(up) - _slope_of(dn)) / (2 * h)
        g = float(grad[name])
        if motor == "B" and name == "torque":
            assert g == 0.0 and fd == 0.0  # trafficability-limited: torque does not bind
            continue
        assert g == pytest.approx(fd, rel=1e-3, abs=1e-12), name


def test_moon_versus_earth():
    """Same rover on the Moon: the weight drops 6x, the soil strength does not.

    Loads and sinkage shrink; cohesion c (a fixed 800 Pa) then contributes
    relatively more traction per newton of weight, so the trafficability
    limit rises; the resistance torque per wheel falls with the load, so the
    Motor-A mobility limit rises too. Tip-over is purely geometric (same
    angle).
    """
    for motor in "AB":
        earth = tj.max_slope(SOIL, tj.rovers.ishigami2006(motor, gravity=tj.EARTH))
        moon = tj.max_slope(SOIL, tj.rovers.ishigami2006(motor, gravity=tj.MOON))
        assert float(moon.slope) > float(earth.slope)
        assert float(moon.tipover_slope) == pytest.approx(float(earth.tipover_slope))
    moon_b = tj.max_slope(SOIL, tj.rovers.ishigami2006("B", gravity=tj.MOON))
    earth_b = tj.max_slope(SOIL, tj.rovers.ishigami2006("B", gravity=tj.EARTH))
    assert float(moon_b.trafficability_slope) > float(earth_b.trafficability_slope)


# --------------------------------------------------------------------------
# Design optimisation, traction efficiency, motor sizing (issue 4, items 4-5).
# Budget: the tests below run at the default nodes with rovers built like the
# presets (same pytree structure, dtypes and weak types), so that
# `optimise_design(..., steps=0)` reuses max_slope's compiled climbing search
# of the tests above and `traction_efficiency` the padded wheel kernel of
# `wheel_forces`: the optimisation loop and `required_torque` are their only
# new compilations.

DESIGN_NODES = NODES
_MOTOR_A = tj.rovers.ishigami2006("A", "A")


def _shifted(p):
    return _MOTOR_A.shift_cg(p["dx"])


def _design_slope(rover):
    """(slope, limit) of `rover` by optimise_design(steps=0): max_slope(...).slope and
    .limit climbing straight up, through max_slope's compiled search."""
    res = tj.optimise_design(
        SOIL, lambda p: rover.shift_cg(p["dx"]), {"dx": 0.0}, steps=0, nodes=DESIGN_NODES
    )
    return float(res.slope), res.limit


def test_optimise_design_matches_scan():
    """Adam on the centre-of-mass shift lands on the scan's best dx (Motor-A).

    The slope is a max over dx of a min over wheels (kink at the optimum,
    where front and rear torques bind together, near dx = 0.03 m).
    """
    dxs = np.linspace(-0.02, 0.08, 11)
    step = dxs[1] - dxs[0]
    scan = np.array([_design_slope(_MOTOR_A.shift_cg(d))[0] for d in dxs])
    best = dxs[np.argmax(scan)]
    res = tj.optimise_design(
        SOIL, _shifted, {"dx": 0.0}, steps=30, learning_rate=0.005, nodes=DESIGN_NODES
    )
    dx = float(res.params["dx"])
    assert res.limit == "mobility"
    assert abs(dx - best) <= step
    assert float(res.slope) >= scan.max() - 1e-9  # at least as good as the grid
    assert float(res.slope) > scan[np.argmin(np.abs(dxs))] + math.radians(1.5)  # vs dx = 0
    assert res.history.shape == (30,) and len(res.params_history) == 31
    # The compiled loop is kept per make_rover (and penalty, optimiser, steps, nodes):
    # another start and step size compile nothing new, and land on the optimum too.
    from terrajax import _design  # private on purpose: the compiled loop's cache size

    compiled = _design._optimise_jit._cache_size()
    again = tj.optimise_design(
        SOIL, _shifted, {"dx": 0.01}, steps=30, learning_rate=0.004, nodes=DESIGN_NODES
    )
    assert _design._optimise_jit._cache_size() == compiled
    assert abs(float(again.params["dx"]) - best) <= step and again.limit == "mobility"


def test_traction_efficiency_best_slip():
    """best_slip is where d(F_x/s)/ds = 0, against a dense evaluation of wheel_forces."""
    wheel = _MOTOR_A.wheel
    load = 80.0
    te = tj.traction_efficiency(SOIL, wheel, load, nodes=DESIGN_NODES)
    # 200 states (a 0.002 step over [0.01, 0.4]), padded like traction_efficiency's
    # default grid: one compiled kernel.
    dense = np.linspace(0.01, 0.4, 200)
    f = tj.wheel_forces(
        SOIL, wheel, np.full(200, load), jnp.asarray(dense), np.zeros(200), nodes=DESIGN_NODES
    )
    eff = np.asarray(f.drawbar_pull) / dense
    deriv = np.gradient(eff, dense)
    k = int(np.argmax(eff))
    assert 0 < k < len(dense) - 1  # an interior maximum
    # The derivative changes sign (+ to -) within one dense step of best_slip.
    cross = np.nonzero((deriv[:-1] > 0) & (deriv[1:] <= 0))[0]
    assert len(cross) == 1
    s0 = dense[cross[0]] - (dense[cross[0] + 1] - dense[cross[0]]) * deriv[cross[0]] / (
        deriv[cross[0] + 1] - deriv[cross[0]]
    )
    assert float(te.best_slip) == pytest.approx(s0, abs=2e-3)
    assert float(te.best_effectiveness) == pytest.approx(eff.max(), rel=1e-3)
    # The returned curve is the same kernel.
    te_pull = np.interp(dense[::20], np.asarray(te.slip), np.asarray(te.drawbar_pull))
    assert te_pull == pytest.approx(np.asarray(f.drawbar_pull)[::20], rel=2e-3, abs=1e-2)


def test_required_torque_threshold():
    """At the returned torque limit the target slope is reached (not mobility-limited); at
    0.95x it is mobility-limited below the target."""
    target = math.radians(10.0)  # Motor-A (2 N m) stalls at ~6.8 deg; traction ~25 deg
    torque, status = tj.required_torque(SOIL, _MOTOR_A, target, nodes=DESIGN_NODES)
    torque = float(torque)
    assert int(status) == tj.RESULTS.successful
    assert torque > float(_MOTOR_A.torque_limit)
    # Python floats keep the rover's weak types: the compiled design function is reused.
    slope_at, _ = _design_slope(_MOTOR_A.replace(torque_limit=torque))
    slope_below, limit_below = _design_slope(_MOTOR_A.replace(torque_limit=0.95 * torque))
    assert slope_at >= target - 1e-6
    assert limit_below == "mobility"
    assert slope_below < target - math.radians(0.1)


# --------------------------------------------------------------------------
# Truthful status (issue 14, item 1), the torque bound (issue 13, item 3) and
# one traced solver per compiled function (issue 10, item 2).

#: Issue 14's reproduction: no cohesion and a tiny k_phi, the paper's rover
#: cannot be carried (each wheel's flat load is 35 kg * g / 4 = 85.8 N).
WEAK = SOIL.replace(c=0.0, kc=0.0, kphi=50.0)
CAPACITY = int(tj.RESULTS.load_exceeds_capacity)


def test_weak_soil_wheel_cannot_carry_its_load():
    """The premise, checked on the wheel alone: its sinkage solve fails at 85.8 N."""
    rover = tj.rovers.ishigami2006("B", "A")
    load = 35.0 * tj.EARTH / 4
    f = tj.wheel_forces(WEAK, rover.wheel, load, 0.1, 0.0, throw=False)
    assert int(f.status) == CAPACITY
    # ... and the capacity (F_z at h -> r) is far below the load: the largest
    # normal force on the wheel's whole sinkage range.
    h = jnp.linspace(0.01, 0.999, 50) * 0.09
    fz = tj.forces_at_sinkage(WEAK, rover.wheel, h, 0.1, 0.0).normal_force
    assert float(jnp.max(fz)) < 0.5 * load


@pytest.mark.parametrize("heading", [0.0, math.pi / 2])
def test_weak_soil_gives_no_slope(heading):
    """Climbing and crossing: NaN slope, status load_exceeds_capacity (was 0.008 deg and
    32.4 deg, both "successful")."""
    res = tj.max_slope(WEAK, tj.rovers.ishigami2006("B", "A"), heading=heading)
    assert math.isnan(float(res.slope))
    assert int(res.status) == CAPACITY
    assert res.limit == "trafficability"


def test_map_marks_unsupported_cells_with_the_reason():
    """Map on the weak soil, the paper's soil and dry sand (one compiled map): the
    weak soil's cells are all non-traversable with reason load_exceeds_capacity; on
    the others the map's first failing slope per heading brackets max_slope's limit.
    The grid is fine (0.4 deg): on it, dry sand at heading 35 deg once lost its
    steady state at 5.7 deg, where max_slope says 16.3 deg (one row's Newton
    iteration, warm-started from the row below, stalled at the edge of the
    bulldozing band, and a lost heading stays lost)."""
    rover = tj.rovers.ishigami2006("B", "A")
    slopes = np.radians(np.linspace(0.0, 40.0, 100))
    headings = np.radians([0.0, 35.0, 90.0])
    weak = tj.traversability_map(WEAK, rover, slopes, headings)
    assert np.all(np.asarray(weak.limit_code) != tj.LIMITS.index("none"))
    assert np.all(weak.reasons() == "load_exceeds_capacity")
    assert np.all(np.isnan(weak.max_slope_per_heading()))
    step = slopes[1] - slopes[0]
    for soil in (SOIL, tj.soils.get("wong-dry-sand")):
        good = tj.traversability_map(soil, rover, slopes, headings)
        for j, h in enumerate(headings.tolist()):
            # Python floats, as the test above: its compiled crossing search is reused
            # (a NumPy float64 heading, strongly typed, would compile it again).
            res = tj.max_slope(soil, rover, heading=h)
            last_ok = good.max_slope_per_heading()[j]
            # The grid's last traversable slope is within one grid step below the limit.
            assert last_ok <= float(res.slope) + 1e-9 < last_ok + step + 1e-9, h
            assert tj.LIMITS[good.limit_per_heading()[j]] == res.limit
        reasons = set(np.unique(good.reasons()))
        assert reasons <= {"none", "trafficability", "tipover", "soil_failure"}


def test_a_map_compiles_for_latency_by_its_cell_count(monkeypatch):
    """The report's 41 x 37 map (1517 cells) takes the latency tier although each
    axis is small either way; a 100 x 72 map (7200 cells) the throughput tier."""
    from terrajax import _traversability

    jitted = _traversability._map_cells_jit
    if getattr(jitted, "_fast", None) is None:  # a jaxlib without the options: one tier
        pytest.skip("no compile options on this jaxlib")
    # Its latency tier keeps LLVM at -O1 (its own override of the tier's -O0).
    assert jitted._fast[1]._options["xla_backend_optimization_level"] == 1
    monkeypatch.setattr(jitted, "_calls", 0)  # as in a fresh process ("auto" mode)
    rover = tj.rovers.ishigami2006("B", "A")

    def tier(n_slopes, n_headings):
        args = (SOIL, rover, jnp.zeros(n_slopes), jnp.zeros(n_headings), 1.0, NODES)
        return jitted._tier(args, {})[0]

    assert tier(41, 37) is jitted._fast[0]
    assert tier(100, 72) is jitted._top


@pytest.mark.parametrize("motor,torque", [("A", 2.0), ("A", 1.0), ("B", 10.0)])
def test_torque_bound(motor, torque):
    """torque_bound = asin(min(1, sum tau / r / (m g))), and max_slope never exceeds it."""
    rover = tj.rovers.ishigami2006(motor).replace(torque_limit=torque)
    res = tj.max_slope(SOIL, rover)
    expected = math.asin(min(1.0, 4 * torque / 0.09 / (35.0 * tj.EARTH)))
    assert float(res.torque_bound) == pytest.approx(expected, rel=1e-12)
    assert float(res.slope) <= float(res.torque_bound)


def _count_kernel_traces(monkeypatch, fn):
    """How often the wheel-force kernel is traced when tracing `fn` (no compile)."""
    # White-box on purpose: the count is a property of how the private solvers
    # are composed (one kernel copy each), which no public result shows.
    from terrajax import _force_balance

    calls = []
    kernel = _wheel_forces  # the unpatched kernel (each call patches afresh)

    def counting(*args, **kwargs):
        calls.append(1)
        return kernel(*args, **kwargs)

    monkeypatch.setattr(_force_balance, "_wheel_forces", counting)
    jax.jit(fn).trace()
    return len(calls)


def test_each_solver_is_traced_once(monkeypatch):
    """max_slope (both paths) and the map hold one copy of the wheel-force kernel
    (formerly several: nested roots, fallback starts unrolled in Python)."""
    # Private on purpose (see _count_kernel_traces): the solvers themselves.
    from terrajax import _climb, _crossing, _traversability

    rover = tj.rovers.ishigami2006("B", "A")
    slopes, headings = jnp.radians(jnp.arange(0.0, 30.0, 5.0)), jnp.array([0.0, 1.0])
    assert (
        _count_kernel_traces(
            monkeypatch, lambda: _climb.max_slope_climbing(SOIL, rover, 1.0, NODES)
        )
        == 1
    )
    assert (
        _count_kernel_traces(
            monkeypatch, lambda: _crossing.max_slope_crossing(SOIL, rover, 1.0, 1.0, NODES)
        )
        == 1
    )
    assert (
        _count_kernel_traces(
            monkeypatch,
            lambda: _traversability._map_cells(SOIL, rover, slopes, headings, 1.0, NODES),
        )
        == 1
    )


@pytest.mark.slow  # about 25 s: an acceptance check, run by `-m slow` and CI
def test_crossing_mobility_gradient_matches_finite_differences():
    """Crossing (heading 0.6 rad, Motor-A: mobility-limited), the slope's derivative
    through the joint implicit root (slip, body slip angle, slope) against central
    differences of the bisection result (step 1e-4 relative)."""
    base = tj.rovers.ishigami2006("A", "A")
    heading = 0.6

    def slope(p):
        rover = tj.kernels.unchecked_replace(base, mass=p[0], torque_limit=p[1])
        return tj.max_slope(SOIL.replace(c=p[2]), rover, heading=heading).slope

    p0 = jnp.array([35.0, 2.0, 800.0])
    assert tj.max_slope(SOIL, base, heading=heading).limit == "mobility"
    grad = jax.jit(jax.grad(slope))(p0)
    for i, rel in enumerate((1e-4, 1e-4, 2e-3)):  # c barely matters: FD noise
        h = 1e-4 * float(p0[i])
        e = jnp.zeros(3).at[i].set(h)
        fd = (float(slope(p0 + e)) - float(slope(p0 - e))) / (2 * h)
        assert float(grad[i]) == pytest.approx(fd, rel=rel), i
