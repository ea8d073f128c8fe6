"""The soil's laws at the contact nodes: stress exponent, shear factor, bulldozing.

Elementwise functions of the contact kernel (`terrajax._contact`), written
so that their derivatives stay finite where the laws are singular (double
`where`) and so that XLA:CPU writes the values the four force sums share to
memory once (see `shear_factor`).

References:
    Ishigami et al. (2006), eqs. (5)-(8); Janosi & Hanamoto (1961) for the
    shear law; Ding et al. (2014) slip-sinkage; Hegedus (1960) / Bekker (1969)
    bulldozing.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from ._fastmath import fast_log
from ._params import Soil

__all__ = [
    "NO_STRESS",
    "bulldozing_coefficients",
    "safe_log",
    "shear_factor",
    "stress_exponent",
]

#: log(sigma) - log(modulus) where the depth is not positive: exp gives 0
#: (finite in float32, so that its gradient is 0 * finite = 0).
NO_STRESS = -1e30


def shear_factor(a, scale, locked, exp, shared=False):
    """sign(j) (1 - exp(-|j|/k)) for j/k = a * scale, with slope 1 at j = 0.

    The sign is a constant per branch (no derivative), so d/dj at j = 0 is the
    true 1/k: the plain sign/abs form gives 0 there, which would zero
    dF_y/dbeta at beta = 0. `exp` (not `expm1`) suffices: the factor's
    absolute error stays at rounding, and it is multiplied by a bounded
    shear strength. For a locked wheel (`slip_kinematics`' q = 0, where j/k
    is infinite; `scale` is then w / k with w = 1) the limit sign(a) is
    returned, with derivative 0 as `jnp.sign`'s.

    `exp`: the exponential to use, `jnp.exp` or the polynomial
    `terrajax._fastmath.fast_exp` (`terrajax._contact` says which where).

    `shared`: the factor feeds several force sums. It is then divided by its
    sign instead of multiplied (the same value exactly): XLA:CPU writes a
    division's result to memory for all its consumers, where the product,
    cheap to recompute, was recomputed in each sum together with the node's
    angles and j. All four forces: 903 -> 776 ns/state with the stress law's
    exp made last as well (`terrajax._contact`; one core, best of 50 calls of
    4096 states, session 15).
    """
    x = a * scale
    sgn = jnp.where(x >= 0, 1.0, -1.0).astype(x.dtype)
    decay = jnp.where(locked, (a == 0).astype(x.dtype), exp(-sgn * x))
    return (1.0 - decay) / sgn if shared else sgn * (1.0 - decay)


def bulldozing_coefficients(phi):
    x_c = math.pi / 4.0 - 0.5 * phi
    cot = 1.0 / jnp.tan(x_c)
    d1 = cot + jnp.tan(x_c + phi)
    d2 = cot + cot**2 * jnp.tan(phi)
    return d1, d2


def stress_exponent(soil: Soil, slip):
    """Exponent of the stress law, n + n1 |s| + n1_skid max(-s, 0) (-).

    Slip-sinkage (Ding et al. 2014) and skid-sinkage (`Soil.n1_skid`). |s| is
    a double `where` with derivative 0 at s = 0 (n1 |s| is even in s, its
    one-sided slopes are +-n1); max(-s, 0) = (|s| - s)/2 then has slope
    -1/2 there, the mean of its one-sided slopes.
    """
    moving = slip != 0
    abs_slip = jnp.where(moving, jnp.abs(jnp.where(moving, slip, 1.0)), 0.0)
    return soil.n + soil.n1 * abs_slip + soil.n1_skid * (0.5 * (abs_slip - slip))


def safe_log(x, floor, reference_grade):
    """log(x) for x > 0 with a finite value and zero gradient elsewhere."""
    positive = x > floor
    return positive, fast_log(jnp.where(positive, x, 1.0), reference_grade)
