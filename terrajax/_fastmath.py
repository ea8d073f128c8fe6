"""Elementwise math for bounded arguments: polynomial sin/cos, acos and a fast log.

XLA:CPU's float64 `sin`/`cos` cost about 14 ns per element and `log` about
8 ns, against about 0.1 ns for a fused multiply-add. Every angle in the
contact patch is bounded (|theta| < pi/2, offsets from theta_f in [0, pi]),
so the trigonometric functions need no range reduction and a minimax
polynomial in Horner form suffices; the logarithm is split into exponent and
mantissa with integer bit operations, and the mantissa's log is an odd
polynomial in z = (m - 1)/(m + 1), |z| <= 0.172.

The polynomials are chosen per dtype and accuracy level (static). float32:
error below the dtype's epsilon on the whole stated range. float64: at the
accuracy each of the model's two levels uses, not to the last digit. The
reference grade (`reference_grade=True`, the default here; the kernel passes
it for nodes >= `REFERENCE_NODES`): absolute errors of 1e-14 to 8e-13, stated
below, against its 1e-10 of the load. The default level: sin and cos with 6
terms each, the log with 4 and one reciprocal step (errors 1.9e-11, 2.4e-10
and 5.4e-9, stated below): they move the forces by at most 2.1e-9 of the load
against its 1e-7 (3000 random states of the contract's envelope, 24 nodes per
panel, against the reference polynomials), and made one F_z 10 % and all four
forces 6 % faster (one core, best of 100 calls of 4096 states, session 15). Minimax
coefficients in place of Taylor's (session 14) take one term fewer for the
sine, two for the cosine and two for the log: one F_z 6 % faster, all four
forces 6 % (one core, best of 200 calls of 4096 states). The default
level's sine and cosine (since session 21, as the reference grade's) have the
constant term 1 exactly, so their errors vanish like x^2 as x -> 0 instead of
staying at 1.7e-11 and 2.2e-10 (default) there: at a shallow sinkage in a
cohesive soil the shear stress (about the cohesion) far exceeds the normal
stress that sets the load, and j_x, a small difference of the node's arc and
chord near its root, took the cosine's relative error of sin d times ~1e3
into the torque (1.2e-7 of the load at h/r = 0.003, against 8e-9 now; the
reference grade 3.9e-10 against its 1e-10). Otherwise their errors are
uniform: at |x| = pi/2 far smaller than Taylor's (6e-12), on the half angles
of the envelope (|x| <= 1.16) larger (sin 5e-14 against 3.5e-14, cos 7.5e-13
against 2e-15); the reference grade's error against SciPy moved from 1.6e-13
to 3.1e-13 of the load.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "sin_cos_bounded",
    "sin_versine",
    "fast_log",
    "fast_exp",
    "FAST_EXP_SCOPE",
    "acos_one_minus",
]


def _grade(x, reference_grade: bool) -> str:
    """The polynomial set: "float32", or float64's "reference" or "default"."""
    if jnp.result_type(x) != jnp.float64:
        return "float32"
    return "reference" if reference_grade else "default"


def _horner(x2, coeffs):
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * x2 + c
    return acc


