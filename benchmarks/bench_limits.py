"""Benchmark: max_slope, its gradient and the traversability map, on this machine.

Compile (trace + lower + XLA compile, via `tj.jit(...).lower(...).compile()`)
and run (the compiled call, median of repeats) are reported apart. Issue 10's
targets: `max_slope` compile <= 5 s, a 100 x 72 map <= 2 s after compile.
Full size is the issue's 100 x 72 map; quick is 20 x 12. Each process starts
with an empty in-memory compilation cache; with `--cache DIR` JAX's
persistent cache is enabled there, so a second run shows the warm-cache
compile.

Run: PYTHONPATH=. python3 benchmarks/bench_limits.py [--quick] [--cache DIR]
"""

from __future__ import annotations

import math
import statistics
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

import terrajax as tj

try:  # the module layout since the solver-layer split
    from terrajax import _climb, _crossing, _design, _traversability
except ImportError:  # earlier layout (for before/after comparisons)
    from terrajax import _limits

    _climb = _crossing = _design = _traversability = _limits
    _limits.max_slope_climbing = _limits._max_slope_straight
    _limits.max_slope_crossing = _limits._max_slope_crossing


def _compile(fn, *args, static=(), latency=False):
    """(compiled, seconds): trace, lower and compile `fn` for `args`.

    `latency`: the latency tier of a latency-bound entry point (`tj.set_compile_mode`).
    """
    t0 = time.perf_counter()
    if not hasattr(tj, "set_compile_mode"):  # a commit before the tiers
        return tj.jit(fn, static_argnums=static).lower(*args).compile(), time.perf_counter() - t0
    jitted = tj.jit(fn, static_argnums=static, latency_bound=latency)
    previous = tj.set_compile_mode("latency" if latency else "throughput")
    try:
        compiled = jitted.lower(*args).compile()
    finally:
        tj.set_compile_mode(previous)
    return compiled, time.perf_counter() - t0


def _run(compiled, *args, repeats=3):
    """Median wall time of the compiled call over `repeats`, s."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(jax.tree_util.tree_leaves(compiled(*args)))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(quick: bool = False) -> dict:
    soil = tj.soils.get("ishigami2006-regolith")
    rover = tj.rovers.ishigami2006("B", "A")
    rover_ab = tj.rovers.ishigami2006("A", "B")
    nodes = tj.DEFAULT_NODES
    n_slopes, n_headings = (20, 12) if quick else (100, 72)
    slopes = jax.numpy.radians(jax.numpy.linspace(0.0, 30.0, n_slopes))
    headings = jax.numpy.radians(jax.numpy.linspace(-180.0, 180.0, n_headings, endpoint=False))
    out = {
        "map_shape": (n_slopes, n_headings),
        "xla_flags": __import__("os").environ.get("XLA_FLAGS", ""),
    }

    straight = lambda s, r: _climb.max_slope_climbing(s, r, 1.0, nodes)
    crossing = lambda s, r, h: _crossing.max_slope_crossing(s, r, h, 1.0, nodes)
    full = {}
    full["climb"], out["max_slope_climb_compile_s"] = _compile(straight, soil, rover)
    out["max_slope_climb_run_s"] = _run(full["climb"], soil, rover_ab)
    full["cross"], out["max_slope_cross_compile_s"] = _compile(crossing, soil, rover, math.pi / 2)
    out["max_slope_cross_run_s"] = _run(full["cross"], soil, rover, math.pi / 3)
    grad = jax.grad(lambda r, s: _climb.max_slope_climbing(s, r, 1.0, nodes).slope)
    c, out["grad_max_slope_compile_s"] = _compile(grad, rover, soil)
    out["grad_max_slope_run_s"] = _run(c, rover_ab, soil)
    design = lambda s, r: _design._design_slope(s, r, 1.0, nodes)
    c, out["design_slope_compile_s"] = _compile(design, soil, rover)
    for map_nodes in (8, nodes):
        cells = lambda s, r, a, h, n=map_nodes: _traversability._map_cells(s, r, a, h, 1.0, n)
        c, out[f"map_nodes{map_nodes}_compile_s"] = _compile(cells, soil, rover, slopes, headings)
        out[f"map_nodes{map_nodes}_run_s"] = _run(
            c, soil, rover, slopes, headings, repeats=1 if not quick else 3
        )
    if hasattr(tj, "set_compile_mode"):
        # The tier `max_slope`'s first calls run (a latency-bound entry point),
        # last and each from empty in-process caches (JAX's traces included),
        # as a first call sees it; its answers must equal the throughput tier's.
        gaps = []
        for name, fn, args, run_args in (
            ("climb", straight, (soil, rover), (soil, rover_ab)),
            ("cross", crossing, (soil, rover, math.pi / 2), (soil, rover, math.pi / 3)),
        ):
            jax.clear_caches()
            fast, out[f"max_slope_{name}_latency_compile_s"] = _compile(fn, *args, latency=True)
            out[f"max_slope_{name}_latency_run_s"] = _run(fast, *run_args)
            gaps.append(abs(float(fast(*run_args).slope) - float(full[name](*run_args).slope)))
        out["tiers_slope_gap_rad"] = max(gaps)
        if max(gaps) > 1e-12:
            raise AssertionError(f"the two tiers' max_slope differ by {max(gaps)} rad")
    print(f"{'measurement':34} {'seconds':>10}")
    for k, v in out.items():
        if k.endswith("_s"):
            print(f"{k:34} {v:10.3f}")
    print(
        f"(map {n_slopes} x {n_headings}; compile = trace + lower + XLA compile; run = "
        f"median compiled call; XLA_FLAGS={out['xla_flags']!r}; {jax.devices()[0]})"
    )
    return out


if __name__ == "__main__":
    if "--cache" in sys.argv:
        jax.config.update("jax_compilation_cache_dir", sys.argv[sys.argv.index("--cache") + 1])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    run(quick="--quick" in sys.argv)
    np.set_printoptions()
