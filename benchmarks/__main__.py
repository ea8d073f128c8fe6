"""Entry point: ``python -m benchmarks {run,plot} ...`` (run from the repo root).

    python -m benchmarks run [--quick] [--device cpu|gpu] [--out results.json]
                             [--only contact,sweep,solvers,...] [--budget-s S]
    python -m benchmarks plot results.json [--outdir plots/] [--run -1]

`run` executes the selected benchmarks in order, printing each one's table,
and appends one record (environment + every benchmark's dict) to the JSON
file. A benchmark that raises is recorded with its error and the suite goes
on, so one failure does not lose the other figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback

ALL = ("contact", "profile", "sweep", "grad", "fit", "limits", "solvers", "report")


def _benchmarks(args):
    """name -> zero-argument callable returning the benchmark's dict (or None: absent)."""
    gpu = args.device == "gpu"
    budget = args.budget_s

    def contact():
        from . import bench_contact

        return bench_contact.run(
            quick=args.quick, budget_s=budget, n_states=(2**20 if gpu and not args.quick else None)
        )

    def profile():
        from . import bench_profile

        return bench_profile.run(quick=args.quick, budget_s=budget)

    def sweep():
        from . import bench_sweep

        sizes = [int(float(s)) for s in args.sizes.split(",")] if args.sizes else None
        return bench_sweep.run(
            quick=args.quick, gpu=gpu, budget_s=args.sweep_budget_s or budget, sizes=sizes
        )

    def grad():
        from . import bench_grad

        return bench_grad.run(
            quick=args.quick, budget_s=budget, size=(40000 if gpu and not args.quick else None)
        )

    def fit():
        from . import bench_fit

        return bench_fit.run(quick=args.quick)

    def limits():
        try:
            from . import bench_limits
        except ImportError:
            print("\nlimits: benchmarks/bench_limits.py not present, skipped")
            return None
        return bench_limits.run(quick=args.quick)

    def solvers():
        from . import bench_solvers

        return bench_solvers.run(quick=args.quick, budget_s=budget)

    def report():
        from . import bench_report

        return bench_report.run(quick=args.quick)

    return dict(
        contact=contact,
        profile=profile,
        sweep=sweep,
        grad=grad,
        fit=fit,
        limits=limits,
        solvers=solvers,
        report=report,
    )


def cmd_run(args) -> int:
    import jax

    if args.device == "gpu" and jax.devices()[0].platform != "gpu":
        print(f"--device gpu but JAX sees {jax.devices()}", file=sys.stderr)
        return 2
    from ._common import environment

    env = environment()
    print(
        f"terrajax benchmarks: {env['device_count']} x {env['device_kind']} "
        f"({env['platform']}), jax {env['jax']}, commit {env['commit']}"
        f"{' (dirty tree)' if env['dirty_tree'] else ''}, {env['date']}"
        f"{', QUICK' if args.quick else ''}"
    )
    names = args.only.split(",") if args.only else list(ALL)
    unknown = set(names) - set(ALL)
    if unknown:
        print(f"unknown benchmarks {sorted(unknown)}; choose from {ALL}", file=sys.stderr)
        return 2
    table = _benchmarks(args)
    record = dict(
        environment=env, quick=args.quick, device_arg=args.device, benchmarks={}, wall_s={}
    )
    failed = 0
    for name in names:
        t = time.perf_counter()
        try:
            out = table[name]()
            if out is not None:
                record["benchmarks"][name] = out
        except Exception as e:  # noqa: BLE001 -- record and go on
            failed += 1
            traceback.print_exc()
            record["benchmarks"][name] = {"error": f"{type(e).__name__}: {e}"}
        record["wall_s"][name] = time.perf_counter() - t
        print(f"  [{name}: {record['wall_s'][name]:.0f} s]", flush=True)
        if args.out:  # after every benchmark, so a timeout keeps what was done
            _write_partial(args.out, record)
    print(f"\nwrote {args.out}" if args.out else "")
    return 1 if failed else 0


_written = {}
_INTO_LAST = {}


def _write_partial(path, record):
    """Append the record once, then keep replacing that last entry."""
    import json
    from pathlib import Path

    from ._common import _jsonable, append_run

    if path not in _written and _INTO_LAST.get(path) and Path(path).exists():
        # Merge into the file's last run (gpu.sh: one process per benchmark).
        data = json.loads(Path(path).read_text())
        last = data["runs"][-1]
        last["benchmarks"].update(record["benchmarks"])
        last["wall_s"].update(record["wall_s"])
        _written[path] = True
        record["benchmarks"], record["wall_s"] = last["benchmarks"], last["wall_s"]
        record.update({k: v for k, v in last.items() if k not in ("benchmarks", "wall_s")})
        Path(path).write_text(json.dumps(data, indent=1, default=_jsonable))
        return
    if path not in _written:
        append_run(path, record)
        _written[path] = True
        return
    data = json.loads(Path(path).read_text())
    data["runs"][-1] = record
    Path(path).write_text(json.dumps(data, indent=1, default=_jsonable))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run benchmarks, print tables, append JSON")
    r.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    r.add_argument(
        "--device",
        choices=("cpu", "gpu"),
        default=None,
        help="JAX platform (default: JAX's default device)",
    )
    r.add_argument("--out", default=None, help="JSON results file to append to")
    r.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(ALL)}")
    r.add_argument(
        "--budget-s", type=float, default=120.0, help="time budget per benchmark's timed part, s"
    )
    r.add_argument(
        "--sweep-budget-s",
        type=float,
        default=None,
        help="budget of the sweep scaling benchmark, s (default --budget-s)",
    )
    r.add_argument("--sizes", default=None, help="sweep sizes, e.g. 1e3,1e4")
    r.add_argument(
        "--into-last",
        action="store_true",
        help="merge into the last run of --out instead of appending a new one",
    )
    p = sub.add_parser("plot", help="turn a results file into PNGs")
    p.add_argument("results")
    p.add_argument("--outdir", default="benchmark_plots")
    p.add_argument("--run", type=int, default=-1, help="which run of the file (default last)")
    args = ap.parse_args(argv)
    if args.cmd == "plot":
        from .plot import plot

        for f in plot(args.results, args.outdir, args.run):
            print(f)
        return 0
    if args.out and args.into_last:
        _INTO_LAST[args.out] = True
    if args.device:
        # Before jax is imported anywhere: pick the platform.
        os.environ["JAX_PLATFORMS"] = {"cpu": "cpu", "gpu": "cuda"}[args.device]
    return cmd_run(args)


if __name__ == "__main__":
    sys.exit(main())
