"""Latency-bound entry points: a fast-compiling tier for their first calls."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
import terrajax as tj
from terrajax import _jit  # private on purpose: the tiers' own jitted functions

pytestmark = pytest.mark.skipif(
    _jit.LATENCY_OPTIONS == _jit.COMPILER_OPTIONS, reason="no latency options on this jaxlib"
)


@pytest.fixture(autouse=True)
def _restore_mode():
    previous = tj.compile_mode()
    yield
    tj.set_compile_mode(previous)


def _scaled_sine(x):
    return 2.0 * jnp.sin(x)


def test_unknown_mode_is_refused_by_name():
    with pytest.raises(ValueError, match="'fastest'"):
        tj.set_compile_mode("fastest")
    assert tj.compile_mode() == "auto"  # the default, unchanged by the refusal
    assert tj.set_compile_mode("latency") == "auto"
    assert tj.compile_mode() == "latency"


def test_auto_mode_runs_the_latency_tier_first_then_the_throughput_tier():
    f = tj.jit(_scaled_sine, latency_bound=True)
    fast, _ = f._fast
    x = jnp.linspace(-1.0, 1.0, 5)
    expected = 2.0 * np.sin(np.asarray(x))
    for _ in range(_jit.LATENCY_CALLS):
        np.testing.assert_allclose(f(x), expected, rtol=1e-15)
    assert fast._cache_size() == 1 and f._top._cache_size() == 0
    np.testing.assert_allclose(f(x), expected, rtol=1e-15)  # call LATENCY_CALLS + 1
    assert f._top._cache_size() == 1
    # "latency" pins the fast tier again; a plain entry point has no such tier.
    tj.set_compile_mode("latency")
    assert f._tier()[0] is fast
    assert tj.jit(_scaled_sine)._fast is None


def test_max_slope_is_the_same_in_either_tier():
    """The tiers compile one program differently (classic emitters, LLVM -O0),
    not different arithmetic: the limits agree to rounding."""
    soil = tj.soils.get("ishigami2006-regolith")
    rover = tj.rovers.ishigami2006("B", "A")
    out = {}
    for mode in ("latency", "throughput"):
        tj.set_compile_mode(mode)
        res = tj.max_slope(soil, rover, 0.0)
        out[mode] = (float(res.slope), str(res.limit))
    assert out["latency"][1] == out["throughput"][1]
    assert math.isclose(out["latency"][0], out["throughput"][0], rel_tol=1e-12)
