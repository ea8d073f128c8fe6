"""The memory part of `benchmarks.bench_fit`: large logs, one fresh process each.

Each size is fitted by ``python -m benchmarks.bench_fit_memory ROWS --iters K
--chunk C`` (one start, K iterations, the Jacobian accumulated over blocks
of C rows), which prints one JSON line: compile and run time, time per
iteration, peak RSS and RSS after building the data.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings

import jax
import numpy as np

__all__ = ["memory", "rows_worker"]


def rows_worker(n_rows: int, iters: int, chunk: int) -> dict:
    """Fit an n-row log in this process; time and peak RSS (run as a subprocess)."""
    import resource

    import fitting
    from benchmarks.bench_fit import FREE, _problem

    warnings.simplefilter("ignore")
    with jax.enable_x64(True):
        true, wheel, _, start = _problem(0)
        rng = np.random.default_rng(0)
        slips = rng.uniform(0.0, 0.8, n_rows)
        angles = rng.uniform(0.0, np.deg2rad(30.0), n_rows)
        loads = rng.uniform(40.0, 70.0, n_rows)
        log = fitting.synthesize(true, wheel, slips, angles, loads, noise=0.02, grid=False)
        rss_data = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        opts = fitting.FitOptions(starts=1, chunk_size=chunk)
        # max_iter is traced: the second call reuses the first call's compilation.
        t = time.perf_counter()
        fitting.fit_soil(log, start, FREE, None, opts, max_iter=1)
        first = time.perf_counter() - t
        t = time.perf_counter()
        res = fitting.fit_soil(log, start, FREE, None, opts, max_iter=iters)
        warm = time.perf_counter() - t
    per_it = warm / res.iterations
    return dict(
        rows=n_rows,
        chunk=chunk,
        iterations=res.iterations,
        first_call_s=first,
        run_s=warm,
        compile_s=first - per_it,
        per_iteration_s=per_it,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        rss_after_data_mb=rss_data,
        cost=res.cost,
    )


def memory(quick: bool = False, iters: int = 2, chunk: int = 256, sizes=None) -> list[dict]:
    """1e3, 1e4, 1e5 rows (or `sizes`), one fresh process each."""
    if sizes is None:
        sizes = (1000, 10_000) if quick else (1000, 10_000, 100_000)
    out = []
    print(
        f"memory: 1 start, {iters} iterations, chunk {chunk} rows, one process per size "
        "(compile = first 1-iteration call - one iteration)"
    )
    print(
        f"  {'rows':>7s} {'compile s':>9s} {'run s':>8s} {'s/iter':>8s} {'peak RSS MB':>11s} "
        f"{'RSS after data MB':>17s}"
    )
    for n in sizes:
        env = dict(
            os.environ,
            PYTHONPATH=os.pathsep.join(
                [
                    os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                    os.environ.get("PYTHONPATH", ""),
                ]
            ),
        )
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "benchmarks.bench_fit_memory",
                str(n),
                "--iters",
                str(iters),
                "--chunk",
                str(chunk),
            ],
            capture_output=True,
            text=True,
            env=env,
            check=True,
        )
        r = json.loads(p.stdout.strip().splitlines()[-1])
        out.append(r)
        print(
            f"  {n:7d} {r['compile_s']:9.1f} {r['run_s']:8.2f} {r['per_iteration_s']:8.3f} "
            f"{r['peak_rss_mb']:11.0f} {r['rss_after_data_mb']:17.0f}"
        )
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("rows", type=int)
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=256)
    a = ap.parse_args()
    print(json.dumps(rows_worker(a.rows, a.iters, a.chunk)))
