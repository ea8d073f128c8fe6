"""Slope-limit result types: the `Limit` criteria, `classify_limit`, `MaxSlope`, torque bound.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._operating_point import OperatingPoint
from ._results import RESULTS
from ._rover import Rover

__all__ = [
    "FAILED",
    "LIMITS",
    "Limit",
    "MAX_BRACKET_STEPS",
    "MOBILITY",
    "NONE",
    "SOIL_FAILURE",
    "TIPOVER",
    "TIP_MARGIN",
    "TRAFFICABILITY",
    "MaxSlope",
    "classify_limit",
    "combine_limits",
    "torque_bound",
]


class Limit(enum.IntEnum):
    """Slope-limit criterion, stored as an int32 code in results (paper §4).

    mobility: some wheel's resistance torque reaches its motor's limit.
    trafficability: no steady state with slip <= s_max (and body slip angle
        <= `_balance_newton.BETA_MAX`) balances the slope-parallel weight; also where the
        soil cannot carry a wheel (the status then says why).
    tipover: some wheel load reaches zero.
    none: no criterion reached (traversable).
    soil_failure: the soil beside a wheel fails under its inclined load on
        the slope (Vesic's bearing capacity, `terrajax._bearing`).
    """

    mobility = 0
    trafficability = 1
    tipover = 2
    none = 3
    soil_failure = 4


#: Criterion names, indexed by code.
LIMITS = tuple(m.name for m in Limit)
MOBILITY, TRAFFICABILITY, TIPOVER, NONE, SOIL_FAILURE = (int(m) for m in Limit)
#: Code of a state (internal, never returned) whose wheel forces failed (reported as
#: TRAFFICABILITY with the failure's status).
FAILED = 5


def classify_limit(status, torque_ratio, soil_ratio):
    """Criterion code of one solved state, int32 (the one classification).

    Args:
        status: `RESULTS` code of the state (the worst of its parts).
        torque_ratio: max_i T_R,i / tau_i, -.
        soil_ratio: max_i V_i / V_ult,i (`soil_failure_ratio`), -.

    Returns:
        `Limit` code where the state is physical: a steady state is
        mobility-limited (torque ratio >= 1), else soil-failure-limited
        (soil ratio >= 1), else traversable; tip-over and no steady state are
        their own criteria. A failed wheel solve gives the internal `FAILED`.
    """
    steady = jnp.where(
        torque_ratio >= 1.0, MOBILITY, jnp.where(soil_ratio >= 1.0, SOIL_FAILURE, NONE)
    )
    code = jnp.where(
        status == RESULTS.successful,
        steady,
        jnp.where(
            status == RESULTS.tipover,
            TIPOVER,
            jnp.where(status == RESULTS.no_steady_state, TRAFFICABILITY, FAILED),
        ),
    )
    return code.astype(jnp.int32)


#: Evaluation budget of each bracketed search (Illinois converges in ~10-20).
MAX_BRACKET_STEPS = 60

#: Margin below the tip-over angle at which the other limits are searched:
#: a wheel with N -> 0 has no steady contact to evaluate.
TIP_MARGIN = 1e-4


class MaxSlope(NamedTuple):
    """Result of `max_slope`.

    Attributes:
        slope: Largest slope with no limit reached, rad; NaN where `status`
            is not successful.
        limit_code: Binding criterion as an int (a `Limit`, index into `LIMITS`).
        mobility_slope, trafficability_slope, tipover_slope: The critical
            angle of each criterion, rad (pi/2 where it is not reached below
            the tip-over angle, or, where another criterion binds first and
            the search stops there, not reached before it).
        operating_point: `OperatingPoint` at `slope` (no derivatives).
        status: `RESULTS` code, the worst of the parts at the limit: the
            searches (max_steps_reached) and the wheels' sinkage solves there
            (load_exceeds_capacity: the soil cannot carry the rover).
        torque_bound: asin(min(1, sum_i tau_i / r_i / (m g))), rad: the
            quasi-static upper bound of the climbing slope (the motors cannot
            push harder than their torque over the wheel radius).
        soil_failure_slope: Critical angle of the soil-failure criterion,
            rad (pi/2 as for the others).
    """

    slope: jax.Array
    limit_code: jax.Array
    mobility_slope: jax.Array
    trafficability_slope: jax.Array
    tipover_slope: jax.Array
    operating_point: OperatingPoint
    status: jax.Array
    torque_bound: jax.Array
    soil_failure_slope: jax.Array

    @property
    def limit(self):
        """Binding criterion: a `LIMITS` name ("mobility", "trafficability",
        "tipover", "soil_failure" or "none")."""
        code = np.asarray(self.limit_code)
        if code.ndim == 0:
            return LIMITS[int(code)]
        return np.array(LIMITS, dtype=object)[code]

    @property
    def slope_deg(self):
        return np.degrees(np.asarray(self.slope))


def torque_bound(rover: Rover):
    """Quasi-static climbing bound asin(min(1, sum_i tau_i / r_i / (m g))), rad.

    On a slope alpha climbing needs sum F_x = m g sin(alpha), and a wheel's
    thrust cannot exceed its torque limit over its radius.
    """
    n = rover.num_wheels
    tau = jnp.broadcast_to(rover.torque_limit, (n,))
    radius = jnp.broadcast_to(rover.wheel.radius, (n,))
    ratio = jnp.sum(tau / radius) / (rover.mass * rover.gravity)
    return jnp.arcsin(jnp.minimum(1.0, ratio))


def combine_limits(alpha_m, alpha_t, alpha_tip, alpha_s=None):
    """Binding limit = the smallest critical angle (ties: mobility first).

    Angles of mobility, trafficability, tip-over and (optional) soil failure.
    """
    if alpha_s is None:
        alpha_s = jnp.full_like(jnp.asarray(alpha_m), 0.5 * math.pi)
    candidates = jnp.stack(jnp.broadcast_arrays(alpha_m, alpha_t, alpha_tip, alpha_s), -1)
    order = jnp.asarray([MOBILITY, TRAFFICABILITY, TIPOVER, SOIL_FAILURE], jnp.int32)
    code = order[jnp.argmin(candidates, -1)]
    slope = jnp.min(candidates, -1)
    code = jnp.where(slope >= 0.5 * math.pi, NONE, code)
    return slope, code.astype(jnp.int32)