# Minimax polynomials in t = x^2 for sin(x)/x and cos(x) on |x| <= pi/2 (Lawson's
# iteratively reweighted least squares at 40 digits, rounded to doubles:
# `scripts/fastmath_coefficients.py`). float64: 7 terms each with the constant
# term 1 (exact at x = 0, as the default level's below: the module docstring
# says why; 3.9e-10 of the load at the reference grade before), absolute error
# 5.5e-14 (sin x / x) and 8.2e-13 (cos x) on the whole range (the Taylor series,
# 8 and 9 terms: 3.5e-14 and 2e-15 at |x| <= 1.16, 6e-12 at pi/2). float32: 5
# and 6 terms, 4.3e-9 and 2.2e-10, below its epsilon.
_SIN = {
    "reference": (
        1.0,
        -0.1666666666652858,
        0.008333333322437556,
        -0.0001984126697798686,
        2.7556973098813433e-06,
        -2.503092897722981e-08,
        1.5419519633766556e-10,
    ),
    "float32": (
        0.9999999957354482,
        -0.16666657992986322,
        0.008333051073881183,
        -0.00019809075573503976,
        2.6052249167051137e-06,
    ),
    # float64 at the default level: 6 terms with the constant term 1 (exact at
    # x = 0; the module docstring says why), absolute error 1.9e-11 (sin x / x),
    # within 3.5e-10 x^2 near 0.
    "default": (
        1.0,
        -0.16666666631806995,
        0.00833333132664581,
        -0.0001984089449939512,
        2.7526638460206844e-06,
        -2.3909582074045433e-08,
    ),
}
_COS = {
    "reference": (
        1.0,
        -0.49999999997938244,
        0.04166666650395581,
        -0.0013888884612095335,
        2.4801070151564508e-05,
        -2.7525660101957715e-07,
        1.991994021229337e-09,
    ),
    # float32: 6 terms, 2.2e-10.
    "float32": (
        0.9999999997808176,
        -0.4999999935857934,
        0.041666636259901024,
        -0.001388836141157753,
        2.4760161581382653e-05,
        -2.6051495208646175e-07,
    ),
}
# float64 at the default level: 6 terms with the constant term 1, as its sine;
# 2.4e-10, within 4.5e-9 x^2 near 0.
_COS["default"] = (
    1.0,
    -0.49999999549522484,
    0.04166664072654033,
    -0.0013888403487574113,
    2.4761885149392417e-05,
    -2.6077085324497685e-07,
)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def sin_cos_bounded(x, reference_grade: bool = True):
    """(sin x, cos x) for |x| <= pi/2, by polynomials (no range reduction).

    Args:
        x: Angle, rad, with |x| <= pi/2 (larger |x| loses accuracy quickly).
        reference_grade: float64 only (static): the reference grade's
            polynomials, else the default level's.

    Returns:
        (sin x, cos x): float64 within 5.5e-14 |x| (sin) and 8.2e-13 (cos)
        absolute on the whole range, exact at x = 0 (default level: 1.9e-11 |x| and
        2.4e-10, both exact at x = 0); float32 to a few ulp.
    """
    grade = _grade(x, reference_grade)
    x2 = x * x
    return x * _horner(x2, _SIN[grade]), _horner(x2, _COS[grade])


@sin_cos_bounded.defjvp
def _sin_cos_jvp(reference_grade, primals, tangents):
    # The exact derivatives from the values themselves: no derivative
    # polynomials to evaluate (or to compile).
    (x,), (dx,) = primals, tangents
    s, c = sin_cos_bounded(x, reference_grade)
    return (s, c), (c * dx, -s * dx)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def sin_versine(d, reference_grade: bool = True):
    """(sin d, 1 - cos d) for d in [-pi, pi], without cancellation.

    Uses the half angle e = d/2: sin d = 2 sin e cos e, 1 - cos d = 2 sin^2 e,
    so the versine keeps its relative accuracy (float64: 1.6e-13; default
    level 3.5e-11) as d -> 0.

    Args:
        d: Angle, rad, |d| <= pi.
        reference_grade: as `sin_cos_bounded` (static).

    Returns:
        (sin d, 1 - cos d).
    """
    s, c = sin_cos_bounded(0.5 * d, reference_grade)
    return 2.0 * s * c, 2.0 * s * s


@sin_versine.defjvp
def _sin_versine_jvp(reference_grade, primals, tangents):
    (d,), (dd,) = primals, tangents
    sin_d, vers = sin_versine(d, reference_grade)
    return (sin_d, vers), ((1.0 - vers) * dd, sin_d * dd)


# log(m) = 2 atanh(z), z = (m-1)/(m+1) with m in [1/sqrt2, sqrt2] so |z| <= 0.1716:
# 2 atanh(z)/z as a minimax polynomial in z^2 on that range (as _SIN). float64:
# 6 terms, absolute error of log m 9e-15 (the atanh series: 8 terms, 1.1e-14);
# float32: 4 terms, 2.4e-10.
_ATANH = {
    "reference": (
        1.9999999999999465,
        0.6666666667969444,
        0.39999994860217974,
        0.2857216916831366,
        0.22174132162770763,
        0.1960969990474847,
    ),
    "float32": (
        1.9999999986151018,
        0.6666681636002165,
        0.39974757185601384,
        0.29926514534457116,
    ),
}
# float64 at the default level: the 4 terms (2.4e-10), after one reciprocal step.
_ATANH["default"] = _ATANH["float32"]
_LN2 = math.log(2.0)


# 1/d for d = m + 1 in [1 + 1/sqrt2, 1 + sqrt2]: a cubic (Chebyshev fit, relative
# error 1.2e-4), then Newton steps r <- r (2 - d r), each squaring the error
# (float64 reference grade: two, 4.4e-16; default level and float32: one,
# 1.4e-8). Multiplies only, where a division would do: XLA does
# not duplicate a division into the several uses of z, so the whole node
# computation upstream of z was written to memory as its own (state, panel,
# node) array; without it `wheel_forces` measured 4 % faster.
_RECIP_CUBIC = (1.9740500027213925, -1.4540042975454939, 0.47360823498323157, -0.05756501462970105)


