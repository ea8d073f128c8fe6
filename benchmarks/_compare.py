"""Side-by-side comparison of solver candidates: cold compiles apart from runs.

Used by `benchmarks.bench_solvers` and `benchmarks.bench_solvers_fit`: every
candidate is compiled from cold caches (`jax.clear_caches()`) in interleaved
rounds, trace and lower timed apart from XLA, then run interleaved; ratios
are the median of the per-round ratios.
"""

from __future__ import annotations

import statistics
import time

import jax

from benchmarks._common import block, interleaved, print_table, summarize

__all__ = ["compile_rounds", "round_ratio", "compare"]


def compile_rounds(builders: dict, args: tuple, rounds: int) -> tuple[dict, dict]:
    """Compile every candidate `rounds` times, interleaved, from cold caches.

    Args:
        builders: name -> zero-argument callable returning a fresh function of `args`.

    Returns:
        (name -> {"lower": [s], "compile": [s], "total": [s]}, name -> compiled).
    """
    times = {k: {"lower": [], "compile": [], "total": []} for k in builders}
    compiled = {}
    for _ in range(rounds):
        for name, build in builders.items():
            jax.clear_caches()
            fn = build()
            t0 = time.perf_counter()
            lowered = jax.jit(fn).lower(*args)
            t1 = time.perf_counter()
            compiled[name] = lowered.compile()
            t2 = time.perf_counter()
            times[name]["lower"].append(t1 - t0)
            times[name]["compile"].append(t2 - t1)
            times[name]["total"].append(t2 - t0)
    return times, compiled


def round_ratio(a: list[float], b: list[float]) -> float:
    """Median over rounds of a_i / b_i."""
    return statistics.median(x / y for x, y in zip(a, b, strict=True))


def compare(
    title: str, builders: dict, args: tuple, quick: bool, budget_s: float, base: str
) -> dict:
    """Compile and run every candidate; timings, ratios to `base`, and results."""
    rounds = 1 if quick else 3
    ctimes, compiled = compile_rounds(builders, args, rounds)
    results = {k: block(c(*args)) for k, c in compiled.items()}  # warm-up, and the answer
    run = interleaved(
        {k: (lambda c=c: block(c(*args))) for k, c in compiled.items()},
        repeats=5 if quick else 21,
        budget_s=budget_s,
    )
    out = {"candidates": {}}
    for name in builders:
        ct = ctimes[name]
        entry = dict(
            lower_s=summarize(ct["lower"]),
            compile_s=summarize(ct["compile"]),
            total_compile_s=summarize(ct["total"]),
            run_s=run[name],
        )
        if name != base:
            entry["compile_ratio"] = round_ratio(ct["total"], ctimes[base]["total"])
            entry["run_ratio"] = round_ratio(run[name]["times"], run[base]["times"])
        out["candidates"][name] = entry
    rows = []
    for name, e in out["candidates"].items():
        rows.append(
            [
                name,
                e["lower_s"]["median"],
                e["compile_s"]["median"],
                e["total_compile_s"]["median"],
                e["run_s"]["median"] * 1e3,
                f"{e['run_s']['rel_iqr']:.0%}",
                "1" if name == base else f"{e['compile_ratio']:.2f}",
                "1" if name == base else f"{e['run_ratio']:.2f}",
            ]
        )
    print_table(
        title,
        [
            "candidate",
            "trace+lower s",
            "XLA s",
            "compile s",
            "run ms",
            "run IQR",
            "compile x",
            "run x",
        ],
        rows,
    )
    return out, results
