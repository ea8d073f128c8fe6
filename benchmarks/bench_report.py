"""Benchmark: `terrajax report` end to end, cold and warm, with each cache apart.

Three runs of the command line's main job in fresh processes, one after the
other, on one cache folder:

1. **cold**: the folder is empty (what CI and a first run on a machine see);
2. **warm, JAX's cache only**: the folder as the cold run left it, with
   terrajax's program cache kept off in that process (the behaviour before
   it: every entry point is traced and lowered again, then XLA's compile is
   loaded from JAX's cache);
3. **warm**: both caches, as a user's second run (entry points loaded without
   tracing).

Issue 10's targets: <= 30 s cold, <= 10 s for a second run. Each run's wall
time is the process's (Python and imports included); the report's own step
times come from its results.json. The results of the three runs must be
identical (timings and the date apart), or the benchmark raises.

Run: python -m benchmarks run --only report (about 3 minutes on 2 cores)
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ._common import ROOT

_VOLATILE = ("timings_s", "alongside_s", "generated")


# The command line with terrajax's program cache kept off (JAX's stays on).
_WITHOUT_PROGRAMS = (
    "import sys, terrajax; terrajax.set_program_cache = lambda *a, **k: None; "
    "from terrajax_app.cli import main; sys.exit(main(sys.argv[1:]))"
)


def _report(out: Path, cache: Path, programs: bool = True) -> tuple[float, dict]:
    env = dict(os.environ, TERRAJAX_CACHE_DIR=str(cache))
    env.pop("TERRAJAX_NO_CACHE", None)
    command = ["-m", "terrajax_app.cli"] if programs else ["-c", _WITHOUT_PROGRAMS]
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, *command, "report", "--out", str(out), "--quiet"],
        check=True,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "results.json").read_text())


def run(quick: bool = False) -> dict:
    del quick  # one size: the report's built-in defaults
    work = Path(tempfile.mkdtemp(prefix="bench-report-"))
    try:
        cache = work / "cache"
        runs = {}
        results = {}
        for name in ("cold", "warm_jax_cache_only", "warm"):
            wall, res = _report(work / name, cache, programs=name != "warm_jax_cache_only")
            runs[name] = dict(wall_s=round(wall, 2), steps_s=res["timings_s"])
            results[name] = {k: v for k, v in res.items() if k not in _VOLATILE}
        same = all(results[n] == results["cold"] for n in results)
        if not same:
            raise AssertionError("the three report runs gave different results")
        out = dict(
            runs=runs,
            identical_results=same,
            programs_mb=round(
                sum(p.stat().st_size for p in (cache / "programs").glob("*")) / 2**20, 1
            ),
            targets_s=dict(cold=30.0, warm=10.0),
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("\nterrajax report (built-in defaults), fresh processes, one cache folder")
    print(f"{'run':24s} {'wall s':>8s}  steps (s)")
    for name, r in out["runs"].items():
        steps = ", ".join(f"{k.split(' ')[0]} {v:.1f}" for k, v in r["steps_s"].items())
        print(f"{name:24s} {r['wall_s']:8.1f}  {steps}")
    print(f"programs/: {out['programs_mb']} MB; results identical: {out['identical_results']}")
    return out
