"""Tests for terrajax._rover: the Rover pytree, wheel loads, operating point."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from terrajax import solvers

SOIL = tj.soils.get("ishigami2006-regolith")
WHEEL = tj.Wheel(radius=0.09, width=0.11)
BOX = [[0.2, 0.21], [0.2, -0.21], [-0.2, 0.21], [-0.2, -0.21]]


def test_validation_errors():
    with pytest.raises(ValueError, match="at least 3 wheels"):
        tj.Rover(
            mass=10.0,
            wheel=WHEEL,
            wheel_positions=[[0.1, 0.1], [-0.1, -0.1]],
            cg_height=0.1,
            torque_limit=1.0,
        )
    with pytest.raises(ValueError, match="mass"):
        tj.Rover(mass=0.0, wheel=WHEEL, wheel_positions=BOX, cg_height=0.1, torque_limit=1.0)
    with pytest.raises(ValueError, match="torque_limit"):
        tj.Rover(mass=1.0, wheel=WHEEL, wheel_positions=BOX, cg_height=0.1, torque_limit=-1.0)
    with pytest.raises(ValueError, match="support polygon"):
        tj.Rover(
            mass=1.0,
            wheel=WHEEL,
            wheel_positions=np.asarray(BOX) + [0.3, 0.0],
            cg_height=0.1,
            torque_limit=1.0,
        )
    with pytest.raises(ValueError, match="collinear"):
        tj.Rover(
            mass=1.0,
            wheel=WHEEL,
            wheel_positions=[[0.1, 0], [0.2, 0], [-0.1, 0]],
            cg_height=0.1,
            torque_limit=1.0,
        )
    with pytest.raises(ValueError, match="one value per wheel"):
        tj.Rover(mass=1.0, wheel=WHEEL, wheel_positions=BOX, cg_height=0.1, torque_limit=[1.0, 2.0])


def test_per_wheel_wheels_and_pytree():
    rover = tj.Rover(
        mass=20.0,
        wheel=[WHEEL, WHEEL, tj.Wheel(0.1, 0.12)],
        wheel_positions=[[0.2, 0.0], [-0.2, 0.2], [-0.2, -0.2]],
        cg_height=0.1,
        torque_limit=[1.0, 1.0, 2.0],
        gravity=tj.MOON,
    )
    assert rover.wheel.radius.shape == (3,)
    leaves = jax.tree_util.tree_leaves(rover)
    # mass, radius, width, grouser height and count, positions, height, torque, gravity
    assert len(leaves) == 9
    again = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(rover), leaves)
    assert float(again.gravity) == tj.MOON


@pytest.mark.parametrize("heading", [0.0, 0.7, math.pi / 2, 2.5])
def test_wheel_loads_satisfy_statics(heading):
    rover = tj.rovers.ishigami2006("A", "B")
    alpha = 0.3
    loads = np.asarray(tj.wheel_loads(rover, alpha, heading))
    x, y = np.asarray(rover.wheel_positions).T
    w = 35.0 * tj.EARTH
    h = 0.20
    np.testing.assert_allclose(loads.sum(), w * math.cos(alpha), rtol=1e-12)
    np.testing.assert_allclose(
        (x * loads).sum(), -h * w * math.sin(alpha) * math.cos(heading), atol=1e-10
    )
    np.testing.assert_allclose(
        (y * loads).sum(), -h * w * math.sin(alpha) * math.sin(heading), atol=1e-10
    )


def test_tipover_closed_form():
    rover = tj.rovers.ishigami2006("A", "A")
    # Symmetric 0.40 m wheelbase, H = 0.20 m: front wheels unload at atan(0.2/0.2).
    assert float(tj.tipover_slope(rover, 0.0)) == pytest.approx(math.pi / 4, rel=1e-12)
    loads = tj.wheel_loads(rover, math.pi / 4, 0.0)
    assert float(jnp.min(loads)) == pytest.approx(0.0, abs=1e-9)


def test_operating_point_straight_balances_gravity():
    rover = tj.rovers.ishigami2006("B", "A")
    slopes = np.radians([0.0, 10.0, 20.0, 30.0])
    op = tj.operating_point(SOIL, rover, slopes, 0.0)
    status = np.asarray(op.status)
    assert list(status) == [0, 0, 0, int(tj.RESULTS.no_steady_state)]
    pull = np.asarray(op.forces.drawbar_pull).sum(-1)
    np.testing.assert_allclose(pull[:3], 35 * tj.EARTH * np.sin(slopes[:3]), atol=1e-8)
    assert np.all(np.diff(np.asarray(op.slip)[:3]) > 0)
    # Rear wheels carry more when climbing.
    assert float(op.loads[2, 2]) > float(op.loads[2, 0])


#: Crossing states shared by the tests below (one compiled operating point: the same
#: rover structure, with a steering array, and the same slope shape).
CROSS_SLOPES = np.radians([10.0, 36.0, 42.0])
NO_STEER = [0.0] * 4


def _moment_and_force_balance(rover, op, slopes, heading):
    """Yaw moment about the centre of mass and in-plane force balance from the wheel
    forces at the operating point, in NumPy (N*m, N), and the wheel slips from the
    kinematics written out (omega_i = omega (1 + eta y_i / max|y|))."""
    pos = np.asarray(rover.wheel_positions)
    x, y = pos[:, 0], pos[:, 1]
    delta = np.asarray(rover.steering_angles)
    fx, fy = np.asarray(op.forces.drawbar_pull), -np.asarray(op.forces.side_force)
    bx = np.cos(delta) * fx - np.sin(delta) * fy
    by = np.sin(delta) * fx + np.cos(delta) * fy
    moment = (x * by - y * bx).sum(-1)
    w = float(rover.mass * rover.gravity)
    sa = np.sin(np.asarray(slopes))[..., None]
    force = np.stack([bx.sum(-1), by.sum(-1)], -1) - w * sa * np.array(
        [math.cos(heading), math.sin(heading)]
    )
    s, beta, eta = (np.asarray(v)[..., None] for v in (op.slip, op.slip_angle, op.yaw_differential))
    kappa = (
        np.where(s >= 0, 1 - s, 1 / (1 + s))
        * np.cos(beta - delta)
        / (1 + eta * y / np.abs(y).max())
    )
    slips = np.where(kappa <= 1, 1 - kappa, 1 / kappa - 1)
    return moment, force, slips


def test_operating_point_crossing_balances_gravity_and_yaw():
    """Heading 90 deg, no steering: the downhill wheels carry more and pull harder, so the
    rover holds its heading with a yaw differential (eta > 0: the uphill wheels turn
    faster). Force balance and yaw moment from the wheel forces are zero; at 36 deg the
    body slip angle is past 30 deg; at 42 deg there is no steady straight traverse."""
    rover = tj.rovers.ishigami2006("B", "A", steering=NO_STEER)
    op = tj.operating_point(SOIL, rover, CROSS_SLOPES, math.pi / 2)
    assert np.asarray(op.status).tolist() == [0, 0, int(tj.RESULTS.no_steady_state)]
    moment, force, slips = _moment_and_force_balance(rover, op, CROSS_SLOPES, math.pi / 2)
    w = 35 * 9.80665
    assert np.abs(moment[:2]).max() < 1e-8 * w * 0.21
    assert np.abs(force[:2]).max() < 1e-8 * w
    np.testing.assert_allclose(np.asarray(op.wheel_slip)[:2], slips[:2], atol=1e-12)
    # Uphill on the left: the rover slips to the right (beta_v < 0).
    assert np.all(np.asarray(op.slip_angle)[:2] < 0)
    assert float(op.slip_angle[1]) < -math.radians(30.0)
    # The Newton iteration starts at eta = 0: a moment there moved it (a real imbalance).
    assert np.all(np.asarray(op.yaw_differential)[:2] > 1e-3)


def test_crossing_operating_point_forces_carry_the_implicit_derivative():
    """Crossing, the operating point returns its Newton iteration's own forces at
    the solution (`known_value` in terrajax._solvers: no second evaluation in a forward
    program); the derivative of those forces with respect to a soil parameter
    (through the balance's implicit solution) matches central differences of
    the solved forces (step 1e-4 relative)."""
    rover = tj.rovers.ishigami2006("B", "A", steering=NO_STEER)
    slopes = jnp.radians(jnp.array([10.0, 20.0]))

    def torque(phi):
        return tj.operating_point(SOIL.replace(phi=phi), rover, slopes, math.pi / 2).forces.torque

    phi = SOIL.phi
    _, d_torque = jax.jit(lambda p: jax.jvp(torque, (p,), (jnp.ones_like(p),)))(phi)
    h = 1e-4 * phi
    fd = (np.asarray(torque(phi + h)) - np.asarray(torque(phi - h))) / (2 * h)
    assert np.all(np.abs(fd) > 0.01)  # the torques do depend on phi
    np.testing.assert_allclose(np.asarray(d_torque), fd, rtol=2e-4)


def test_front_steering_needs_a_large_yaw_differential():
    """Front wheels steered 15 deg: their side force turns the rover; the balance holds it
    with eta ~ 0.4 (checked from the wheel forces as above)."""
    d = math.radians(15.0)
    rover = tj.rovers.ishigami2006("B", "A", steering=[d, d, 0.0, 0.0])
    slopes = np.radians([10.0, 15.0, 20.0])
    op = tj.operating_point(SOIL, rover, slopes, math.pi / 2)
    assert np.asarray(op.status).tolist() == [0, 0, 0]
    moment, force, slips = _moment_and_force_balance(rover, op, slopes, math.pi / 2)
    assert np.abs(moment).max() < 1e-8 * 35 * 9.80665 * 0.21
    np.testing.assert_allclose(np.asarray(op.wheel_slip), slips, atol=1e-12)
    assert np.all(np.asarray(op.yaw_differential) > 0.3)


# --------------------------------------------------------------------------
# The solver layer (terrajax.solvers) on problems with known answers.


def test_worst_status_order():
    r = tj.RESULTS
    assert int(solvers.worst_status(r.successful, r.no_steady_state)) == r.no_steady_state
    assert int(solvers.worst_status(r.no_steady_state, r.tipover)) == r.tipover
    assert int(solvers.worst_status(r.tipover, r.load_exceeds_capacity)) == (
        r.load_exceeds_capacity
    )
    assert int(solvers.worst_status(r.load_exceeds_capacity, r.invalid_input)) == (r.invalid_input)
    per_wheel = jnp.array([[0, 0, 2, 0], [0, 4, 0, 0]])
    assert solvers.worst_status(per_wheel, axis=-1).tolist() == [2, 4]


def test_bracketed_root_status_and_aux():
    """x^3 = c on [0, 2]: root c^(1/3); aux x^2 interpolated there; no sign change
    reported; a tiny step budget reports max_steps_reached."""
    c = jnp.array([1.0, 2.0, 5.0, 20.0])
    root = jax.jit(solvers.bracketed_root, static_argnums=0, static_argnames="max_steps")
    cube = lambda x: x**3 - c
    res = root(cube, jnp.zeros(4), jnp.full(4, 2.0))
    np.testing.assert_allclose(res.root[:3], np.cbrt([1.0, 2.0, 5.0]), rtol=1e-11)
    assert res.bracketed.tolist() == [True, True, True, False]
    assert float(res.root[3]) == 2.0  # no root: the end with the smaller |f|
    assert res.status.tolist() == [0, 0, 0, 0]
    short = root(cube, jnp.zeros(4), jnp.full(4, 2.0), max_steps=4)
    assert short.status.tolist()[:3] == [int(tj.RESULTS.max_steps_reached)] * 3


def test_dense_newton_and_implicit_gradient():
    """x^2 + y^2 = p, x = q y: x = q sqrt(p / (1 + q^2)), y = sqrt(p / (1 + q^2)).

    The implicit derivative is checked against that closed form, in forward and
    reverse mode.
    """

    def residual(z, params, consts):
        p, q = params
        return jnp.stack([z[..., 0] ** 2 + z[..., 1] ** 2 - p, z[..., 0] - q * z[..., 1]], -1)

    def solve(p, q):
        fixed = jax.lax.stop_gradient((p, q))
        res = solvers.dense_newton(
            lambda z: (residual(z, fixed, ()), None),
            jnp.array([1.0, 1.0]),
            lower=-10.0,
            upper=10.0,
            max_step=(1.0, 1.0),
        )
        assert res.status.dtype == jnp.int32
        return solvers.implicit_root(residual, res.x, (p, q)), res

    # Each transformation compiled as one function (eagerly, every small operation
    # around the solver's loop would compile on its own).
    p, q = 3.0, 0.7
    (x, res) = jax.jit(solve)(p, q)
    assert bool(res.converged) and int(res.status) == 0
    y_true = math.sqrt(p / (1 + q * q))
    np.testing.assert_allclose(x, [q * y_true, y_true], rtol=1e-12)
    dy_dp = 0.5 / math.sqrt(p * (1 + q * q))
    dy_dq = -q * math.sqrt(p) * (1 + q * q) ** -1.5
    jac = jax.jit(jax.jacfwd(lambda a: solve(a[0], a[1])[0]))(jnp.array([p, q]))
    np.testing.assert_allclose(jac[1], [dy_dp, dy_dq], rtol=1e-10)
    np.testing.assert_allclose(jac[0], [q * dy_dp, y_true + q * dy_dq], rtol=1e-10)
    g = jax.jit(jax.grad(lambda a: solve(a[0], a[1])[0][1]))(jnp.array([p, q]))
    np.testing.assert_allclose(g, [dy_dp, dy_dq], rtol=1e-10)
    # Second derivative: the rule is differentiated again, with the root moving.
    d2y_dp2 = -0.25 * p**-1.5 / math.sqrt(1 + q * q)
    h = jax.jit(jax.grad(jax.grad(lambda a: solve(a, q)[0][1])))(p)
    np.testing.assert_allclose(h, d2y_dp2, rtol=1e-10)
    # A budget of two passes does not converge, and says so.
    fixed = (p, q)
    short = jax.jit(
        lambda: solvers.dense_newton(
            lambda z: (residual(z, fixed, ()), None),
            jnp.array([1.0, 1.0]),
            lower=-10.0,
            upper=10.0,
            max_step=(1.0, 1.0),
            max_steps=2,
        )
    )()
    assert int(short.status) == int(tj.RESULTS.max_steps_reached)


def test_dense_newton_stops_an_element_that_makes_no_progress():
    """x^2 + y^2 = p has no root for p < 0: the residual cannot fall below |p|, so that
    element stops unconverged after `stall_steps` passes without progress instead of
    holding the batch to `max_steps`; the solvable element beside it converges to the
    closed form as before. With `stall_steps=None` the same batch runs to `max_steps`."""

    def run(stall):
        def f(z):
            p = jnp.array([3.0, -1.0])
            return jnp.stack([z[..., 0] ** 2 + z[..., 1] ** 2 - p, z[..., 0] - 0.7 * z[..., 1]], -1)

        return jax.jit(
            lambda: solvers.dense_newton(
                lambda z: (f(z), None),
                jnp.ones((2, 2)),
                lower=-10.0,
                upper=10.0,
                max_step=(1.0, 1.0),
                max_steps=40,
                stall_steps=stall,
            )
        )()

    res = run(6)
    assert res.converged.tolist() == [True, False]
    y = math.sqrt(3.0 / (1 + 0.49))
    np.testing.assert_allclose(res.x[0], [0.7 * y, y], rtol=1e-12)
    assert int(res.status[1]) == int(tj.RESULTS.no_steady_state)
    # Stopped early: the passes that still cut its residual below 0.9 of its best, plus 6.
    assert int(res.steps[1]) < 20
    budget = run(None)
    assert int(budget.steps[1]) == 40
    assert int(budget.status[1]) == int(tj.RESULTS.max_steps_reached)


def test_elementwise_implicit_root_masks_singular_elements():
    """sqrt(p) as the root of x^2 - p: derivative 1 / (2 sqrt p); at a masked element
    (dr/dx = 0 there) the derivative is 0, not NaN (double where)."""

    def residual(x, p, consts):
        return x * x - p

    def root(p):
        x = jnp.where(p > 0, jnp.sqrt(jnp.where(p > 0, p, 1.0)), 0.0)
        return solvers.implicit_root(residual, x, p, elementwise=True)

    p = jnp.array([4.0, 0.25, 0.0])
    d = jax.vmap(jax.grad(lambda v: root(v)))(p)
    np.testing.assert_allclose(d[:2], [0.25, 1.0], rtol=1e-12)
    assert float(d[2]) == 0.0
    # d^2 sqrt(p)/dp^2 = -p^-1.5 / 4: the second derivative sees the root move.
    d2 = jax.vmap(jax.grad(jax.grad(lambda v: root(v))))(p[:2])
    np.testing.assert_allclose(d2, -0.25 * p[:2] ** -1.5, rtol=1e-12)
