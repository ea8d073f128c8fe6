"""Latency-bound entry points: a fast-compiling tier for their first calls."""

import json
import os
import subprocess
import sys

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
    # A large batch gets the throughput tier at once, whatever the count.
    g = tj.jit(_scaled_sine, latency_bound=True)
    big = jnp.zeros(_jit.LATENCY_MAX_ELEMENTS + 1)
    assert g._tier((big,))[0] is g._top and g._tier((x,))[0] is g._fast[0]
    # "latency" pins the fast tier again; a plain entry point has no such tier.
    tj.set_compile_mode("latency")
    assert f._tier()[0] is fast
    assert tj.jit(_scaled_sine)._fast is None


def test_a_work_function_decides_the_tier_of_a_grid():
    # A grid given by its axes: 100 x 100 points have axes of 100 elements each.
    def points(args, kwargs):
        return int(np.prod([a.size for a in args]))

    g = tj.jit(lambda a, b: a[:, None] * b, latency_bound=True, work=points)
    small, axis = jnp.zeros(10), jnp.zeros(100)
    assert g._tier((small, small))[0] is g._fast[0]
    assert g._tier((axis, axis))[0] is g._top  # 1e4 points > LATENCY_MAX_ELEMENTS
    # Both tiers' programs are counted.
    g(small, small)
    tj.set_compile_mode("throughput")
    g(small, small)
    assert g._cache_size() == 2


def test_latency_options_replace_some_of_the_latency_tier_options():
    g = tj.jit(
        lambda a: a + 1.0, latency_bound=True, latency_options={"xla_backend_optimization_level": 1}
    )
    if g._fast is None:  # a jaxlib without the options: one tier
        pytest.skip("no compile options on this jaxlib")
    options = g._fast[1]._options
    assert options["xla_backend_optimization_level"] == 1
    assert options["xla_cpu_use_fusion_emitters"] is False  # the rest of the tier's options
    assert g._top is not g._fast[0]
    # The override is this entry point's only.
    plain = tj.jit(lambda a: a + 1.0, latency_bound=True)
    assert plain._fast[1]._options["xla_backend_optimization_level"] == 0


_BOTH_TIERS = """
import json, sys, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import terrajax as tj
soil = tj.soils.get("ishigami2006-regolith")
wheel = tj.Wheel(0.09, 0.11)
def forces(h, s, b):
    f = tj.forces_at_sinkage(soil, wheel, h, s, b)
    return jnp.stack([f.drawbar_pull, f.side_force, f.normal_force, f.torque])
h = jnp.linspace(0.002, 0.03, 7)[:, None]
s = jnp.linspace(-1.0, 1.0, 9)
out = {}
for mode in ("latency", "throughput"):
    tj.set_compile_mode(mode)
    out[mode] = np.asarray(tj.jit(forces, latency_bound=True)(h, s, 0.3))
scale = np.max(np.abs(out["throughput"]))
print(json.dumps(float(np.max(np.abs(out["latency"] - out["throughput"])) / scale)))
"""


def test_the_tiers_compute_the_same_forces_under_xla_defaults():
    """The tiers compile one program differently (classic emitters, LLVM -O0), not
    different arithmetic. Run in a process without the suite's own XLA_FLAGS
    (conftest), which would make both tiers the same program."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    done = subprocess.run(
        [sys.executable, "-c", _BOTH_TIERS], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    gap = json.loads(done.stdout.split()[-1])
    assert 0.0 <= gap <= 1e-13, gap  # of the largest force: rounding, not a different model


def test_classic_emitters_at_o0_keep_ynn_fusions():
    """XLA's classic loop emitters at -O0 with YNN fusions off gave a block's
    forces 1.7e-6 of the load away from the same integrals compiled alone
    (session 16): the latency tier never turns YNN off, nor do the entry
    points where XLA_FLAGS selects that pair, however it is spelled."""
    assert "xla_cpu_experimental_ynn_fusion_type" not in _jit.LATENCY_OPTIONS
    assert _jit.LATENCY_OPTIONS["xla_cpu_use_fusion_emitters"] is False
    pair = "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"
    assert _jit._classic_at_o0(pair)
    assert _jit._classic_at_o0(
        "--xla_cpu_use_fusion_emitters=False --xla_backend_optimization_level=0"
    )
    assert _jit._classic_at_o0("--xla_cpu_use_fusion_emitters=0 --xla_backend_optimization_level=0")
    # The last setting of a flag wins.
    assert not _jit._classic_at_o0(pair + " --xla_backend_optimization_level=3")
    assert not _jit._classic_at_o0("--xla_backend_optimization_level=0")
    assert not _jit._classic_at_o0("")
