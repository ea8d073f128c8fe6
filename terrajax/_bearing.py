"""Soil failure beside a wheel on a slope: Vesic's bearing capacity of the contact patch.

The paper (§4.2) ends by redefining the crossing trafficability limit as a
limit of the soil's bearing capacity: the soil on the downhill side of a wheel
gives way "as in a snow avalanche" once the side force exceeds what it can
bear. Geotechnically this is the general shear failure of a shallow footing
under an inclined load on ground that falls away in the direction of the
load, the case of the bearing-capacity equation with load-inclination,
ground-inclination and base-tilt factors (Hansen 1970; Vesic 1973, 1975).

The wheel's contact patch is the footing: width b (along the wheel axis, the
direction of the side force), length l = r (sin theta_f - sin theta_r) (the
chord of the patch), embedded at the sinkage h. It carries the normal load
V = N_i and the lateral load H = |F_y,i| along its axis, both resolved normal
and parallel to the slope (the footing's base). The ground falls away beside
the wheel at the slope's inclination along the wheel axis,
sin(beta_i) = sin(alpha) |sin(psi - delta_i)| (0 climbing straight up, alpha
crossing at right angles), and the base is tilted by the same angle. Vesic's
ultimate load, with gamma = rho g and q = gamma h::

    V_ult = b l [c N_c s_c d_c i_c g_c b_c + q N_q s_q d_q i_q g_q b_q
                 + 1/2 gamma B N_g s_g d_g i_g g_g b_g]

    N_q = exp(pi tan phi) tan^2(pi/4 + phi/2), N_c = (N_q - 1) cot phi,
    N_g = 2 (N_q + 1) tan phi
    B = min(b, l), L = max(b, l)
    s_c = 1 + (N_q / N_c)(B / L), s_q = 1 + (B / L) tan phi, s_g = 1 - 0.4 B / L
    k = h / B, d_c = 1 + 0.4 k, d_q = 1 + 2 tan phi (1 - sin phi)^2 k, d_g = 1
    i_q = (1 - H / (V + b l c cot phi))^m, i_g = (...)^(m + 1),
    m = (2 + b / l) / (1 + b / l)    (H along b)
    g_q = g_g = (1 - tan beta)^2, b_q = b_g = (1 - beta tan phi)^2
    f_c = f_q - (1 - f_q) / (N_c tan phi)   for f = i, g, b

The soil fails where V / V_ult >= 1 (`soil_failure_ratio`). Every input is a
soil or wheel parameter (c, phi, rho), the wheel state (h, theta_f, theta_r,
F_y, N) or the slope geometry: nothing is fitted to the paper's rover.

Validity: Vesic's ground factor assumes beta < phi (a steeper dry slope fails
by itself); tan(beta) is capped at 1 (g = 0) and each term is kept >= 0, so
the capacity only falls. The shallow-footing depth factor is used for
k = h / B <= 1 (a wheel sinks less than its width).

References:
    A. S. Vesic, "Analysis of ultimate loads of shallow foundations",
    J. Soil Mech. Found. Div. ASCE 99(SM1), 45-73, 1973; A. S. Vesic,
    "Bearing capacity of shallow foundations", ch. 3 of Foundation
    Engineering Handbook (Winterkorn & Fang, eds.), 1975; J. Brinch Hansen,
    "A revised and extended formula for bearing capacity", Danish
    Geotechnical Institute Bull. 28, 1970; J. E. Bowles, Foundation Analysis
    and Design, 5th ed., 1996, Tables 4-1, 4-5; Ishigami et al. (2006), §4.2.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._jit import jit

__all__ = [
    "BearingCapacity",
    "lateral_bearing_capacity",
    "soil_failure_ratio",
    "wheel_ground_inclination",
]


class BearingCapacity(NamedTuple):
    """Vesic bearing capacity of a wheel's contact patch (`lateral_bearing_capacity`).

    Attributes:
        capacity: Ultimate normal load V_ult, N.
        ratio: V / V_ult, - (>= 1: the soil beside the wheel fails).
        pressure: Ultimate bearing pressure q_ult = V_ult / (b l), Pa.
        area: Footing area b l, m^2.
        inclination: Load-inclination base 1 - H / (V + b l c cot phi), -.
    """

    capacity: jax.Array
    ratio: jax.Array
    pressure: jax.Array
    area: jax.Array
    inclination: jax.Array


def _safe_pow(x, p):
    """x**p for x >= 0 with finite gradients at x = 0 (double where)."""
    pos = x > 0
    return jnp.where(pos, jnp.where(pos, x, 1.0) ** p, 0.0)


@jit
def lateral_bearing_capacity(
    soil, width, radius, sinkage, theta_f, theta_r, normal_load, lateral_load, ground_slope, gravity
) -> BearingCapacity:
    """Vesic's bearing capacity of a wheel patch under an inclined load on a slope.

    Elementwise over broadcast arrays; see the module docstring for the
    equations.

    Args:
        soil: `Soil` (c in Pa, phi in rad, rho in kg/m^3).
        width: Wheel width b, m.
        radius: Wheel radius r, m.
        sinkage: h, m (footing depth).
        theta_f, theta_r: Entry and exit angles, rad (patch length
            r (sin theta_f - sin theta_r)).
        normal_load: V, N (normal to the slope).
        lateral_load: H, N, along the wheel axis (its magnitude is used).
        ground_slope: beta, rad: inclination of the ground falling away beside
            the wheel, and the tilt of the patch (>= 0).
        gravity: m/s^2.

    Returns:
        `BearingCapacity`.

    References:
        Vesic (1973, 1975); Bowles (1996), Tables 4-1 and 4-5.
    """
    phi, c = soil.phi, soil.c
    tan_phi, sin_phi = jnp.tan(phi), jnp.sin(phi)
    n_q = jnp.exp(math.pi * tan_phi) * jnp.tan(0.25 * math.pi + 0.5 * phi) ** 2
    n_c = (n_q - 1.0) / tan_phi
    n_g = 2.0 * (n_q + 1.0) * tan_phi
    length = radius * (jnp.sin(theta_f) - jnp.sin(theta_r))
    area = width * length
    short, long_ = jnp.minimum(width, length), jnp.maximum(width, length)
    ratio_bl = short / long_
    s_c = 1.0 + n_q / n_c * ratio_bl
    s_q = 1.0 + ratio_bl * tan_phi
    s_g = 1.0 - 0.4 * ratio_bl
    k = jnp.minimum(sinkage / short, 1.0)
    d_c = 1.0 + 0.4 * k
    d_q = 1.0 + 2.0 * tan_phi * (1.0 - sin_phi) ** 2 * k
    # Load inclination, H along the wheel axis (the footing's b side).
    m = (2.0 + width / length) / (1.0 + width / length)
    base = 1.0 - jnp.abs(lateral_load) / (normal_load + area * c / tan_phi)
    base = jnp.clip(base, 0.0, 1.0)
    i_q = _safe_pow(base, m)
    i_g = _safe_pow(base, m + 1.0)
    # Ground falling away beside the wheel, and the patch tilted with it.
    beta = jnp.maximum(ground_slope, 0.0)
    g_q = (1.0 - jnp.minimum(jnp.tan(beta), 1.0)) ** 2
    b_q = jnp.maximum(1.0 - beta * tan_phi, 0.0) ** 2

    def c_factor(f_q):
        return f_q - (1.0 - f_q) / (n_c * tan_phi)

    gamma = soil.rho * gravity
    q = gamma * sinkage
    term_c = c * n_c * s_c * d_c * c_factor(i_q) * c_factor(g_q) * c_factor(b_q)
    term_q = q * n_q * s_q * d_q * i_q * g_q * b_q
    term_g = 0.5 * gamma * short * n_g * s_g * i_g * g_q * b_q
    # Each term is a failure mechanism's share of the resistance: never negative.
    pressure = jnp.maximum(term_c, 0.0) + jnp.maximum(term_q, 0.0) + jnp.maximum(term_g, 0.0)
    capacity = pressure * area
    tiny = jnp.finfo(jnp.result_type(capacity)).tiny
    ratio = normal_load / jnp.maximum(capacity, tiny)
    return BearingCapacity(
        capacity=capacity, ratio=ratio, pressure=pressure, area=area, inclination=base
    )


def wheel_ground_inclination(rover, slope, heading):
    """Inclination of the ground along each wheel's axis, rad, (..., N).

    sin(beta_i) = sin(alpha) |sin(psi - delta_i)|: the slope's fall line seen
    across wheel i (steered by delta_i, heading psi from the uphill direction).
    """
    slope, heading = jnp.asarray(slope), jnp.asarray(heading)
    across = jnp.abs(jnp.sin(heading[..., None] - rover.steering_angles))
    return jnp.arcsin(jnp.sin(slope)[..., None] * across)


@jit
def soil_failure_ratio(soil, rover, forces, loads, slope, heading):
    """max_i V_i / V_ult,i over the wheels (>= 1: the soil beside a wheel fails), (...).

    Args:
        soil, rover: Parameters.
        forces: `WheelForces` of every wheel, (..., N) fields.
        loads: Normal loads N_i, N, (..., N).
        slope, heading: alpha, psi, rad.
    """
    n = rover.num_wheels
    bc = lateral_bearing_capacity(
        soil,
        jnp.broadcast_to(rover.wheel.width, (n,)),
        jnp.broadcast_to(rover.wheel.radius, (n,)),
        forces.sinkage,
        forces.theta_f,
        forces.theta_r,
        loads,
        forces.side_force,
        wheel_ground_inclination(rover, slope, heading),
        rover.gravity,
    )
    # Unloaded wheels (tip-over) carry nothing to fail under.
    return jnp.max(jnp.where(loads > 0, bc.ratio, 0.0), -1)
