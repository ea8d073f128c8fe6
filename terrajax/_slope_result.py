"""Slope-limit result types: limit codes, `MaxSlope`, the torque bound.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._operating_point import OperatingPoint
from ._rover import Rover

__all__ = [
    "FAILED",
    "LIMITS",
    "MAX_BRACKET_STEPS",
    "MOBILITY",
    "NONE",
    "TIPOVER",
    "TIP_MARGIN",
    "TRAFFICABILITY",
    "MaxSlope",
    "combine_limits",
    "torque_bound",
]


LIMITS = ("mobility", "trafficability", "tipover", "none")
MOBILITY, TRAFFICABILITY, TIPOVER, NONE = range(4)
#: Code of a state (internal, never returned) whose wheel forces failed (reported as
#: TRAFFICABILITY with the failure's status).
FAILED = 4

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
        limit_code: Binding criterion as an int (index into `LIMITS`).
        mobility_slope, trafficability_slope, tipover_slope: The critical
            angle of each criterion, rad (pi/2 where it is not reached below
            the tip-over angle).
        operating_point: `OperatingPoint` at `slope` (no derivatives).
        status: `RESULTS` code, the worst of the parts at the limit: the
            searches (max_steps_reached) and the wheels' sinkage solves there
            (load_exceeds_capacity: the soil cannot carry the rover).
        torque_bound: asin(min(1, sum_i tau_i / r_i / (m g))), rad: the
            quasi-static upper bound of the climbing slope (the motors cannot
            push harder than their torque over the wheel radius).
    """

    slope: jax.Array
    limit_code: jax.Array
    mobility_slope: jax.Array
    trafficability_slope: jax.Array
    tipover_slope: jax.Array
    operating_point: OperatingPoint
    status: jax.Array
    torque_bound: jax.Array

    @property
    def limit(self):
        """Binding criterion: "mobility", "trafficability", "tipover" (or "none")."""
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


def combine_limits(alpha_m, alpha_t, alpha_tip):
    """Binding limit = the smallest critical angle (ties: mobility first)."""
    candidates = jnp.stack(jnp.broadcast_arrays(alpha_m, alpha_t, alpha_tip), -1)
    code = jnp.argmin(candidates, -1)
    slope = jnp.min(candidates, -1)
    code = jnp.where(slope >= 0.5 * math.pi, NONE, code)
    return slope, code.astype(jnp.int32)
