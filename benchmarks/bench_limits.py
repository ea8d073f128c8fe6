"""Benchmark: slope x heading traversability map and max_slope, on this CPU.

`run(quick)` returns the measurements and prints a table. Full size is the
issue's 100 x 72 map in one compiled call; quick is 20 x 12.

Run: PYTHONPATH=. python3 benchmarks/bench_limits.py [--quick]
"""

from __future__ import annotations

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import terrajax as tj  # noqa: E402


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree_util.tree_leaves(out))
    return out, time.perf_counter() - t0


def run(quick: bool = False) -> dict:
    soil = tj.soils.get("ishigami2006-regolith")
    rover = tj.rovers.ishigami2006("B", "A")
    n_slopes, n_headings = (20, 12) if quick else (100, 72)
    slopes = np.radians(np.linspace(0.0, 30.0, n_slopes))
    headings = np.radians(np.linspace(-180.0, 180.0, n_headings, endpoint=False))
    out = {"map_shape": (n_slopes, n_headings)}
    for nodes in (8, tj.DEFAULT_NODES):
        fn = lambda: tj.traversability_map(soil, rover, slopes, headings, nodes=nodes)  # noqa: E731
        _, first = _timed(fn)
        _, second = _timed(fn)
        out[f"map_nodes{nodes}_first_s"] = first
        out[f"map_nodes{nodes}_s"] = second
    _, first = _timed(lambda: tj.max_slope(soil, rover))
    _, second = _timed(lambda: tj.max_slope(soil, tj.rovers.ishigami2006("A", "B")))
    out["max_slope_first_s"] = first
    out["max_slope_s"] = second
    grad = jax.jit(jax.grad(lambda r: tj.max_slope(soil, r).slope))
    _, first = _timed(lambda: grad(rover))
    _, second = _timed(lambda: grad(tj.rovers.ishigami2006("A", "B")))
    out["grad_max_slope_first_s"] = first
    out["grad_max_slope_s"] = second
    print(f"{'measurement':28} {'seconds':>10}")
    for k, v in out.items():
        if k.endswith("_s"):
            print(f"{k:28} {v:10.3f}")
    print(f"(map {n_slopes} x {n_headings}; *_first_s include compilation; CPU)")
    return out


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
