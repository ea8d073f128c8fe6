"""Tests for terrajax._rover: the Rover pytree, wheel loads, operating point."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from terrajax._rover import tipover_slope

SOIL = tj.soils.get("ishigami2006-regolith")
WHEEL = tj.Wheel(radius=0.09, width=0.11)
BOX = [[0.2, 0.21], [0.2, -0.21], [-0.2, 0.21], [-0.2, -0.21]]


def test_validation_errors():
    with pytest.raises(ValueError, match="at least 3 wheels"):
        tj.Rover(mass=10.0, wheel=WHEEL, wheel_positions=[[0.1, 0.1], [-0.1, -0.1]],
                 cg_height=0.1, torque_limit=1.0)
    with pytest.raises(ValueError, match="mass"):
        tj.Rover(mass=0.0, wheel=WHEEL, wheel_positions=BOX, cg_height=0.1, torque_limit=1.0)
    with pytest.raises(ValueError, match="torque_limit"):
        tj.Rover(mass=1.0, wheel=WHEEL, wheel_positions=BOX, cg_height=0.1, torque_limit=-1.0)
    with pytest.raises(ValueError, match="support polygon"):
        tj.Rover(mass=1.0, wheel=WHEEL, wheel_positions=np.asarray(BOX) + [0.3, 0.0],
                 cg_height=0.1, torque_limit=1.0)
    with pytest.raises(ValueError, match="collinear"):
        tj.Rover(mass=1.0, wheel=WHEEL, wheel_positions=[[0.1, 0], [0.2, 0], [-0.1, 0]],
                 cg_height=0.1, torque_limit=1.0)
    with pytest.raises(ValueError, match="one value per wheel"):
        tj.Rover(mass=1.0, wheel=WHEEL, wheel_positions=BOX, cg_height=0.1,
                 torque_limit=[1.0, 2.0])


def test_per_wheel_wheels_and_pytree():
    rover = tj.Rover(mass=20.0, wheel=[WHEEL, WHEEL, tj.Wheel(0.1, 0.12)],
                     wheel_positions=[[0.2, 0.0], [-0.2, 0.2], [-0.2, -0.2]], cg_height=0.1,
                     torque_limit=[1.0, 1.0, 2.0], gravity=tj.MOON)
    assert rover.wheel.radius.shape == (3,)
    leaves = jax.tree_util.tree_leaves(rover)
    assert len(leaves) == 7  # mass, radius, width, positions, height, torque, gravity
    again = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(rover), leaves)
    assert float(again.gravity) == tj.MOON


@pytest.mark.parametrize("heading", [0.0, 0.7, math.pi / 2, 2.5])
def test_wheel_loads_satisfy_statics(heading):
    rover = tj.rovers.ishigami2006("A", "B")
    alpha = 0.3
    loads = np.asarray(tj.wheel_loads(rover, alpha, heading))
    x, y = np.asarray(rover.wheel_positions).T
    w = 35.0 * 9.80665
    h = 0.20
    np.testing.assert_allclose(loads.sum(), w * math.cos(alpha), rtol=1e-12)
    np.testing.assert_allclose((x * loads).sum(), -h * w * math.sin(alpha) * math.cos(heading),
                               atol=1e-10)
    np.testing.assert_allclose((y * loads).sum(), -h * w * math.sin(alpha) * math.sin(heading),
                               atol=1e-10)


def test_tipover_closed_form():
    rover = tj.rovers.ishigami2006("A", "A")
    # Symmetric 0.40 m wheelbase, H = 0.20 m: front wheels unload at atan(0.2/0.2).
    assert float(tipover_slope(rover, 0.0)) == pytest.approx(math.pi / 4, rel=1e-12)
    loads = tj.wheel_loads(rover, math.pi / 4, 0.0)
    assert float(jnp.min(loads)) == pytest.approx(0.0, abs=1e-9)


def test_operating_point_straight_balances_gravity():
    rover = tj.rovers.ishigami2006("B", "A")
    slopes = np.radians([0.0, 10.0, 20.0, 30.0])
    op = tj.operating_point(SOIL, rover, slopes, 0.0)
    status = np.asarray(op.status)
    assert list(status) == [0, 0, 0, int(tj.RESULTS.no_steady_state)]
    pull = np.asarray(op.forces.drawbar_pull).sum(-1)
    np.testing.assert_allclose(pull[:3], 35 * 9.80665 * np.sin(slopes[:3]), atol=1e-8)
    assert np.all(np.diff(np.asarray(op.slip)[:3]) > 0)
    # Rear wheels carry more when climbing.
    assert float(op.loads[2, 2]) > float(op.loads[2, 0])


def test_operating_point_crossing_balances_gravity():
    rover = tj.rovers.ishigami2006("B", "A")
    op = tj.operating_point(SOIL, rover, np.radians(10.0), math.pi / 2)
    assert int(op.status) == 0
    np.testing.assert_allclose(np.asarray(op.residual), 0.0, atol=1e-8)
    # Uphill on the left: the rover slips to the right (beta_v < 0).
    assert float(op.slip_angle) < 0
