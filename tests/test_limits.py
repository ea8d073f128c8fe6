"""Tests for terrajax._limits: max_slope against a brute-force scan, its
derivatives against finite differences, and the Moon/Earth comparison."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from terrajax._sinkage import _wheel_forces

SOIL = tj.soils.get("ishigami2006-regolith")
NODES = tj.DEFAULT_NODES


@jax.jit
def _grid_forces(soil, rover, alphas, slips):
    """Sum of drawbar pulls and per-wheel torques on an (alpha, slip) grid."""
    loads = tj.wheel_loads(rover, alphas, 0.0)[:, None, :]            # (A, 1, N)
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


@pytest.mark.parametrize("motor,shift", [("A", 0.0), ("A", 0.03), ("A", 0.015),
                                         ("B", 0.0), ("B", 0.03)])
def test_max_slope_matches_brute_force(motor, shift):
    rover = tj.rovers.ishigami2006(motor, cg_shift=shift)
    res = tj.max_slope(SOIL, rover)
    coarse, _ = brute_force(rover, COARSE, SLIPS)
    fine = jnp.asarray(coarse) + FINE_STEP * jnp.arange(0, 21)  # covers one coarse step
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
    assert float(a_b.slope) > float(a_a.slope) + math.radians(1.0)   # forward shift helps
    assert abs(float(b_b.slope) - float(b_a.slope)) < math.radians(0.3)  # ... not Motor-B
    assert float(b_a.operating_point.slip) == pytest.approx(1.0, abs=1e-6)


def _slope_of(p):
    soil = SOIL.replace(c=p["c"], phi=p["phi"])
    base = tj.rovers.ishigami2006()
    rover = tj.Rover(mass=p["mass"], wheel=tj.Wheel(radius=0.09, width=p["width"]),
                     wheel_positions=base.wheel_positions, cg_height=base.cg_height,
                     torque_limit=p["torque"], gravity=base.gravity).shift_cg(p["shift"])
    return tj.max_slope(soil, rover).slope


_grad = jax.jit(jax.grad(_slope_of))


@pytest.mark.parametrize("motor,torque", [("A", 2.0), ("B", 10.0)])
def test_gradient_matches_finite_differences(motor, torque):
    p0 = dict(c=800.0, phi=float(SOIL.phi), mass=35.0, width=0.11, torque=torque, shift=0.01)
    p0 = {k: jnp.asarray(v) for k, v in p0.items()}
    grad = _grad(p0)
    for name in p0:
        h = 1e-4 * abs(float(p0[name]))
        up = dict(p0, **{name: p0[name] + h})
        dn = dict(p0, **{name: p0[name] - h})
        # Eager calls reuse max_slope's compiled kernel.
        fd = float(_slope_of(up) - _slope_of(dn)) / (2 * h)
        g = float(grad[name])
        if motor == "B" and name == "torque":
            assert g == 0.0 and fd == 0.0   # trafficability-limited: torque does not bind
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
