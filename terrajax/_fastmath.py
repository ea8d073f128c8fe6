"""Elementwise math for bounded arguments: polynomial sin/cos and a fast log.

XLA:CPU's float64 `sin`/`cos` cost about 14 ns per element and `log` about
8 ns, against about 0.1 ns for a fused multiply-add. Every angle in the
contact patch is bounded (|theta| < pi/2, offsets from theta_f in [0, pi]),
so the trigonometric functions need no range reduction and a Taylor
polynomial in Horner form suffices; the logarithm is split into exponent and
mantissa with integer bit operations, and the mantissa's log is an odd series
in z = (m - 1)/(m + 1), |z| <= 0.172.

The term counts are chosen per dtype (static). float32: truncation below
the dtype's epsilon on the whole stated range. float64: at the accuracy the
model's two levels use, not to the last digit (errors of 1e-14 to 6e-12 at
the ends of the ranges, stated below, against the 1e-10 of the reference
grade); each term is ~1 % of the kernel's time.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sin_cos_bounded", "sin_versine", "fast_log"]


def _is64(x) -> bool:
    return jnp.result_type(x) == jnp.float64


def _horner(x2, coeffs):
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * x2 + c
    return acc


# Taylor coefficients of sin(x)/x and cos(x) in powers of x^2. float64 keeps
# terms to x^15 (sin) and x^16 (cos): truncation error below 4.7e-16 on
# |x| <= 0.9 (rounding), 3.6e-14 on |x| <= 1.16 (the half angles sin_versine
# takes in the contract's envelope, h/r <= 0.6) and 6.1e-12 at |x| = pi/2, far
# below the 1e-10 of the reference grade. Two terms more each (exact to rounding
# on the whole range) cost 8 % of `wheel_forces`' time, measured. float32 keeps
# terms to x^13 and x^14, error < 6e-8 at pi/2.
_SIN = [(-1) ** k / math.factorial(2 * k + 1) for k in range(10)]
_COS = [(-1) ** k / math.factorial(2 * k) for k in range(11)]
_TERMS = {True: (8, 9), False: (7, 8)}


@jax.custom_jvp
def sin_cos_bounded(x):
    """(sin x, cos x) for |x| <= pi/2, by polynomials (no range reduction).

    Args:
        x: Angle, rad, with |x| <= pi/2 (larger |x| loses accuracy quickly).

    Returns:
        (sin x, cos x): float64 to a few ulp on |x| <= 0.9, within 4e-14 on
        |x| <= 1.16 and 6.1e-12 at pi/2; float32 to a few ulp.
    """
    ns, nc = _TERMS[_is64(x)]
    x2 = x * x
    return x * _horner(x2, _SIN[:ns]), _horner(x2, _COS[:nc])


@sin_cos_bounded.defjvp
def _sin_cos_jvp(primals, tangents):
    # The exact derivatives from the values themselves: no derivative
    # polynomials to evaluate (or to compile).
    (x,), (dx,) = primals, tangents
    s, c = sin_cos_bounded(x)
    return (s, c), (c * dx, -s * dx)


@jax.custom_jvp
def sin_versine(d):
    """(sin d, 1 - cos d) for d in [-pi, pi], without cancellation.

    Uses the half angle e = d/2: sin d = 2 sin e cos e, 1 - cos d = 2 sin^2 e,
    so the versine keeps full relative accuracy as d -> 0.

    Args:
        d: Angle, rad, |d| <= pi.

    Returns:
        (sin d, 1 - cos d).
    """
    s, c = sin_cos_bounded(0.5 * d)
    return 2.0 * s * c, 2.0 * s * s


@sin_versine.defjvp
def _sin_versine_jvp(primals, tangents):
    (d,), (dd,) = primals, tangents
    sin_d, vers = sin_versine(d)
    return (sin_d, vers), ((1.0 - vers) * dd, sin_d * dd)


# log(m) = 2 atanh(z) = 2 (z + z^3/3 + z^5/5 + ...), z = (m-1)/(m+1) with m in
# [1/sqrt2, sqrt2] so |z| <= 0.1716: float64 keeps 8 terms (truncation error
# 1.1e-14 absolute at the ends, against 2e-16 with 10), float32 5 terms (error 3e-9).
_ATANH = [1.0 / (2 * k + 1) for k in range(10)]
_LOG_TERMS = {True: 8, False: 5}
_LN2 = math.log(2.0)


# 1/d for d = m + 1 in [1 + 1/sqrt2, 1 + sqrt2]: a cubic (Chebyshev fit, relative
# error 1.2e-4), then Newton steps r <- r (2 - d r), each squaring the error
# (float64: two, 4.4e-16). Multiplies only, where a division would do: XLA does
# not duplicate a division into the several uses of z, so the whole node
# computation upstream of z was written to memory as its own (state, panel,
# node) array; without it `wheel_forces` measured 4 % faster.
_RECIP_CUBIC = (1.9740500027213925, -1.4540042975454939, 0.47360823498323157, -0.05756501462970105)


def _reciprocal_of_m_plus_1(m, is64):
    d = m + 1.0
    r = _horner(d, _RECIP_CUBIC)
    for _ in range(2 if is64 else 1):
        r = r * (2.0 - d * r)
    return r


@jax.custom_jvp
def fast_log(x):
    """Natural logarithm of positive, normal, finite x (no checks).

    Args:
        x: Positive normal floats (float32 or float64).

    Returns:
        log x, within 1.2e-14 absolute (float64; float32: a few ulp);
        d/dx = 1/x under autodiff.
    """
    is64 = _is64(x)
    itype, mbits, bias = (jnp.int64, 52, 1023) if is64 else (jnp.int32, 23, 127)
    bits = jax.lax.bitcast_convert_type(x, itype)
    mant_mask = (1 << mbits) - 1
    # Mantissa with the exponent of 1.0, in [1, 2); move it to [1/sqrt2, sqrt2).
    one_bits = np.array(bias << mbits, dtype=itype)
    m = jax.lax.bitcast_convert_type((bits & mant_mask) | one_bits, x.dtype)
    e = ((bits >> mbits) - bias).astype(x.dtype)
    big = m > math.sqrt(2.0)
    m = jnp.where(big, 0.5 * m, m)
    e = jnp.where(big, e + 1.0, e)
    z = (m - 1.0) * _reciprocal_of_m_plus_1(m, is64)
    return e * _LN2 + 2.0 * z * _horner(z * z, _ATANH[: _LOG_TERMS[is64]])


@fast_log.defjvp
def _fast_log_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return fast_log(x), dx / x