def _reciprocal_of_m_plus_1(m, steps):
    d = m + 1.0
    r = _horner(d, _RECIP_CUBIC)
    for _ in range(steps):
        r = r * (2.0 - d * r)
    return r


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def fast_log(x, reference_grade: bool = True):
    """Natural logarithm of positive, normal, finite x (no checks).

    Args:
        x: Positive normal floats (float32 or float64).
        reference_grade: as `sin_cos_bounded` (static).

    Returns:
        log x, within 1.2e-14 absolute (float64; default level 5.4e-9: one
        reciprocal step, 1.4e-8 relative, times |2z| <= 0.34; float32: a few
        ulp); d/dx = 1/x under autodiff.
    """
    grade = _grade(x, reference_grade)
    is64 = jnp.result_type(x) == jnp.float64
    itype, mbits, bias = (jnp.int64, 52, 1023) if is64 else (jnp.int32, 23, 127)
    bits = jax.lax.bitcast_convert_type(x, itype)
    mant_mask = (1 << mbits) - 1
    # Mantissa with the exponent of 1.0, in [1, 2); move it to [1/sqrt2, sqrt2).
    one_bits = np.array(bias << mbits, dtype=itype)
    m = jax.lax.bitcast_convert_type((bits & mant_mask) | one_bits, x.dtype)
    e = ((bits >> mbits) - bias).astype(x.dtype)  # see `_SHIFTER` on AVX2
    big = m > math.sqrt(2.0)
    m = jnp.where(big, 0.5 * m, m)
    e = jnp.where(big, e + 1.0, e)
    z = (m - 1.0) * _reciprocal_of_m_plus_1(m, 2 if grade == "reference" else 1)
    return e * _LN2 + z * _horner(z * z, _ATANH[grade])


@fast_log.defjvp
def _fast_log_jvp(reference_grade, primals, tangents):
    (x,), (dx,) = primals, tangents
    return fast_log(x, reference_grade), dx / x


# asin(a)/a as a minimax polynomial in t = a^2 on a in [0, 1/2] (as _SIN):
# float64 12 terms, relative error 2.3e-16 (both levels: it runs once per state
# and angle, not per node); float32 6 terms, 4.5e-9.
_ASIN = {
    "float64": (
        0.9999999999999998,
        0.1666666666669244,
        0.07499999995184244,
        0.044642860661965746,
        0.03038181188917579,
        0.02237509479407601,
        0.01731176431798622,
        0.014338741831376673,
        0.009306690901034077,
        0.01846475281025709,
        -0.012045134035608567,
        0.031760873691802416,
    ),
    "float32": (
        0.9999999954822,
        0.16666792194305016,
        0.0749436796953004,
        0.045557662686085985,
        0.02382400665818646,
        0.0426902776643545,
    ),
}


@jax.custom_jvp
def acos_one_minus(x):
    """acos(1 - x) for x in (0, 2], by a polynomial arcsine (no libm call).

    acos(1 - x) = 2 asin(z), z = sqrt(x/2); for z > 1/2 the reduction
    asin z = pi/2 - 2 asin(sqrt((1 - z)/2)) keeps the polynomial's argument
    in [0, 1/2]. XLA:CPU's float64 `asin` is a scalar call of about 11 ns
    per element (an atan2 inside); the contact angles took two per F_z
    evaluation, about a tenth of `wheel_forces`' time (session 16).

    Args:
        x: 1 - cos(theta), in (0, 2] (0 itself gives 0, with an infinite
            derivative: callers guard it, `terrajax._angles`). The kernel's
            are at most 1 (theta <= pi/2).

    Returns:
        theta in (0, pi], rad: within a few ulp for x <= 1 (both dtypes);
        towards x = 2, where 1 - z cancels, up to ~450 ulp (float64).
    """
    grade = "float64" if jnp.result_type(x) == jnp.float64 else "float32"
    z = jnp.sqrt(0.5 * x)
    # Both arguments meet at z = 1/2; the smaller is the one reduced to [0, 1/2].
    a = jnp.minimum(z, jnp.sqrt(0.5 - 0.5 * z))
    asin_a = a * _horner(a * a, _ASIN[grade])
    # 2 asin_a as asin_a / 0.5 (exact): XLA:CPU does not copy a division into
    # its consumers, so the angles are computed once per evaluation, vectorised
    # over the states, instead of as a scalar chain in each node loop's
    # prologue (one core, in-process A/B on 16 384 states, AVX2: wheel_forces
    # 1.6-4 % faster; results bitwise equal).
    reduced = a < z
    return jnp.where(reduced, math.pi - 4.0 * asin_a, asin_a) / jnp.where(reduced, 1.0, 0.5)


