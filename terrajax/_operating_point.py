"""Steady operating point of a rover on a slope (SPEC §6).

The steady operating point is the common wheel slip (and, when crossing, the
body slip angle and the yaw differential) at which the wheel forces balance
the slope-parallel part of gravity and the yaw moment about the centre of
mass. Climbing straight up (psi = 0, no steering) it is a scalar bracketed
root in the slip; otherwise a damped Newton iteration on (slip, body slip
angle, yaw differential) (`_balance_newton`); the residual is `_force_balance`'s. Both solvers
come from `terrajax._solvers` and the solutions are re-attached with
`implicit_root`, so derivatives with respect to the soil, the rover and the
slope come from the implicit function theorem at the solution, not from
unrolling iterations.

Yaw. A straight steady traverse needs zero yaw moment: on a side slope the
downhill wheels carry more load and pull harder at the same slip, which
turns the rover uphill. The rover holds its heading with a differential
wheel-speed command (each wheel has its own motor, as on the paper's test
bed): omega_i = omega (1 + eta y_i / max|y|), eta the yaw differential.
Where no |eta| < `_balance_newton.ETA_MAX` with every wheel's slip <= s_max balances the
moment, no steady straight traverse exists (`no_steady_state`).

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._balance_newton import attach_balance_derivative, solve_balance
from ._contact import DEFAULT_NODES
from ._force_balance import (
    balance_of,
    kernel_status,
    rover_forces,
    wheel_kinematics,
)
from ._forces import WheelForces
from ._jit import jit
from ._params import Soil, check_finite_array, is_concrete
from ._results import RESULTS
from ._rover import SLIP_MIN, Rover, wheel_loads
from ._solvers import (
    bracketed_root,
    default_tolerance,
    implicit_root,
    known_value,
    worst_status,
)

__all__ = [
    "OperatingPoint",
    "compose_operating_point",
    "is_straight",
    "operating_point",
    "unchecked_operating_point",
]

# --------------------------------------------------------------------------
# Operating point.


class OperatingPoint(NamedTuple):
    """Steady motion of a rover on a slope.

    Attributes:
        slip: Body slip ratio s (common wheel command), -.
        slip_angle: Body slip angle beta_v, rad.
        yaw_differential: eta, -: wheel i turns at omega (1 + eta y_i / max|y|)
            to hold the yaw moment (0 climbing straight up).
        wheel_slip: Per-wheel slip ratio, (..., N).
        wheel_slip_angle: Per-wheel slip angle beta_v - delta_i, rad, (..., N).
        loads: Normal loads N_i, N, (..., N).
        forces: `WheelForces` of every wheel, (..., N) fields.
        torque_ratio: max_i T_R,i / tau_limit,i, - (>= 1: mobility limit reached).
        residual: `balance_of` at the solution: force balance / weight (2)
            and yaw moment / (m g max|y|), (..., 3).
        status: `RESULTS` code, the worst of the parts (see `worst_status`):
            successful, no_steady_state (no slip <= s_max, body slip angle
            <= BETA_MAX and yaw differential < ETA_MAX (`_balance_newton`) balances gravity and
            the yaw moment: no steady straight traverse),
            tipover (some N_i <= 0), or a wheel's sinkage-solve failure
            (load_exceeds_capacity: the soil cannot carry that wheel's load).
    """

    slip: jax.Array
    slip_angle: jax.Array
    yaw_differential: jax.Array
    wheel_slip: jax.Array
    wheel_slip_angle: jax.Array
    loads: jax.Array
    forces: WheelForces
    torque_ratio: jax.Array
    residual: jax.Array
    status: jax.Array

    @property
    def torques(self):
        """Resistance torque of every wheel, N*m."""
        return self.forces.torque

    @property
    def sinkages(self):
        """Sinkage of every wheel, m."""
        return self.forces.sinkage

    @property
    def stalled(self):
        """True where some motor's torque limit is reached (mobility limit)."""
        return self.torque_ratio >= 1.0

    @property
    def yaw_moment(self):
        """Residual yaw moment of the wheel forces about the centre of mass, N*m."""
        return self.residual[..., 2]


def compose_operating_point(
    rover, slope, heading, slip, slip_angle, loads, forces, steady, yaw=None
):
    """`OperatingPoint` from a solved (slip, slip_angle, yaw differential) and the forces there.

    The status is the worst of its parts: tip-over (some N_i <= 0), no steady
    state (`steady` False), and every wheel's sinkage-solve status (a wheel the
    soil cannot carry gives `load_exceeds_capacity`).
    """
    yaw = jnp.zeros_like(slip) if yaw is None else yaw
    wslip, wbeta = wheel_kinematics(rover, slip, slip_angle, yaw)
    ratio = jnp.max(forces.torque / rover.torque_limit, -1)
    residual = balance_of(rover, forces, slope, heading)
    tipped = jnp.min(loads, -1) <= 0
    status = worst_status(
        jnp.where(tipped, RESULTS.tipover, RESULTS.successful),
        jnp.where(steady, RESULTS.successful, RESULTS.no_steady_state),
        kernel_status(forces, loads),
    )
    return OperatingPoint(
        slip=slip,
        slip_angle=slip_angle,
        yaw_differential=yaw,
        wheel_slip=wslip,
        wheel_slip_angle=wbeta,
        loads=loads,
        forces=forces,
        torque_ratio=ratio,
        residual=residual,
        status=status,
    )


def _straight_pull(s, params, consts, *, nodes):
    """Climbing straight up: sum F_x(s, N_i) / (m g) - sin(alpha), elementwise in s."""
    soil, rover, slope = params
    loads = wheel_loads(rover, slope, 0.0)
    forces = rover_forces(soil, rover, loads, s, 0.0, nodes)
    return jnp.sum(forces.drawbar_pull, -1) / (rover.mass * rover.gravity) - jnp.sin(slope)


def _straight_slip(soil, rover, slope, s_max, nodes):
    """Climbing straight up: the slip with sum F_x(s, N_i) = m g sin(alpha).

    Returns (slip, found); found is False when even s_max is not enough.
    """
    dtype = jnp.result_type(slope, rover.mass, soil.c)
    params = (soil, rover, slope)
    fixed = jax.lax.stop_gradient(params)
    lo = jnp.full(jnp.shape(slope), SLIP_MIN, dtype)
    hi = jnp.broadcast_to(jnp.asarray(s_max, dtype), jnp.shape(slope))
    res = bracketed_root(
        lambda s: _straight_pull(s, fixed, (), nodes=nodes), lo, hi, tol=default_tolerance(dtype)
    )
    found = res.bracketed
    s = jax.lax.stop_gradient(res.root)
    # Double where: the implicit derivative only where a root was found.
    s_safe = jnp.where(found, s, 0.5 * (lo + hi))
    s_imp = implicit_root(
        functools.partial(_straight_pull, nodes=nodes), s_safe, params, elementwise=True
    )
    return jnp.where(found, s_imp, s), found


def _forces_of(soil, rover, loads, slip, slip_angle, yaw, *, nodes):
    return rover_forces(soil, rover, loads, slip, slip_angle, nodes, yaw)


def is_straight(rover, heading) -> bool:
    """Straight climbing (psi = 0, no steering) known at trace time?"""
    if not is_concrete(heading) or np.any(np.asarray(heading) != 0):
        return False
    if rover.steering is None:
        return True
    return is_concrete(rover.steering) and bool(np.all(np.asarray(rover.steering) == 0))


def unchecked_operating_point(soil, rover, slope, heading, s_max, nodes, straight, guess=None):
    """`operating_point` without host-side validation (traceable; `straight` static)."""
    slope = jnp.asarray(slope)
    heading = jnp.asarray(heading)
    loads = wheel_loads(rover, slope, heading)
    if straight:
        slip, steady = _straight_slip(soil, rover, slope, s_max, nodes)
        slip_angle = yaw = jnp.zeros_like(slip)
        # The forces at the root (the bracketed search interpolates its root).
        forces = rover_forces(soil, rover, loads, slip, slip_angle, nodes, yaw)
    else:
        sol = solve_balance(soil, rover, slope, heading, s_max, nodes, guess)
        slip, slip_angle, yaw = attach_balance_derivative(soil, rover, slope, heading, nodes, sol)
        steady = sol.converged & sol.within
        # The iteration's own forces at its last iterate (the returned one), with
        # the derivative of the solution attached only when one is taken: no
        # second copy of the kernel in a forward program (compile 9.5 -> 8.4 s).
        forces = known_value(
            functools.partial(_forces_of, nodes=nodes),
            sol.forces,
            soil,
            rover,
            loads,
            slip,
            slip_angle,
            yaw,
        )
    return compose_operating_point(
        rover, slope, heading, slip, slip_angle, loads, forces, steady, yaw
    )


_operating_point_jit = jit(
    unchecked_operating_point, latency_bound=True, static_argnames=("nodes", "straight")
)


def operating_point(
    soil: Soil, rover: Rover, slope, heading=0.0, *, s_max=1.0, nodes: int = DEFAULT_NODES
) -> OperatingPoint:
    """Steady operating point of a rover on a slope (SPEC §6).

    Finds the common slip s (and, unless climbing straight up with no
    steering, the body slip angle beta_v) at which
    sum_i R(delta_i) (F_x,i, -F_y,i) = m g sin(alpha) (cos psi, sin psi).
    Climbing straight up (heading exactly 0 and zero steering, known at trace
    time) this is a bracketed scalar root on s in [-0.5, s_max]; otherwise a
    damped Newton iteration on (s, beta_v, eta) from (0.1, 0, 0), which
    follows the low-slip solution, balancing the yaw moment about the centre
    of mass as well with the yaw differential eta (wheel i turns at
    omega (1 + eta y_i / max|y|)). Climbing straight up the yaw moment of a
    left-right symmetric rover is zero and eta = 0 (an asymmetric rover's
    moment is reported in `residual[..., 2]`). Derivatives come from the
    implicit function theorem. Like `max_slope`, the first 16 top-level calls
    run a program compiled for latency (`terrajax.set_compile_mode`).

    Args:
        soil: `Soil`.
        rover: `Rover`.
        slope: alpha, rad (scalar or array).
        heading: psi, rad, from the uphill direction (+pi/2: uphill on the left).
        s_max: Largest admissible slip (default 1.0).
        nodes: Quadrature nodes per panel (static).

    Returns:
        `OperatingPoint`; its `status` is the worst of its parts: successful,
        no_steady_state, tipover, or a wheel's sinkage-solve failure
        (load_exceeds_capacity where the soil cannot carry a wheel's load);
        `stalled` flags the mobility limit.

    References:
        Ishigami et al. (2006), §4; SPEC.md §6.
    """
    check_finite_array("slope", slope)
    check_finite_array("heading", heading)
    return _operating_point_jit(
        soil, rover, slope, heading, s_max, nodes, is_straight(rover, heading)
    )
