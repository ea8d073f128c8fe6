"""Wheel kinematics and the steady-state force balance of a rover (SPEC §6).

From the body motion (slip s, body slip angle beta_v, yaw differential eta)
to each wheel's slip and slip angle, the wheel forces there, and the
dimensionless residual of the steady state: the traction in the slope plane
against the slope-parallel weight, and the yaw moment about the centre of
mass; and the status and placeholders of a set of wheel forces.
`_operating_point` solves the residual for the steady motion.

Yaw differential. Each wheel has its own motor (as on the paper's test bed):
omega_i = omega (1 + eta y_i / max|y|), so eta turns the rover without
steering.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._contact import DEFAULT_NODES
from ._forces import WheelForces
from ._results import RESULTS
from ._rover import Rover, wheel_loads
from ._wheel_forces import unchecked_wheel_forces as _wheel_forces
from ._solvers import worst_status

__all__ = [
    "balance_of",
    "balance_residual",
    "kernel_status",
    "placeholder_forces",
    "rover_forces",
    "traction",
    "wheel_kinematics",
    "yaw_moment",
]


def _side_lever(rover):
    """y_i / max_j |y_j|, (N,): where the yaw differential acts."""
    y = rover.wheel_positions[:, 1]
    return y / jnp.max(jnp.abs(y))


def wheel_kinematics(rover: Rover, slip, slip_angle, yaw=0.0):
    """Per-wheel slip ratio and slip angle from the body slip, slip angle and yaw differential.

    The body slip s is defined by SPEC §2 with the body speed v as v_x (so
    that straight motion gives s_i = s); wheel i turns at
    omega (1 + eta y_i / max|y|) (eta = `yaw`, 0: one common speed) and
    moves at v cos(beta_i) along its own axis with beta_i = beta_v - delta_i.

    Returns:
        (wheel_slip, wheel_slip_angle), each (..., N).
    """
    slip = jnp.asarray(slip)[..., None]
    steering = rover.steering_angles
    beta = jnp.asarray(slip_angle)[..., None] - steering
    radius = jnp.broadcast_to(rover.wheel.radius, steering.shape)
    # kappa = v_x / (r omega): body ratio, then per wheel.
    driving = slip >= 0
    kappa_body = jnp.where(driving, 1.0 - slip, 1.0 / jnp.where(driving, 1.0, 1.0 + slip))
    speed = 1.0 + jnp.asarray(yaw)[..., None] * _side_lever(rover)
    kappa = kappa_body * jnp.cos(beta) * jnp.mean(radius) / radius / speed
    rolls_slow = kappa <= 1.0
    wheel_slip = jnp.where(rolls_slow, 1.0 - kappa, 1.0 / jnp.where(rolls_slow, 1.0, kappa) - 1.0)
    return jnp.clip(wheel_slip, -1.0, 1.0), beta


def rover_forces(soil, rover, loads, slip, slip_angle, nodes, yaw=0.0, state_only=False):
    """Wheel forces of every wheel at body (slip, slip_angle, yaw differential) and loads.

    With `state_only`, the forces are differentiable in (slip, slip_angle,
    yaw) only, with soil, rover and loads held constant (their tangents are
    dropped: for an iteration that has stopped their gradients), and each
    wheel's forces are differentiated in its own two state inputs (wheel
    slip, wheel slip angle) once, however many tangents the caller pushes: a
    3-column Newton Jacobian then costs 2 kernel tangents, not 3 (measured
    1.19 -> 0.95 ms for 8 rover states; benchmarks/README.md).
    """
    wslip, wbeta = wheel_kinematics(rover, slip, slip_angle, yaw)
    # Keep the kernel in its domain where a wheel is unloaded (tip-over cells,
    # masked by the caller): the double-where keeps NaN out of the gradients.
    floor = 1e-6 * rover.mass * rover.gravity
    safe = jnp.where(loads > floor, loads, floor)
    # Broadcast explicitly: the kernel wants states of one shape.
    safe, wslip, wbeta = jnp.broadcast_arrays(safe, wslip, wbeta)
    if state_only:
        return _state_forces(soil, rover, safe, nodes)(wslip, wbeta)
    return _wheel_forces(soil, rover.wheel, safe, wslip, wbeta, rover.gravity, nodes)


def _state_forces(soil, rover, loads, nodes):
    """(wheel slip, wheel slip angle) -> `WheelForces`, the JVP through two kernel tangents."""
    soil, rover, loads = jax.lax.stop_gradient((soil, rover, loads))

    def kernel(wslip, wbeta):
        return _wheel_forces(soil, rover.wheel, loads, wslip, wbeta, rover.gravity, nodes)

    @jax.custom_jvp
    def forces(wslip, wbeta):
        return kernel(wslip, wbeta)

    @forces.defjvp
    def _jvp(primals, tangents):
        one, zero = jnp.ones_like(primals[0]), jnp.zeros_like(primals[0])
        # The two partial derivatives, independent of the caller's tangents (so
        # computed once under a vmap over them).
        out, partials = jax.vmap(lambda t: jax.jvp(kernel, primals, t), out_axes=(None, 0))(
            (jnp.stack([one, zero]), jnp.stack([zero, one]))
        )

        def combine(d, value):
            if not jnp.issubdtype(value.dtype, jnp.inexact):  # status, step counts
                return np.zeros(value.shape, jax.dtypes.float0)
            return d[0] * tangents[0] + d[1] * tangents[1]

        return out, jax.tree_util.tree_map(combine, partials, out)

    return forces


def _body_forces(rover, forces):
    """Per-wheel forces on the rover in the body frame, R(delta_i) (F_x, -F_y), N."""
    c, s = jnp.cos(rover.steering_angles), jnp.sin(rover.steering_angles)
    fx, fy = forces.drawbar_pull, -forces.side_force
    return c * fx - s * fy, s * fx + c * fy


def traction(rover, forces, slip_angle=None):
    """Sum over wheels of R(delta_i) (F_x, -F_y), body frame, N: (..., 2)."""
    bx, by = _body_forces(rover, forces)
    return jnp.stack([jnp.sum(bx, -1), jnp.sum(by, -1)], -1)


def yaw_moment(rover, forces):
    """Yaw moment of the wheel forces about the centre of mass, N*m, (...).

    sum_i (x_i F_y,i^body - y_i F_x,i^body), about the slope normal through
    the centre of mass (gravity passes through it and adds none). The
    wheels' own aligning moments are not in the wheel model.
    """
    bx, by = _body_forces(rover, forces)
    x, y = rover.wheel_positions[:, 0], rover.wheel_positions[:, 1]
    return jnp.sum(x * by - y * bx, -1)


def _yaw_scale(rover):
    """m g max|y|, N*m: the yaw moment's scale in the dimensionless residual."""
    return rover.mass * rover.gravity * jnp.max(jnp.abs(rover.wheel_positions[:, 1]))


