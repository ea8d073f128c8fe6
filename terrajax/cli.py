"""Command-line application: `terrajax sweep | fit | limits | report`.

This is the application layer: it is the one place that uses both the
physics (`terrajax`) and the identification package (`fitting`), which it
imports lazily so that `import terrajax` never pulls in `fitting`.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from pathlib import Path

import numpy as np

__all__ = ["main"]

DEG = math.pi / 180.0


class CliError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def _float_range(lo: float, hi: float, steps: int) -> np.ndarray:
    if steps < 1:
        raise CliError(f"steps must be >= 1, got {steps}")
    return np.linspace(lo, hi, steps)


def _add_soil_wheel_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--soil", default="ishigami2006-regolith",
                   help="soil preset name or TOML file (e.g. from `terrajax fit`)")
    p.add_argument("--radius", type=float, default=0.09, help="wheel radius, m")
    p.add_argument("--width", type=float, default=0.11, help="wheel width, m")
    p.add_argument("--wheel", default=None, help="wheel TOML (radius_m, width_m); overrides --radius/--width")


def _soil_and_wheel(args):
    import terrajax as tj
    from terrajax._io import load_soil, load_wheel

    soil = load_soil(args.soil)
    wheel = load_wheel(args.wheel) if args.wheel else tj.Wheel(radius=args.radius,
                                                               width=args.width)
    return soil, wheel


# --------------------------------------------------------------------------- sweep


def _sweep_config(args) -> dict:
    """Ranges from flags, overridden by a TOML [sweep] table when given."""
    cfg = dict(load=args.load, slip_min=args.slip_min, slip_max=args.slip_max,
               slip_steps=args.slip_steps, angle_min_deg=args.angle_min_deg,
               angle_max_deg=args.angle_max_deg, angle_steps=args.angle_steps)
    if args.config:
        from terrajax._io import read_toml

        data = read_toml(args.config)
        table = data.get("sweep", {})
        for key, value in table.items():
            if key not in cfg:
                raise CliError(f"{args.config}: unknown [sweep] key {key!r}; allowed: "
                               f"{', '.join(cfg)}")
            cfg[key] = value
        if "soil" in data:
            args.soil_table = data["soil"]
        if "wheel" in data:
            args.wheel = args.config
    return cfg


def cmd_sweep(args) -> int:
    import terrajax as tj
    from terrajax import _plots
    from terrajax._io import soil_from_mapping

    cfg = _sweep_config(args)
    soil, wheel = _soil_and_wheel(args)
    if getattr(args, "soil_table", None) is not None:
        soil = soil_from_mapping(args.soil_table, where=f"{args.config} [soil]")
    slips = _float_range(cfg["slip_min"], cfg["slip_max"], int(cfg["slip_steps"]))
    angles = _float_range(cfg["angle_min_deg"], cfg["angle_max_deg"], int(cfg["angle_steps"]))
    out = Path(args.out)
    print(f"sweep: {len(slips)} slips x {len(angles)} slip angles at load {cfg['load']} N, "
          f"wheel r={wheel.radius} m b={wheel.width} m", flush=True)
    result = tj.sweep(soil, wheel, load=np.array([float(cfg["load"])]), slip=slips,
                      slip_angle=angles * DEG)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "sweep.csv"
    write_sweep_csv(csv_path, result)
    png_path = out / "fig5.png"
    _plots.fig5(result, png_path, title=f"{args.soil}, r={wheel.radius} m, b={wheel.width} m, "
                f"W={cfg['load']} N")
    failed = int(np.sum(np.asarray(result.status) != 0))
    print(f"wrote {csv_path} ({int(np.prod(result.shape))} rows) and {png_path}"
          + (f"; {failed} points failed (see status column)" if failed else ""))
    return 0


def write_sweep_csv(path: Path, result) -> None:
    """One row per grid point; angles in degrees in *_deg columns."""
    import terrajax as tj

    grids = np.meshgrid(*(result.coords[d] for d in result.dims), indexing="ij")
    columns = {}
    for d, g in zip(result.dims, grids):
        if d in ("slip_angle", "slope"):
            columns[f"{d}_deg"] = np.degrees(g)
        else:
            columns[{"load": "load_n", "slip": "slip"}[d]] = g
    columns.update(drawbar_pull_n=result.drawbar_pull, side_force_n=result.side_force,
                   torque_nm=result.torque, sinkage_m=result.sinkage)
    flat = {k: np.asarray(v).reshape(-1) for k, v in columns.items()}
    status = np.asarray(result.status).reshape(-1)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(flat) + ["status"])
        for i in range(status.size):
            w.writerow([f"{flat[k][i]:.10g}" for k in flat] + [tj.RESULTS(int(status[i])).name])


# --------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="terrajax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sweep", help="grid sweep of one wheel; CSV + Fig. 5 PNG")
    _add_soil_wheel_args(p)
    p.add_argument("--load", type=float, default=64.7, help="normal load, N")
    p.add_argument("--slip-min", type=float, default=0.0)
    p.add_argument("--slip-max", type=float, default=0.8)
    p.add_argument("--slip-steps", type=int, default=81)
    p.add_argument("--angle-min-deg", type=float, default=0.0)
    p.add_argument("--angle-max-deg", type=float, default=30.0)
    p.add_argument("--angle-steps", type=int, default=7)
    p.add_argument("--config", default=None,
                   help="TOML with optional [sweep] (keys as the flags, underscores), "
                        "[soil] and [wheel] tables")
    p.add_argument("--out", default="sweep_out", help="output folder")
    p.set_defaults(func=cmd_sweep)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


_EXTRA_COMMANDS: list = []

from . import _cli_fit  # noqa: E402
_EXTRA_COMMANDS.append(_cli_fit.register)
from . import _cli_limits  # noqa: E402
_EXTRA_COMMANDS.append(_cli_limits.register)
from . import _cli_report  # noqa: E402
_EXTRA_COMMANDS.append(_cli_report.register)


#: XLA options for the command-line runs, which are dominated by compilation
#: (each command compiles its solvers once and runs them briefly): lower LLVM
#: optimisation cuts compile time by ~30-40 % for ~25 % slower kernels. Used
#: only when the user has not set XLA_FLAGS; benchmarks never use them.
FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def main(argv: list[str] | None = None) -> int:
    # Before JAX creates its backend (importing terrajax does not).
    os.environ.setdefault("XLA_FLAGS", FAST_COMPILE_FLAGS)
    parser = build_parser()
    args = parser.parse_args(argv)
    import jax

    try:
        # The application computes in float64 (scoped: the library never
        # changes the global JAX configuration).
        with jax.enable_x64(True):
            return int(args.func(args) or 0)
    except (CliError, ValueError, KeyError, FileNotFoundError, RuntimeError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"terrajax {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
