"""Where the wheel meets the soil and how it slips: contact angles and kinematics.

SPEC.md §2-§4: the entry, exit and maximum-stress angles of the contact
patch at a sinkage, and the velocity ratio split into finite pieces (so that
the locked wheel, s = -1, has finite shear displacements).

References:
    Ishigami et al. (2006), eqs. (1)-(4); Wong & Reece (1967).
"""

from __future__ import annotations

import jax.numpy as jnp

from ._fastmath import acos_one_minus
from ._params import Soil, Wheel

__all__ = ["contact_angles", "slip_kinematics"]


# --------------------------------------------------------------------------
# Angles (SPEC §3).


def _safe_half_angle(x):
    """acos(1 - x) = 2 asin(sqrt(x/2)) for x in [0, 2], with a finite gradient at x = 0.

    d/dx acos(1 - x) is infinite at x = 0; the double `where` returns the
    value 0 there with zero gradient instead of NaN.
    """
    positive = x > 0
    x_safe = jnp.where(positive, x, 1.0)
    return jnp.where(positive, acos_one_minus(x_safe), 0.0)


def contact_angles(soil: Soil, wheel: Wheel, sinkage, slip):
    """Entry, exit and maximum-stress angles (SPEC §3).

    Args:
        soil: Soil parameters (uses a0, a1, lam).
        wheel: Wheel geometry (uses radius, m).
        sinkage: h, m, in (0, radius).
        slip: Slip ratio in [-1, 1].

    Returns:
        (theta_f, theta_r, theta_m), rad.
    """
    ratio = sinkage / wheel.radius
    theta_f = _safe_half_angle(ratio)
    # At lam = 0 the true d(theta_r)/d(lam) is infinite (theta_r ~ -sqrt(2 lam h/r));
    # the safe form returns the derivative of the lam = 0 branch, which is 0.
    theta_r = -_safe_half_angle(soil.lam * ratio)
    theta_m = (soil.a0 + soil.a1 * slip) * theta_f
    return theta_f, theta_r, theta_m


# --------------------------------------------------------------------------
# Kinematics (SPEC §2, §4).


def slip_kinematics(slip):
    """Split the velocity ratio kappa into finite pieces.

    Returns (driving, q, locked, w): for driving (s >= 0) kappa = 1 - s enters
    j directly and w = 1; for braking kappa = 1/(1+s) = w is factored out of
    j = A * w with q = 1 + s, so that the locked wheel (q = 0, kappa = inf)
    is the finite limit sign(A) of the shear factor.
    """
    driving = slip >= 0
    q = jnp.where(driving, 1.0, 1.0 + slip)
    locked = q <= 0
    w = 1.0 / jnp.where(locked, 1.0, q)
    return driving, q, locked, w
