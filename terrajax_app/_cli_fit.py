"""`terrajax fit LOG.csv [LOG2.csv ...]`: soil identification from single-wheel logs.

Application layer: imports `fitting` lazily (inside the command), so that
the parser is built without it. Writes the fitted soil as TOML (loadable
by every other command through `--soil`), the full result as JSON and a PNG
of measured vs fitted drawbar pull and side force against slip per slip angle,
as one set (`soil.toml`, `fit.json`, `fit.png` in `--out`, swapped in whole).
A fit that is not trustworthy (`fit_problems`) exits with status 1 and
writes nothing unless `--force`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ._cli_common import DEFAULT_SOIL, CliError, FitRejected, add_out, write_json
from ._outdir import StagedOutput
from ._progress import Steps

__all__ = ["register", "cmd_fit", "plot_fit", "fit_problems", "MAX_REDUCED_CHI2"]

#: A reduced chi-square above this means the model does not describe the log
#: (or the stated errors are off by more than 10x): the fitted soil would be
#: a confident wrong number.
MAX_REDUCED_CHI2 = 100.0


def register(subparsers, parents=()) -> None:
    """Add the `fit` subcommand to the `terrajax` argument parser."""
    p = subparsers.add_parser(
        "fit",
        help="fit soil parameters to single-wheel logs; TOML + JSON + PNG",
        parents=list(parents),
    )
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG.csv",
        help="log CSV files (SPEC §8; geometry from the sidecar <name>.toml); "
        "several logs are fitted jointly (same soil)",
    )
    p.add_argument(
        "--radius", type=float, default=None, help="wheel radius, m (overrides sidecars)"
    )
    p.add_argument("--width", type=float, default=None, help="wheel width, m (overrides sidecars)")
    p.add_argument(
        "--initial", default=None, help=f"start soil: preset name or TOML (default {DEFAULT_SOIL})"
    )
    p.add_argument(
        "--free",
        default=None,
        help="comma-separated soil fields to fit (default c,phi,kc,kphi,n,kx0,kx1,ky0,ky1)",
    )
    p.add_argument(
        "--fix",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="hold a field fixed (SI; FIELD_deg=VALUE for degrees); repeatable",
    )
    p.add_argument("--slip-min", type=float, default=-1.0, help="smallest slip kept")
    p.add_argument("--slip-max", type=float, default=1.0, help="largest slip kept")
    p.add_argument(
        "--max-angle-deg", type=float, default=None, help="largest |slip angle| kept, deg"
    )
    p.add_argument(
        "--starts",
        type=int,
        default=None,
        help="number of starting soils (default: 4, or 128 screened and the best 16 "
        "polished when a skid field is free)",
    )
    p.add_argument(
        "--max-iter",
        type=int,
        default=400,  # fitting.FitOptions().max_iter (fitting is imported lazily)
        help="Levenberg-Marquardt iterations per polished start",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="write the result even when the fit is rejected (not converged, "
        f"non-finite or chi2/dof > {MAX_REDUCED_CHI2:g}); the exit status "
        "stays 1",
    )
    add_out(p, "fit_out", "soil.toml, fit.json, fit.png")
    p.set_defaults(func=cmd_fit)


def _parse_fixed(items) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise CliError(f"--fix expects FIELD=VALUE, got {item!r}")
        key = key.strip()
        scale = 1.0
        if key.endswith("_deg"):
            key, scale = key[:-4], math.pi / 180.0
        try:
            out[key] = float(value) * scale
        except ValueError:
            raise CliError(f"--fix {item!r}: {value!r} is not a number") from None
    return out


def fit_problems(result) -> list[str]:
    """Why a `fitting.FitResult` must not be trusted (empty when it may be).

    Judged on the numbers themselves as well as on `converged`, so that a fit
    reporting convergence at a non-finite cost is rejected too.
    """
    problems = []
    if not result.converged:
        problems.append(f"did not converge ({result.message})")
    if not math.isfinite(float(result.cost)):
        problems.append(f"the cost is {float(result.cost)}")
    chi2 = float(result.reduced_chi2)
    if not math.isfinite(chi2):
        problems.append(f"chi2/dof is {chi2}")
    elif chi2 > MAX_REDUCED_CHI2:
        problems.append(
            f"chi2/dof = {chi2:.4g} > {MAX_REDUCED_CHI2:g}: the model does not describe this log"
        )
    if result.failed_rows:
        problems.append(
            f"the fitted model fails to solve {result.failed_rows} of the {result.n_rows} rows"
        )
    return problems


def _load_selected(args, steps, fitting):
    logs = []
    for path in args.logs:
        with steps.step(f"reading {path}") as tick:
            log = fitting.load_log(path, radius=args.radius, width=args.width)
            sel = fitting.select(
                log,
                slip_min=args.slip_min,
                slip_max=args.slip_max,
                max_slip_angle=None
                if args.max_angle_deg is None
                else math.radians(args.max_angle_deg),
            )
            tick.done(
                f"{path}: {log.n_rows} rows, {sel.n_rows} selected "
                f"(r={log.radius} m, b={log.width} m)"
            )
        if sel.n_rows == 0:
            raise CliError(f"{path}: no rows left after the slip/angle selection")
        logs.append(sel)
    return logs


def cmd_fit(args) -> int:
    import warnings

    import fitting
    import terrajax as tj

    with StagedOutput(args.out) as stage:  # --out is checked before any work
        fixed = _parse_fixed(args.fix)
        free = (
            None
            if args.free is None
            else tuple(f.strip() for f in args.free.split(",") if f.strip())
        )
        steps = Steps(len(args.logs) + 2, quiet=args.quiet)
        logs = _load_selected(args, steps, fitting)
        if free is None:
            free = fitting.default_free(
                np.concatenate([np.asarray(lg.slip) for lg in logs]),
                [lg.meta.grouser_height for lg in logs],
            )
        fitted_names = [f for f in free if f not in fixed]
        plan = fitting.default_plan(fitted_names)
        starts = plan.starts if args.starts is None else args.starts
        polished = plan.polish if args.starts is None and plan.polish else starts
        n_rows = sum(int(lg.n_rows) for lg in logs)
        if n_rows < len(fitted_names):
            raise CliError(
                f"{n_rows} row{'s' if n_rows != 1 else ''} selected, fewer than the "
                f"{len(fitted_names)} free parameters ({', '.join(fitted_names)}): "
                "fix some (--fix, --free) or give more data"
            )
        initial = tj.load_soil(args.initial) if args.initial else None

        # No progress callback: an executable with a host callback is never
        # written to the persistent compilation cache, and the fit is most of
        # the compile time. The live indicator shows the elapsed time instead.
        with (
            steps.step(
                f"fitting {', '.join(fitted_names)} from {starts} starts"
                + (f" (the best {polished} polished)" if polished < starts else "")
            ) as tick,
            warnings.catch_warnings(record=True) as caught,
        ):
            warnings.simplefilter("always", fitting.IdentifiabilityWarning)
            result = fitting.fit_soil(
                logs,
                initial=initial,
                free=free,
                fixed=fixed,
                starts=args.starts,  # None: the library's plan for the free fields
                max_iter=args.max_iter,
            )
            tick.done(f"{result.message}; chi2/dof = {float(result.reduced_chi2):.4g}")
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        print(result.summary())
        problems = fit_problems(result)
        if problems and not args.force:
            raise FitRejected(
                "fit rejected: " + "; ".join(problems) + f". Nothing written to "
                f"{args.out} (--force writes it anyway)"
            )
        with steps.step("writing soil.toml, fit.json, fit.png"):
            _write_set(stage.path, result, args, problems)
    print(f"wrote {stage.out}/soil.toml, fit.json, fit.png")
    if problems:
        raise FitRejected("fit rejected but written (--force): " + "; ".join(problems))
    return 0


def _write_set(folder: Path, result, args, problems) -> None:
    import terrajax as tj

    names = ", ".join(str(p) for p in args.logs)
    warning = "".join(f"\nREJECTED: {p}" for p in problems)
    tj.save_soil(
        folder / "soil.toml",
        result.soil,
        comment=f"fitted by `terrajax fit` to {names}\n{result.message}, "
        f"chi2/dof = {result.reduced_chi2:.4g}"
        + warning
        + "".join(f"\n{n}" for n in result.identifiability),
    )
    payload = result.to_dict()
    payload["logs"] = [str(p) for p in args.logs]
    payload["accepted"] = not problems
    payload["problems"] = problems
    write_json(folder / "fit.json", payload)
    plot_fit(result, folder / "fit.png", title=f"terrajax fit: {names}")


def plot_fit(result, path, *, title: str = "", gravity: float | None = None) -> None:
    """Measured (markers) vs fitted (lines) drawbar pull and side force vs slip.

    One colour per slip-angle group; each curve is the fitted model at the
    group's mean load and (first) wheel; small crosses are the model at each
    row's own load.

    Args:
        result: A `fitting.FitResult`.
        path: PNG path.
        title: Figure title.
        gravity: m/s^2, as in the fit (default `terrajax.EARTH`).
    """
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import terrajax as tj
    from fitting import angle_groups

    gravity = tj.EARTH if gravity is None else gravity
    d = result.data
    labels = angle_groups(d["slip_angle"])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), constrained_layout=True)
    colors = plt.cm.viridis(np.linspace(0, 0.9, max(labels.max() + 1, 1)))
    slips = np.linspace(min(d["slip"].min(), 0.0), d["slip"].max(), 60)
    for g in range(labels.max() + 1):
        sel = labels == g
        beta = float(np.mean(d["slip_angle"][sel]))
        load = float(np.mean(d["load"][sel]))
        wheel = tj.Wheel(
            radius=float(d["radius"][sel][0]),
            width=float(d["width"][sel][0]),
            grouser_height=float(d["grouser_height"][sel][0]),
        )
        curve = None
        if abs(beta) < math.pi / 2:  # no model curve outside the model's domain; data still shown
            with jax.enable_x64(True):
                curve = tj.wheel_forces(result.soil, wheel, load, slips, beta, gravity, throw=False)
        col = colors[g]
        lab = f"{math.degrees(abs(beta)):.0f}°"
        for ax, meas, fit, model in (
            (axes[0], "drawbar_pull", "fit_drawbar_pull", "drawbar_pull"),
            (axes[1], "side_force", "fit_side_force", "side_force"),
        ):
            if curve is not None:
                ax.plot(
                    slips,
                    np.asarray(getattr(curve, model)),
                    color=col,
                    label=f"β={lab} fit (W={load:.0f} N)",
                )
            keep = sel if meas == "drawbar_pull" else sel & d["has_side_force"]
            ax.plot(d["slip"][keep], d[meas][keep], "o", color=col, mfc="none", ms=5)
            ax.plot(d["slip"][keep], d[fit][keep], "x", color=col, ms=4, alpha=0.6)
    for ax, name in zip(axes, ("drawbar pull $F_x$ [N]", "side force $F_y$ [N]")):
        ax.set_xlabel("slip ratio s [-]")
        ax.set_title(name + "  (o measured, x fitted at row load, — fit)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
