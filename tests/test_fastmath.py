"""The polynomial sin/cos/acos/exp and bit-split log against NumPy's libm (white box).

Every per-node transcendental of the contact kernel comes from
`terrajax._fastmath`; the kernel's end-to-end accuracy tests cover them only
through the forces. Here each function is held to its own stated accuracy
on its whole stated range (float64: truncated at the accuracy the model
uses, not at the last digit), with NumPy's float64 functions as the reference
(accurate to an ulp); the versine against 2 sin^2(d/2), which keeps its
relative accuracy where 1 - cos d cancels.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from terrajax._fastmath import acos_one_minus, fast_exp, fast_log, sin_cos_bounded, sin_versine

EPS64 = np.finfo(np.float64).eps
EPS32 = np.finfo(np.float32).eps


#: float64 (stated in terrajax/_fastmath.py): the minimax polynomials' errors,
#: 5.5e-14 |x| for sin and 8.2e-13 for cos on the whole range, plus rounding.
SIN_COS_BOUNDS_64 = ((np.pi / 2, 8.2e-13),)
#: The sine relative: sin x = x p(x^2), so 5.5e-14 |x| / |sin x| <= 5.5e-14 pi/2.
SIN_RTOL_64 = 5.5e-14 * np.pi / 2 + 4 * EPS64
#: float64 at the default level (reference_grade=False): 1.9e-11 |x| for sin,
#: 2.44e-10 for cos; the log 5.4e-9 (one reciprocal step).
SIN_COS_BOUND_DEFAULT = 2.44e-10 + 8 * EPS64
SIN_RTOL_DEFAULT = 1.9e-11 * np.pi / 2 + 4 * EPS64
#: Both levels' constant terms are 1: near 0 the errors are below these times x^2
#: (sin x / x, cos x; stated in terrajax/_fastmath.py), plus rounding.
NEAR_ZERO_64 = {True: (1.4e-12, 2.1e-11), False: (3.5e-10, 4.5e-9)}


@pytest.mark.parametrize("reference_grade", [True, False])
def test_sin_cos_errors_vanish_at_zero(reference_grade):
    """sin d of a node's small offset keeps its relative accuracy: j_x near its
    root at a shallow sinkage is a small difference of arc and chord."""
    x = np.geomspace(1e-8, 0.1, 400)
    s, c = jax.jit(lambda t: sin_cos_bounded(t, reference_grade))(jnp.asarray(x))
    k_sin, k_cos = NEAR_ZERO_64[reference_grade]
    assert (np.abs(np.asarray(s) / np.sin(x) - 1) <= k_sin * x * x + 4 * EPS64).all()
    assert (np.abs(np.asarray(c) - np.cos(x)) <= k_cos * x * x + 2 * EPS64).all()


LOG_BOUND_DEFAULT = 5.5e-9


@pytest.mark.parametrize("dtype, eps", [(jnp.float64, EPS64), (jnp.float32, EPS32)])
def test_sin_cos_on_the_bounded_range(dtype, eps):
    x = np.linspace(-np.pi / 2, np.pi / 2, 20001)
    s, c = jax.jit(sin_cos_bounded)(jnp.asarray(x, dtype))
    xr = np.asarray(jnp.asarray(x, dtype), np.float64)  # the rounded argument
    err = np.maximum(
        np.abs(np.asarray(s, np.float64) - np.sin(xr)),
        np.abs(np.asarray(c, np.float64) - np.cos(xr)),
    )
    bounds = SIN_COS_BOUNDS_64 if dtype == jnp.float64 else ((np.pi / 2, 4 * eps),)
    for edge, bound in bounds:
        assert err[np.abs(xr) <= edge].max() <= bound, (edge, err[np.abs(xr) <= edge].max())
    if dtype == jnp.float64:
        np.testing.assert_allclose(s, np.sin(xr), rtol=SIN_RTOL_64, atol=1e-300)


def test_default_level_polynomials_meet_their_bounds():
    # The kernel's default level (nodes < REFERENCE_NODES) uses shorter
    # polynomials in float64; each is held to its stated error here.
    x = np.linspace(-np.pi / 2, np.pi / 2, 20001)
    s, c = jax.jit(lambda t: sin_cos_bounded(t, False))(jnp.asarray(x))
    assert np.abs(np.asarray(c) - np.cos(x)).max() <= SIN_COS_BOUND_DEFAULT
    np.testing.assert_allclose(s, np.sin(x), rtol=SIN_RTOL_DEFAULT, atol=1e-300)
    d = np.concatenate([2 * x, np.geomspace(1e-12, 1e-2, 200)])
    sin_d, vers = jax.jit(lambda t: sin_versine(t, False))(jnp.asarray(d))
    np.testing.assert_allclose(vers, 2.0 * np.sin(0.5 * d) ** 2, rtol=2 * SIN_RTOL_DEFAULT)
    np.testing.assert_allclose(sin_d, np.sin(d), rtol=0, atol=2 * (SIN_COS_BOUND_DEFAULT + 3e-11))
    y = np.concatenate([np.linspace(0.5, 2.0, 4001), np.geomspace(1e-300, 1e300, 4001)])
    err = np.abs(np.asarray(jax.jit(lambda t: fast_log(t, False))(jnp.asarray(y))) - np.log(y))
    assert (err / np.maximum(np.abs(np.log(y)), 1.0)).max() <= LOG_BOUND_DEFAULT
    # ... and no tighter than the reference grade's, which it must not be mistaken for.
    assert err.max() > 1.2e-14


def test_sin_versine_keeps_relative_accuracy_near_zero():
    d = np.concatenate([np.linspace(-np.pi, np.pi, 20001), np.geomspace(1e-12, 1e-2, 200)])
    sin_d, vers = jax.jit(sin_versine)(jnp.asarray(d))
    exact = 2.0 * np.sin(0.5 * d) ** 2
    # vers = 2 sin^2(d/2) keeps the half angle's relative accuracy (twice it)
    # however small the versine; sin d = 2 sin(d/2) cos(d/2) the absolute
    # errors of both factors.
    np.testing.assert_allclose(vers, exact, rtol=2 * SIN_RTOL_64 + 4 * EPS64, atol=1e-300)
    np.testing.assert_allclose(sin_d, np.sin(d), rtol=0, atol=2 * (8.2e-13 + 8e-14))


@pytest.mark.parametrize("dtype, eps", [(jnp.float64, EPS64), (jnp.float32, EPS32)])
def test_fast_log_over_the_normal_range(dtype, eps):
    info = np.finfo(dtype)
    x = np.concatenate(
        [
            np.exp(np.linspace(np.log(info.tiny), np.log(info.max), 4001))[:-1],
            np.linspace(0.5, 2.0, 4001),
            [1.0, np.sqrt(2.0), 1 / np.sqrt(2.0)],
        ]
    ).astype(dtype)
    ours = np.asarray(jax.jit(fast_log)(jnp.asarray(x)), np.float64)
    exact = np.log(x.astype(np.float64))
    # Absolute error relative to max(|log x|, 1): near x = 1 the log is small.
    # float64: the 6-term minimax polynomial's 9e-15, plus rounding.
    err = np.abs(ours - exact) / np.maximum(np.abs(exact), 1.0)
    bound = 1.2e-14 if dtype == jnp.float64 else 4 * eps
    assert err.max() <= bound, (err.max(), x[err.argmax()])


def test_derivatives_are_the_exact_ones():
    # The derivatives are the function values themselves (cos, -sin; sin d for
    # the versine), so they carry the values' stated accuracy.
    x = jnp.linspace(-np.pi / 2, np.pi / 2, 31)
    s, c = sin_cos_bounded(x)
    ds = jax.vmap(jax.grad(lambda t: sin_cos_bounded(t)[0]))(x)
    dc = jax.vmap(jax.grad(lambda t: sin_cos_bounded(t)[1]))(x)
    np.testing.assert_array_equal(ds, c)
    np.testing.assert_array_equal(dc, -s)
    np.testing.assert_allclose(ds, np.cos(x), rtol=0, atol=SIN_COS_BOUNDS_64[-1][1])
    dv = jax.vmap(jax.grad(lambda t: sin_versine(t)[1]))(2 * x)
    np.testing.assert_array_equal(dv, sin_versine(2 * x)[0])
    y = jnp.geomspace(1e-3, 1e3, 31)
    np.testing.assert_allclose(jax.vmap(jax.grad(fast_log))(y), 1 / y, rtol=2 * EPS64)


@pytest.mark.parametrize("dtype, eps", [(jnp.float64, EPS64), (jnp.float32, EPS32)])
def test_acos_one_minus_over_its_range(dtype, eps):
    # x = 1 - cos(theta) from the shallowest sinkage to theta = pi; the
    # reduction's switch at x = 1/2 is on the grid. Relative to theta, against
    # NumPy's 2 asin(sqrt(x/2)) of the rounded argument: the 12-term (float64)
    # polynomial's 2.3e-16 plus a few roundings (4 ulp at most measured), the
    # 6-term float32 one's 4.5e-9 likewise.
    tiny = np.finfo(dtype).tiny
    x = np.concatenate(
        [np.geomspace(1e3 * tiny, 1e-3, 2001), np.linspace(1e-3, 1.99, 20001), [0.5]]
    )
    xd = jnp.asarray(x, dtype)
    xr = np.asarray(xd, np.float64)
    theta = np.asarray(jax.jit(acos_one_minus)(xd), np.float64)
    exact = 2.0 * np.arcsin(np.sqrt(0.5 * xr))
    assert (np.abs(theta - exact) / exact).max() <= 8 * eps
    # The derivative is the exact one, 1/sin(theta) = 1/sqrt(x (2 - x)).
    xs = xd[xd > 1e3 * tiny]
    slope = np.asarray(jax.vmap(jax.grad(acos_one_minus))(xs), np.float64)
    xs = np.asarray(xs, np.float64)
    np.testing.assert_allclose(slope, 1.0 / np.sqrt(xs * (2.0 - xs)), rtol=4 * eps)


@pytest.mark.parametrize(
    "dtype, reference_grade, rtol",
    [
        # Stated in terrajax/_fastmath.py: the Taylor remainder on |r| <= ln2/2
        # (4e-18, 3e-13, 5e-9) plus the reduction's and the scale's roundings.
        (jnp.float64, True, 8 * EPS64),
        (jnp.float64, False, 3.1e-13),
        (jnp.float32, True, 8 * EPS32),
    ],
)
def test_fast_exp_over_the_normal_range(dtype, reference_grade, rtol):
    info = np.finfo(dtype)
    lo, hi = np.log(info.tiny) + 0.5, -np.log(info.tiny) - 0.5
    x = np.concatenate([np.linspace(lo, hi, 40001), np.linspace(-1.0, 1.0, 4001)]).astype(dtype)
    ours = np.asarray(jax.jit(lambda t: fast_exp(t, reference_grade))(jnp.asarray(x)), np.float64)
    exact = np.exp(x.astype(np.float64))
    np.testing.assert_allclose(ours, exact, rtol=rtol, atol=0)
    # Below the smallest normal: 0 (the stress law's NO_STRESS is -1e30); NaN
    # stays NaN; and the derivative is the value.
    special = jnp.asarray([-1e30, lo - 2.0, np.nan], dtype)
    out = np.asarray(fast_exp(special, reference_grade))
    assert out[0] == out[1] == 0.0 and np.isnan(out[2])
    t = jnp.asarray(np.linspace(-3.0, 3.0, 31), dtype)
    slope = jax.vmap(jax.grad(lambda v: fast_exp(v, reference_grade)))(t)
    np.testing.assert_array_equal(slope, fast_exp(t, reference_grade))
