"""`terrajax fit LOG.csv [LOG2.csv ...]`: soil identification from single-wheel logs.

Application layer: imports `fitting` lazily (inside the command), so that
`import terrajax` never pulls it in. Writes the fitted soil as TOML (loadable
by every other command through `--soil`), the full result as JSON and a PNG
of measured vs fitted drawbar pull and side force against slip per slip angle.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["register", "cmd_fit", "plot_fit"]


def register(subparsers) -> None:
    """Add the `fit` subcommand to the `terrajax` argument parser."""
    p = subparsers.add_parser("fit", help="fit soil parameters to single-wheel logs; "
                                          "TOML + JSON + PNG")
    p.add_argument("logs", nargs="+", metavar="LOG.csv",
                   help="log CSV files (SPEC §8; geometry from the sidecar <name>.toml); "
                        "several logs are fitted jointly (same soil)")
    p.add_argument("--radius", type=float, default=None, help="wheel radius, m (overrides sidecars)")
    p.add_argument("--width", type=float, default=None, help="wheel width, m (overrides sidecars)")
    p.add_argument("--initial", default=None,
                   help="start soil: preset name or TOML (default ishigami2006-regolith)")
    p.add_argument("--free", default=None,
                   help="comma-separated soil fields to fit (default c,phi,kc,kphi,n,kx0,kx1,ky0,ky1)")
    p.add_argument("--fix", action="append", default=[], metavar="FIELD=VALUE",
                   help="hold a field fixed (SI; FIELD_deg=VALUE for degrees); repeatable")
    p.add_argument("--slip-min", type=float, default=-1.0, help="smallest slip kept")
    p.add_argument("--slip-max", type=float, default=1.0, help="largest slip kept")
    p.add_argument("--max-angle-deg", type=float, default=None, help="largest |slip angle| kept, deg")
    p.add_argument("--starts", type=int, default=4, help="number of starting soils")
    p.add_argument("--max-iter", type=int, default=100, help="Levenberg-Marquardt iterations")
    p.add_argument("--out", default="fit_out", help="output folder")
    p.set_defaults(func=cmd_fit)


def _parse_fixed(items) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--fix expects FIELD=VALUE, got {item!r}")
        key = key.strip()
        scale = 1.0
        if key.endswith("_deg"):
            key, scale = key[:-4], math.pi / 180.0
        try:
            out[key] = float(value) * scale
        except ValueError:
            raise ValueError(f"--fix {item!r}: {value!r} is not a number") from None
    return out


def cmd_fit(args) -> int:
    import jax

    import fitting
    import terrajax as tj

    fixed = _parse_fixed(args.fix)
    free = fitting.DEFAULT_FREE if args.free is None else tuple(
        f.strip() for f in args.free.split(",") if f.strip())
    logs = []
    for path in args.logs:
        log = fitting.load_log(path, radius=args.radius, width=args.width)
        sel = fitting.select(log, slip_min=args.slip_min, slip_max=args.slip_max,
                             max_slip_angle=None if args.max_angle_deg is None
                             else math.radians(args.max_angle_deg))
        print(f"[1/4] {path}: {log.n_rows} rows, {sel.n_rows} selected "
              f"(r={log.radius} m, b={log.width} m)", flush=True)
        if sel.n_rows == 0:
            raise ValueError(f"{path}: no rows left after the slip/angle selection")
        logs.append(sel)
    initial = tj.load_soil(args.initial) if args.initial else None

    t0 = time.perf_counter()
    last = [0.0]

    def progress(it, cost):
        now = time.perf_counter()
        if now - last[0] > 0.2:  # throttle: the loop may run many iterations per second
            last[0] = now
            print(f"\r[3/4] iteration {int(it):3d}  cost {float(cost):.6g}   ", end="",
                  file=sys.stderr, flush=True)

    print(f"[2/4] compiling and fitting ({', '.join(f for f in free if f not in fixed)}) "
          f"from {args.starts} starts; the first compile takes a while...", flush=True)
    import warnings

    with jax.enable_x64(True), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", fitting.IdentifiabilityWarning)
        result = fitting.fit_soil(logs, initial=initial, free=free, fixed=fixed,
                                  starts=args.starts, max_iter=args.max_iter, progress=progress)
    print("", file=sys.stderr)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    print(f"[3/4] {result.message} in {time.perf_counter() - t0:.1f} s", flush=True)
    print(result.summary())

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    toml_path, json_path, png_path = out / "soil.toml", out / "fit.json", out / "fit.png"
    names = ", ".join(str(p) for p in args.logs)
    tj.save_soil(toml_path, result.soil,
                 comment=f"fitted by `terrajax fit` to {names}\n{result.message}, "
                         f"chi2/dof = {result.reduced_chi2:.4g}"
                 + "".join(f"\n{n}" for n in result.identifiability))
    payload = result.to_dict()
    payload["logs"] = [str(p) for p in args.logs]
    json_path.write_text(json.dumps(payload, indent=2, allow_nan=False, default=float))
    plot_fit(result, png_path, title=f"terrajax fit: {names}")
    print(f"[4/4] wrote {toml_path}, {json_path}, {png_path}")
    return 0


def plot_fit(result, path, *, title: str = "", gravity: float = 9.80665) -> None:
    """Measured (markers) vs fitted (lines) drawbar pull and side force vs slip.

    One colour per slip-angle group; each curve is the fitted model at the
    group's mean load and (first) wheel; small crosses are the model at each
    row's own load.

    Args:
        result: A `fitting.FitResult`.
        path: PNG path.
        title: Figure title.
        gravity: m/s^2, as in the fit.
    """
    import jax

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import terrajax as tj
    from fitting._fit import _angle_groups

    d = result.data
    labels = _angle_groups(d["slip_angle"])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), constrained_layout=True)
    colors = plt.cm.viridis(np.linspace(0, 0.9, max(labels.max() + 1, 1)))
    slips = np.linspace(min(d["slip"].min(), 0.0), d["slip"].max(), 60)
    for g in range(labels.max() + 1):
        sel = labels == g
        beta = float(np.mean(d["slip_angle"][sel]))
        load = float(np.mean(d["load"][sel]))
        wheel = tj.Wheel(radius=float(d["radius"][sel][0]), width=float(d["width"][sel][0]))
        with jax.enable_x64(True):
            curve = tj.wheel_forces(result.soil, wheel, load, slips, beta, gravity, throw=False)
        col = colors[g]
        lab = f"{math.degrees(abs(beta)):.0f}°"
        for ax, meas, fit, model in ((axes[0], "drawbar_pull", "fit_drawbar_pull", curve.drawbar_pull),
                                     (axes[1], "side_force", "fit_side_force", curve.side_force)):
            ax.plot(slips, np.asarray(model), color=col, label=f"β={lab} fit (W={load:.0f} N)")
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
