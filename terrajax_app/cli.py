"""Command-line application: `terrajax sweep | fit | limits | report`.

This is the application layer (`terrajax_app`): the one package that uses
both the physics (`terrajax`) and the identification package (`fitting`).
It imports them lazily so that `terrajax --help` starts at once.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from ._cli_common import DEFAULT_SOIL, CliError, FitRejected, add_out, add_soil, global_flags
from ._outdir import OutputError, StagedOutput
from ._progress import Steps

__all__ = ["main", "CliError"]

DEG = math.pi / 180.0

#: `terrajax sweep` ranges when neither a flag nor the config's [sweep] table
#: gives them (precedence: explicit flag > config file > these).
SWEEP_DEFAULTS = dict(
    load=64.7,
    slip_min=0.0,
    slip_max=0.8,
    slip_steps=81,
    angle_min_deg=0.0,
    angle_max_deg=30.0,
    angle_steps=7,
)
#: The wheel when neither --wheel, --radius/--width nor the config's [wheel] gives it, m.
WHEEL_DEFAULTS = dict(radius=0.09, width=0.11)


def _float_range(lo: float, hi: float, steps: int) -> np.ndarray:
    if steps < 1:
        raise CliError(f"steps must be >= 1, got {steps}")
    return np.linspace(lo, hi, steps)


def _add_soil_wheel_args(p: argparse.ArgumentParser) -> None:
    add_soil(
        p,
        default=None,
        help="soil preset name or TOML file (e.g. from `terrajax fit`); "
        f"default: the config's [soil] table, else {DEFAULT_SOIL}",
    )
    p.add_argument(
        "--radius",
        type=float,
        default=None,
        help=f"wheel radius, m (default {WHEEL_DEFAULTS['radius']})",
    )
    p.add_argument(
        "--width",
        type=float,
        default=None,
        help=f"wheel width, m (default {WHEEL_DEFAULTS['width']})",
    )
    p.add_argument(
        "--wheel", default=None, help="wheel TOML (radius_m, width_m); overrides --radius/--width"
    )


def _soil_and_wheel(args, data: dict):
    """Soil and wheel: explicit flags, else the config file's tables, else the defaults.

    Args:
        args: The parsed `sweep` arguments.
        data: The parsed `--config` file ({} without one).

    Returns:
        (soil, soil label for titles, wheel).
    """
    import terrajax as tj
    from terrajax.io import load_soil, load_wheel, soil_from_mapping

    if args.soil is not None:
        soil, label = load_soil(args.soil), args.soil
    elif "soil" in data:
        soil = soil_from_mapping(data["soil"], where=f"{args.config} [soil]")
        label = f"{args.config} [soil]"
    else:
        soil, label = load_soil(DEFAULT_SOIL), DEFAULT_SOIL
    if args.wheel:
        return soil, label, load_wheel(args.wheel)
    base = load_wheel(args.config) if "wheel" in data else tj.Wheel(**WHEEL_DEFAULTS)
    wheel = tj.Wheel(
        radius=base.radius if args.radius is None else args.radius,
        width=base.width if args.width is None else args.width,
    )
    return soil, label, wheel


# --------------------------------------------------------------------------- sweep


def _read_config(args) -> dict:
    """The parsed `--config` TOML ({} without one)."""
    if not args.config:
        return {}
    from terrajax.io import read_toml

    return read_toml(args.config)


def _sweep_config(args, data: dict) -> dict:
    """The sweep ranges: explicit flags, else the config's [sweep] table, else defaults."""
    cfg = dict(SWEEP_DEFAULTS)
    for key, value in data.get("sweep", {}).items():
        if key not in cfg:
            raise CliError(f"{args.config}: unknown [sweep] key {key!r}; allowed: {', '.join(cfg)}")
        cfg[key] = value
    for key in SWEEP_DEFAULTS:
        if getattr(args, key) is not None:  # given on the command line
            cfg[key] = getattr(args, key)
    return cfg


