"""Issue 12 validation: the wheel-model extensions on the real CMU K10-mini data.

Fits the shipped logs (`fitting/data/cmu_k10mini/`, r = 0.058 m, b = 0.05 m)
with n fixed at 1 and a0, a1, lam at the paper's values (the protocol of the
issue's baseline numbers), with and without each extension, and prints the
RMS drawbar-pull error, per row as a fraction of that row's load, over all
rows, per slip angle and per sign of slip (driving s >= -0.01, braking
s < -0.01). Every number in docs/fitting.md's "Extensions on real data"
section comes from this script:

    PYTHONPATH=. python scripts/validate_extensions.py [--json out.json]

About 20 fits of 3-120 s each (mostly compilation) on a 2-core CPU, ~6 min
(`--part grouser` and `--part smooth` split them into two processes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import warnings

import jax
import numpy as np

import fitting
import terrajax as tj

jax.config.update("jax_enable_x64", True)

MAX_ANGLE = np.deg2rad(30.0)
ANGLES_DEG = (0, 15, 30)
FIXED = {"n": 1.0}
#: rel_floor making every row's sigma ~0.3 load: rows weighted equally in units of
#: their load, as the RMS reported here counts them (the default floor, 0.02, leaves
#: the rig's stds in charge, and the locked rows' drawbar-pull std is 0.32 load
#: against 0.04-0.1 elsewhere).
EQUAL_ROWS = 0.3
#: A start for the braking fits: deep skid-sinkage and a soil heap ahead of the
#: wheel, rounded from an exploratory (SciPy, unweighted) fit of the same model.
#: The fit's optimum depends on the start (`START_SCAN` measures how much).
BRAKING_START = tj.Soil(
    c=800.0,
    phi=0.406,
    kc=0.0,
    kphi=3.6e7,
    n=1.0,
    kx0=0.0185,
    kx1=0.001,
    ky0=0.003,
    ky1=0.001,
    rho=1330.0,
    a0=0.4,
    a1=0.15,
    lam=0.9,
    n1_skid=0.91,
    front_bulldozing=3.3,
)
#: Starts around BRAKING_START: (n1_skid, front_bulldozing) pairs.
START_SCAN = tuple((a, b) for a in (0.8, 0.9, 0.91, 1.0) for b in (2.0, 3.3, 5.0))


def _log(name: str, slip_min: float, smooth: bool = False) -> fitting.WheelLog:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fitting.DomainWarning)
        log = fitting.load_log(fitting.builtin_log(f"cmu_k10mini/{name}"))
    log = fitting.select(log, slip_min=slip_min, max_slip_angle=MAX_ANGLE)
    if smooth:  # the grouser wheel fitted as if it were smooth
        meta = dataclasses.replace(log.meta, grouser_height=0.0, grouser_count=0)
        log = log._replace(meta=meta)
    return log


def _errors(soil: tj.Soil, log: fitting.WheelLog) -> np.ndarray:
    out = tj.wheel_forces(soil, log.wheel, log.load, log.slip, log.slip_angle, throw=False)
    ok = np.asarray(out.status) == 0
    err = (np.asarray(out.drawbar_pull) - np.asarray(log.drawbar_pull)) / np.asarray(log.load)
    return np.where(ok, err, np.nan)


def _rms(e) -> float:
    return float(100.0 * np.sqrt(np.mean(e**2))) if e.size else float("nan")


def _breakdown(err: np.ndarray, log: fitting.WheelLog) -> dict:
    s = np.asarray(log.slip)
    beta = np.rad2deg(np.abs(np.asarray(log.slip_angle)))
    out = {"all": _rms(err), "rows": int(err.size), "failed": int(np.isnan(err).sum())}
    for a in ANGLES_DEG:
        m = np.abs(beta - a) < 5
        out[f"{a} deg"] = _rms(err[m])
        for sign, sel in (("driving", s >= -0.01), ("braking", s < -0.01)):
            if np.any(m & sel):
                out[f"{a} deg {sign}"] = _rms(err[m & sel])
    for sign, sel in (("driving", s >= -0.01), ("braking", s < -0.01)):
        if np.any(sel):
            out[sign] = _rms(err[sel])
    return out


def run_case(label: str, log: fitting.WheelLog, free=None, initial=None, **options) -> dict:
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fitting.IdentifiabilityWarning)
        res = fitting.fit_soil(log, initial=initial, free=free, fixed=FIXED, **options)
    err = _errors(res.soil, log)
    out = tj.wheel_forces(res.soil, log.wheel, log.load, log.slip, log.slip_angle, throw=False)
    row = dict(
        case=label,
        free=list(res.names),
        options={k: v for k, v in options.items()},
        converged=bool(res.converged),
        seconds=round(time.perf_counter() - t0, 1),
        soil={k: float(v) for k, v in res.soil.as_dict().items()},
        rms=_breakdown(err, log),
        sinkage_mm=[round(float(h) * 1e3, 2) for h in np.asarray(out.sinkage)],
    )
    row["iterations"] = int(res.iterations)
    row["final_costs"] = [float(c) for c in np.asarray(res.final_costs)]
    r = row["rms"]
    sink = np.asarray(row["sinkage_mm"])
    print(
        f"{label}: RMS {r['all']:.1f} % of load over {r['rows']} rows "
        f"({'converged' if row['converged'] else 'NOT converged'} in {res.iterations} "
        f"iterations, {row['seconds']} s; sinkage {sink.min():.2f}-{sink.max():.2f} mm); "
        + ", ".join(f"{k} {v:.1f} %" for k, v in r.items() if k not in ("all", "rows", "failed")),
        flush=True,
    )
    print(
        "   free:",
        ", ".join(res.names),
        "->",
        ", ".join(f"{k}={row['soil'][k]:.4g}" for k in res.names if k in row["soil"]),
        flush=True,
    )
    return row


def run_joint(label: str, logs, free) -> dict:
    """One soil fitted to several logs jointly (rows equal); RMS per log."""
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fitting.IdentifiabilityWarning)
        res = fitting.fit_soil(logs, free=free, fixed=FIXED, rel_floor=EQUAL_ROWS)
    per_log = [_breakdown(_errors(res.soil, lg), lg) for lg in logs]
    row = dict(
        case=label,
        free=list(res.names),
        converged=bool(res.converged),
        seconds=round(time.perf_counter() - t0, 1),
        soil={k: float(v) for k, v in res.soil.as_dict().items()},
        rms_per_log=per_log,
    )
    print(
        f"{label}: RMS {per_log[0]['all']:.1f} % (first log), {per_log[1]['all']:.1f} % "
        f"(second); {'converged' if row['converged'] else 'NOT converged'}, "
        f"{row['seconds']} s\n   ->",
        ", ".join(f"{k}={row['soil'][k]:.4g}" for k in res.names if k in row["soil"]),
        flush=True,
    )
    return row


def _held_out_high_slip(grouser: fitting.WheelLog, slip_max: float = 0.85) -> dict:
    """The grouser fit of the extensions without the s = 0.9 rows, and its prediction of them.

    Measured drawbar pull of the grouser wheel rises by 0.08-0.10 W from s = 0.8
    to 0.9 at every slip angle (the smooth wheel: 0.01-0.03 W), a shape the
    Janosi law, concave in s, does not follow.
    """
    free = fitting.default_free(grouser.slip, [0.005]) + ("n1", "front_bulldozing")
    row = run_case(
        f"grouser wheel, driving, s <= {slip_max}, grouser model + front bulldozing + n1, "
        "rows equal",
        fitting.select(grouser, slip_max=slip_max),
        free=free,
        rel_floor=EQUAL_ROWS,
    )
    held = fitting.select(grouser, slip_min=slip_max)
    row["held_out_rms"] = _breakdown(_errors(tj.Soil(**row["soil"]), held), held)
    print(
        f"   predicting the {held.slip.size} held-out rows (s > {slip_max}): "
        f"RMS {row['held_out_rms']['all']:.1f} % of load",
        flush=True,
    )
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="write every case (fitted soil, RMS breakdown) here")
    p.add_argument(
        "--braking-probe",
        action="store_true",
        help="only the upper-bound probe: braking rows alone, every shear, "
        "stress-shape and extension field free, from a deep-sinkage start",
    )
    p.add_argument(
        "--part",
        choices=("all", "grouser", "smooth"),
        default="all",
        help="only the grouser-wheel or the smooth-wheel cases (two processes in parallel)",
    )
    p.add_argument(
        "--scan-starts",
        type=int,
        default=4,
        help="starts of each fit of the start scan (FitOptions.starts; default 4)",
    )
    args = p.parse_args(argv)
    rows = []
    if args.braking_probe:
        brake = _log("smooth", -1.0)
        brake = fitting.select(brake, slip_max=-0.01)
        start = tj.soils.get("ishigami2006-regolith").replace(
            n1=0.3, lam=0.3, kphi=1.4e6, kx0=0.01, skid_transition=0.5
        )
        row = run_case(
            "smooth wheel, braking rows only, 12 fields free (probe)",
            brake,
            free=(
                "c",
                "phi",
                "kphi",
                "kx0",
                "kx1",
                "ky0",
                "ky1",
                "n1",
                "a0",
                "a1",
                "lam",
                "skid_transition",
            ),
            initial=start,
        )
        out = tj.wheel_forces(
            tj.Soil(**row["soil"]),
            brake.wheel,
            brake.load,
            brake.slip,
            brake.slip_angle,
            throw=False,
        )
        ratio = np.asarray(out.drawbar_pull) / np.asarray(brake.load)
        meas = np.asarray(brake.drawbar_pull) / np.asarray(brake.load)
        s = np.round(np.asarray(brake.slip), 1)
        for v in sorted(set(s)):
            m = s == v
            print(
                f"   s = {v:+.1f}: measured DP/W {meas[m].mean():+.2f}, model "
                f"{ratio[m].mean():+.2f}, sinkage {np.asarray(out.sinkage)[m].mean() * 1e3:.1f} mm"
            )
        return 0
    if args.part in ("all", "grouser"):
        # 1. Grouser wheel, driving, beta <= 30 deg.
        rows.append(
            run_case(
                "grouser wheel, driving, fitted as smooth", _log("grouser", -0.01, smooth=True)
            )
        )
        grouser = _log("grouser", -0.01)
        rows.append(run_case("grouser wheel, driving, grouser model (lam_s free)", grouser))
        rows.append(
            run_case(
                "grouser wheel, driving, grouser model + front bulldozing + n1, rows equal",
                grouser,
                free=fitting.default_free(grouser.slip, [0.005]) + ("n1", "front_bulldozing"),
                rel_floor=EQUAL_ROWS,
            )
        )
        # The same extensions without grousers: the grouser model's own share.
        rows.append(
            run_case(
                "grouser wheel, driving, fitted as smooth + front bulldozing + n1, rows equal",
                _log("grouser", -0.01, smooth=True),
                free=fitting.DEFAULT_FREE + ("n1", "front_bulldozing"),
                rel_floor=EQUAL_ROWS,
            )
        )
        # 1b. One soil under both wheels (the same sand bin): only there does the
        # soil not absorb what the grousers do.
        for grousers in (False, True):
            rows.append(
                run_joint(
                    "grouser and smooth wheels, driving, one soil, "
                    + ("grouser model" if grousers else "grouser wheel as smooth")
                    + " + front bulldozing + n1, rows equal",
                    [_log("grouser", -0.01, smooth=not grousers), _log("smooth", -0.01)],
                    free=fitting.DEFAULT_FREE
                    + (("lam_s",) if grousers else ())
                    + ("n1", "front_bulldozing"),
                )
            )
        # 1c. What the 4 % target asks of the model: the s = 0.9 rows held out.
        rows.append(_held_out_high_slip(grouser))
    if args.part in ("all", "smooth"):
        # 2. Smooth wheel, all slips -1..0.9, beta <= 30 deg, fitted to all rows.
        smooth = _log("smooth", -1.0)
        rows.append(
            run_case("smooth wheel, all slips, paper model", smooth, free=fitting.DEFAULT_FREE)
        )
        rows.append(
            run_case(
                "smooth wheel, all slips, Wong-Reece skid reversal (skid_transition free)",
                smooth,
                free=fitting.DEFAULT_FREE + ("skid_transition",),
            )
        )
        rows.append(
            run_case("smooth wheel, all slips, skid-sinkage + front bulldozing (default)", smooth)
        )
        rows.append(
            run_case(
                "smooth wheel, all slips, skid-sinkage + front bulldozing, rows equal",
                smooth,
                rel_floor=EQUAL_ROWS,
            )
        )
        rows.append(
            run_case(
                "smooth wheel, all slips, skid-sinkage + front bulldozing, rows equal, "
                "4 starts (the default before session 6)",
                smooth,
                rel_floor=EQUAL_ROWS,
                starts=4,
                design="sign",
                screen_iter=6,
            )
        )
        rows.append(
            run_case(
                "smooth wheel, all slips, skid-sinkage + front bulldozing, rows equal, "
                "previous scheme (4 starts, polish=1, max_iter=100, front_bulldozing unbounded)",
                smooth,
                rel_floor=EQUAL_ROWS,
                starts=4,
                design="sign",
                screen_iter=6,
                polish=1,
                max_iter=100,
                bounds={},
            )
        )
        rows.append(
            run_case(
                "smooth wheel, all slips, skid-sinkage + front bulldozing, rows equal, "
                "front_bulldozing unbounded",
                smooth,
                rel_floor=EQUAL_ROWS,
                bounds={},
            )
        )
        rows.append(
            run_case(
                "smooth wheel, all slips, skid-sinkage + front bulldozing, rows equal, "
                "from BRAKING_START",
                smooth,
                initial=BRAKING_START,
                rel_floor=EQUAL_ROWS,
            )
        )
        scan = []
        for n1s, fb in START_SCAN:
            start = BRAKING_START.replace(n1_skid=n1s, front_bulldozing=fb)
            case = run_case(
                f"   start n1_skid={n1s}, front_bulldozing={fb}",
                smooth,
                initial=start,
                rel_floor=EQUAL_ROWS,
                starts=args.scan_starts,
                design="sign",
                screen_iter=6,
            )
            scan.append(case["rms"]["all"])
        rows.append(dict(case="start scan (rows equal)", starts=START_SCAN, rms_all=scan))
        print(
            f"start scan over {len(scan)} starts: RMS min {min(scan):.1f} %, median "
            f"{float(np.median(scan)):.1f} %, max {max(scan):.1f} %"
        )
        # 3. Driving-only fit (the docs' worked example) predicting the braking rows.
        drive = _log("smooth", -0.01)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fitting.IdentifiabilityWarning)
            res = fitting.fit_soil(drive, free=fitting.DEFAULT_FREE, fixed=FIXED)
        brake = fitting.select(smooth, slip_max=-0.01)
        err = _errors(res.soil, brake)
        rows.append(
            dict(
                case="smooth wheel, driving-only fit, predicting braking rows",
                rms=_breakdown(err, brake),
            )
        )
        print(f"driving-only fit predicting the braking rows: RMS {_rms(err):.1f} % of load")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
