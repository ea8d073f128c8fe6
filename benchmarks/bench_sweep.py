"""Grid-sweep scaling: time and peak memory against the number of points.

Each size runs in a fresh subprocess (`benchmarks._sweep_worker`) so that
its memory figures are its own. A sweep is chunked (`lax.map` over chunks of
`chunk` points), so the expected picture is time linear in the size (ns per
point flat) and peak memory = a constant working set + the output arrays.

Sizes: CPU full run 1e3-1e6 (1e6 float64 points take minutes on 2 cores),
quick 1e3-1e4, and e.g. ``--sizes 1e5,1e7`` for the 1e7-point record (about
5 minutes; its RSS growth is the output plus the ~40 MiB of the 1e5 run);
GPU 1e3-1e8 in float32 with chunk 2**20. A size whose
predicted time (from the previous size's rate) exceeds the remaining
budget is skipped and recorded as such; nothing is extrapolated.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from ._common import ROOT, print_table


def _worker(size, dtype, chunk, repeats, timeout_s, devices=None):
    cmd = [
        sys.executable,
        "-m",
        "benchmarks._sweep_worker",
        "--size",
        str(size),
        "--dtype",
        dtype,
        "--chunk",
        str(chunk),
        "--repeats",
        str(repeats),
    ]
    if devices:
        cmd += ["--devices", str(devices)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)
    if p.returncode != 0:
        raise RuntimeError(f"sweep worker size={size} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def run(
    quick: bool = False,
    gpu: bool = False,
    budget_s: float = 300.0,
    sizes: list[int] | None = None,
    dtype: str | None = None,
    chunk: int | None = None,
) -> dict:
    """Sweep each size in a subprocess; returns per-size records and a summary.

    Args:
        quick: sizes 1e3, 1e4 (or 1e3..1e6 on a GPU).
        gpu: GPU defaults (float32, chunk 2**20, sizes up to 1e8).
        budget_s: total wall budget, s; later sizes are skipped past it.
        sizes, dtype, chunk: overrides.
    """
    if sizes is None:
        top = (6 if quick else 8) if gpu else (4 if quick else 6)
        sizes = [10**k for k in range(3, top + 1)]
    dtype = dtype or ("float32" if gpu else "float64")
    if not chunk:
        from terrajax import CHUNK_STATES  # the library's default on a CPU

        chunk = 2**20 if gpu else CHUNK_STATES
    start = time.perf_counter()
    records, skipped = [], []
    for size in sizes:
        left = budget_s - (time.perf_counter() - start)
        overhead = 1.5 * records[-1]["compile_s"] + 5.0 if records else 30.0
        predicted = records[-1]["ns_per_point"] * 1e-9 * size if records else 0.0
        repeats = 3 if predicted < 0.1 * max(left, 0.0) else 1
        if records and predicted * repeats + overhead > left:
            skipped.append(
                dict(
                    size=size,
                    reason=f"budget: predicted {predicted:.0f} s x "
                    f"{repeats} + overhead > {left:.0f} s left",
                )
            )
            continue
        records.append(_worker(size, dtype, chunk, repeats, timeout_s=max(60.0, left + 60.0)))
    base = records[0]
    for r in records:
        r["ns_per_point_vs_smallest"] = r["ns_per_point"] / base["ns_per_point"]
        r["rss_growth_kb"] = r["rss_peak_kb"] - r["rss_after_compile_kb"]
        r["rss_growth_minus_output_kb"] = r["rss_growth_kb"] - r["output_bytes"] / 1024
    rows = [
        [
            r["size"],
            "x".join(map(str, r["grid"])),
            r["dtype"],
            r["chunk"],
            f"{r['timing']['median']:.4g}",
            f"{r['timing']['rel_iqr'] * 100:.0f}%",
            r["timing"]["n"],
            f"{r['points_per_s']:.4g}",
            f"{r['ns_per_point']:.4g}",
            f"{r['ns_per_point_vs_smallest']:.2f}",
            f"{r['compile_s']:.1f}",
            f"{r['output_bytes'] / 2**20:.1f}",
            f"{r['rss_growth_kb'] / 1024:.1f}",
            f"{r['rss_peak_kb'] / 1024:.0f}",
            (
                f"{r['device_memory']['peak_bytes_in_use'] / 2**20:.0f}"
                if "peak_bytes_in_use" in r["device_memory"]
                else "-"
            ),
        ]
        for r in records
    ]
    print_table(
        f"grid sweeps on {base['device_kind']} ({base['platform']}), one fresh "
        "process per size; time = median of repeats, spread = IQR/median",
        [
            "points",
            "grid",
            "dtype",
            "chunk",
            "time s",
            "spread",
            "reps",
            "points/s",
            "ns/point",
            "vs smallest",
            "compile s",
            "output MiB",
            "RSS growth MiB",
            "RSS peak MiB",
            "device peak MiB",
        ],
        rows,
    )
    for s in skipped:
        print(f"  skipped {s['size']:.0e}: {s['reason']}")
    return dict(dtype=dtype, chunk=chunk, sizes=records, skipped=skipped)