def cmd_sweep(args) -> int:
    import terrajax as tj

    from . import _plots

    with StagedOutput(args.out) as stage:  # --out is checked before any work
        data = _read_config(args)
        cfg = _sweep_config(args, data)
        soil, soil_label, wheel = _soil_and_wheel(args, data)
        slips = _float_range(cfg["slip_min"], cfg["slip_max"], int(cfg["slip_steps"]))
        angles = _float_range(cfg["angle_min_deg"], cfg["angle_max_deg"], int(cfg["angle_steps"]))
        steps = Steps(2, quiet=args.quiet)
        with steps.step(
            f"sweep: {len(slips)} slips x {len(angles)} slip angles at load "
            f"{cfg['load']} N, wheel r={wheel.radius} m b={wheel.width} m"
        ):
            result = tj.sweep(
                soil,
                wheel,
                load=np.array([float(cfg["load"])]),
                slip=slips,
                slip_angle=angles * DEG,
            )
        with steps.step("writing sweep.csv and fig5.png"):
            write_sweep_csv(stage.path / "sweep.csv", result)
            _plots.fig5(
                result,
                stage.path / "fig5.png",
                title=f"{soil_label}, r={wheel.radius} m, b={wheel.width} m, W={cfg['load']} N",
            )
    failed = int(np.sum(np.asarray(result.status) != 0))
    print(
        f"wrote {stage.out / 'sweep.csv'} ({int(np.prod(result.shape))} rows) and "
        f"{stage.out / 'fig5.png'}"
        + (f"; {failed} points failed (see status column)" if failed else "")
    )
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
    columns.update(
        drawbar_pull_n=result.drawbar_pull,
        side_force_n=result.side_force,
        torque_nm=result.torque,
        sinkage_m=result.sinkage,
    )
    flat = {k: np.asarray(v).reshape(-1) for k, v in columns.items()}
    status = np.asarray(result.status).reshape(-1)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(flat) + ["status"])
        for i in range(status.size):
            w.writerow([f"{flat[k][i]:.10g}" for k in flat] + [tj.RESULTS(int(status[i])).name])


# --------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    """The `terrajax` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="terrajax", description=__doc__.splitlines()[0], parents=[global_flags(suppress=False)]
    )
    sub = parser.add_subparsers(dest="command", required=True)
    # The global flags are accepted after the command name too.
    parents = [global_flags(suppress=True)]

    p = sub.add_parser("sweep", help="grid sweep of one wheel; CSV + Fig. 5 PNG", parents=parents)
    _add_soil_wheel_args(p)
    d = SWEEP_DEFAULTS
    p.add_argument("--load", type=float, default=None, help=f"normal load, N (default {d['load']})")
    for flag, kind, what in (
        ("slip-min", float, "smallest slip"),
        ("slip-max", float, "largest slip"),
        ("slip-steps", int, "number of slips"),
        ("angle-min-deg", float, "smallest slip angle, deg"),
        ("angle-max-deg", float, "largest slip angle, deg"),
        ("angle-steps", int, "number of slip angles"),
    ):
        p.add_argument(
            f"--{flag}",
            type=kind,
            default=None,
            help=f"{what} (default {d[flag.replace('-', '_')]})",
        )
    p.add_argument(
        "--config",
        default=None,
        help="TOML with optional [sweep] (keys as the flags, underscores), "
        "[soil] and [wheel] tables; flags given explicitly override it",
    )
    add_out(p, "sweep_out", "sweep.csv and fig5.png")
    p.set_defaults(func=cmd_sweep)

    from . import _cli_fit, _cli_limits, _cli_report

    for module in (_cli_fit, _cli_limits, _cli_report):
        module.register(sub, parents)
    return parser


def _message(err: BaseException) -> str:
    # No traceback for a user error. A log error lists its problems one per
    # line; everything else is one line.
    if isinstance(err, KeyError) and err.args:
        return str(err.args[0])
    if isinstance(err, OSError) and err.strerror:
        return f"{err.filename}: {err.strerror}" if err.filename else err.strerror
    return str(err).strip() or type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Run one command; return its exit status.

    Exit status: 0 success; 1 a fit that ran but is not trustworthy (nothing
    written without `--force`); 2 a user error (bad input, unwritable
    `--out`), printed as one line without a traceback; 130 interrupted.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    import jax

    from ._cli_cache import compilation_cache

    try:
        # The application computes in float64 (scoped: the library never
        # changes the global JAX configuration).
        with compilation_cache(args.no_cache, args.command), jax.enable_x64(True):
            return int(args.func(args) or 0)
    except FitRejected as err:
        print(f"terrajax {args.command}: {err}", file=sys.stderr)
        return 1
    except (CliError, OutputError, ValueError, KeyError, OSError, RuntimeError) as err:
        print(f"terrajax {args.command}: error: {_message(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"terrajax {args.command}: interrupted; --out left as it was", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