def balance_of(rover, forces, slope, heading):
    """Steady-state residual of given wheel forces, (..., 3), no unit.

    (sum_i R(delta_i) (F_x,i, -F_y,i) / (m g) - sin(alpha) (cos psi, sin psi),
    yaw moment / (m g max|y|)).
    """
    weight = rover.mass * rover.gravity
    need = jnp.sin(slope)[..., None] * jnp.stack(
        jnp.broadcast_arrays(jnp.cos(heading), jnp.sin(heading)), -1
    )
    force = traction(rover, forces) / weight - need
    yaw = yaw_moment(rover, forces) / _yaw_scale(rover)
    return jnp.concatenate([force, yaw[..., None]], -1)


def balance_residual(soil, rover, slope, heading, slip, slip_angle, yaw=0.0, nodes=DEFAULT_NODES):
    """`balance_of` at body (slip, slip_angle, yaw differential), (..., 3), no unit."""
    loads = wheel_loads(rover, slope, heading)
    forces = rover_forces(soil, rover, loads, slip, slip_angle, nodes, yaw)
    return balance_of(rover, forces, slope, heading)


def placeholder_forces(shape, dtype) -> WheelForces:
    """`WheelForces` of a state shape that no kernel computed (NaN values).

    Seeds loop carries without tracing the kernel once more; its status is
    max_steps_reached (nothing was solved).
    """
    ints = {"status": RESULTS.max_steps_reached, "num_steps": 0}
    return WheelForces(
        **{
            name: jnp.full(shape, ints[name], jnp.int32)
            if name in ints
            else jnp.full(shape, jnp.nan, dtype)
            for name in WheelForces._fields
        }
    )


def kernel_status(forces: WheelForces, loads=None):
    """Worst sinkage-solve status over the wheels, (...).

    With `loads`, unloaded wheels (N_i <= 0, tip-over: their kernel ran at a
    floor load) are left out.
    """
    status = forces.status
    if loads is not None:
        status = jnp.where(loads > 0, status, RESULTS.successful)
    return worst_status(status, axis=-1)