@acos_one_minus.defjvp
def _acos_one_minus_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return acos_one_minus(x), dx / jnp.sqrt(x * (2.0 - x))


# exp(r) on |r| <= ln2/2 after the reduction x = n ln2 + r: Taylor polynomials
# (r^k/k!), relative error r^(d+1)/(d+1)! e^|r|: float64 reference grade 14
# terms (6e-18, below rounding), default level 11 (3.1e-13), float32 8 (7e-9).
_EXP_TERMS = {"reference": 14, "default": 11, "float32": 8}
#: The `jax.named_scope` of `fast_exp`'s operations (`benchmarks/bench_profile.py`
#: counts the operations under it as one exp).
FAST_EXP_SCOPE = "terrajax_fast_exp"
# An integer-valued float n plus 1.5 * 2^mbits has n's two's complement in its
# low mantissa bits: its bits without a float -> int conversion. XLA:CPU has no
# vector float <-> int64 conversion on AVX2 (AVX-512DQ has one): `astype`
# there is a scalar loop of 4 conversions per vector. Measured on an AVX2 CPU
# (AMD EPYC, session 17; 2^16 elements, one core, medians of 200 calls):
# fast_exp 3.26 -> 2.40 ns/element in float64 (XLA's exp 2.91), 1.53 -> 1.36
# in float32; results bitwise equal. (XLA folds the float's n + S - S to n:
# only the sum's bits are read.) The same trick for `fast_log`'s exponent
# (2.76 -> 2.60) is not used: with it, XLA's classic emitters at -O0 (the
# suite's flags, the latency tier) gave 3 of 16 384 states of a bucketed
# batch a drawbar pull 1.6e-8 of the load off at the same sinkage
# (`tests/test_batch_threads.py::test_a_traced_batch_is_one_call`).
_SHIFTER = {True: 1.5 * 2.0**52, False: 1.5 * 2.0**23}
# ln 2 split so that n ln2_hi is exact for the n that occur (Cody & Waite).
_LN2_SPLIT = {
    True: (0.6931471803691238, 1.9082149292705877e-10),
    False: (0.693359375, -2.12194440e-4),
}


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def fast_exp(x, reference_grade: bool = True):
    """exp(x) by a polynomial after reduction by ln 2 (no division).

    XLA:CPU's vectorised exp is a rational approximation whose division
    (`vdivpd`, ~16 cycles per 8 doubles on this CPU) bounds the kernel's
    per-node exps; this one is multiplies and adds, and builds 2^n from its
    bits. Results below the smallest normal (x < -708 in float64, -87 in
    float32) are 0, not subnormal. No overflow: the kernel's exponents are
    at most the log of a stress, and a shear factor's are <= 0.

    Args:
        x: At most 708 (float64) or 87 (float32), clipped there (NaN gives NaN).
        reference_grade: as `sin_cos_bounded` (static).

    Returns:
        exp(x): float64 within a few ulp (default level 3e-13 relative);
        float32 a few ulp.
    """
    grade = _grade(x, reference_grade)
    is64 = jnp.result_type(x) == jnp.float64
    itype, mbits, bias = (jnp.int64, 52, 1023) if is64 else (jnp.int32, 23, 127)
    lowest = -708.0 if is64 else -87.0
    coeffs = tuple(1.0 / math.factorial(k) for k in range(_EXP_TERMS[grade]))
    with jax.named_scope(FAST_EXP_SCOPE):
        xc = jnp.clip(x, lowest, -lowest)
        n = jnp.round(xc * (1.0 / _LN2))
        ln2_hi, ln2_lo = _LN2_SPLIT[is64]
        r = (xc - n * ln2_hi) - n * ln2_lo
        # The low bits of n + `_SHIFTER` are n's: (n + bias) << mbits is 2^n.
        n_bits = jax.lax.bitcast_convert_type(n + _SHIFTER[is64], itype)
        scale = jax.lax.bitcast_convert_type((n_bits + bias) << mbits, x.dtype)
        return jnp.where(x < lowest, 0.0, _horner(r, coeffs) * scale)


@fast_exp.defjvp
def _fast_exp_jvp(reference_grade, primals, tangents):
    (x,), (dx,) = primals, tangents
    y = fast_exp(x, reference_grade)
    return y, y * dx
