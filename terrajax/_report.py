"""`terrajax report`: from single-wheel data to slope limits, explained.

The application layer's main job. It is the one module (with the CLI) that
uses both `terrajax` and `fitting`: load and validate the logs, fit the soil
with error bars, sweep the fitted model against the data (paper Fig. 5),
compute the slope limits climbing and crossing for the paper's rover
configurations on Earth and the Moon (Table 2 and Fig. 11 analogues, paper
values beside), the traversability map, the sensitivity of each climbing
limit to every fitted soil parameter (exact gradients through the implicit
solves) and the slope-limit uncertainty propagated from the fit covariance.

Everything is written to a temporary folder beside `out_dir` and moved in
only when the whole pipeline succeeded, so a failure leaves nothing
half-finished in `out_dir`.
"""

from __future__ import annotations

import base64
import concurrent.futures as cf
import html
import json
import math
import multiprocessing
import shutil
import tempfile
import time
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["run_report", "DEFAULT_LOG", "PAPER_TABLE2", "PAPER_TRAVERSE"]

#: The shipped synthetic log (paper soil and wheel, 2 % noise), by resource name.
DEFAULT_LOG = "ishigami2006_synthetic.csv"

#: Paper Table 2 (slope climbing, deg, binding criterion).
PAPER_TABLE2 = {("A", "A"): (14.0, "mobility"), ("A", "B"): (19.0, "mobility"),
                ("B", "A"): (21.0, "trafficability"), ("B", "B"): (21.0, "trafficability")}
#: Paper §5.3 / Fig. 11: traversing with Motor-B fails at 15 deg for every steering.
PAPER_TRAVERSE = {"none": 15.0, "front 15°": 15.0, "all 15°": 15.0}

STEERING = {"none": (0.0, 0.0, 0.0, 0.0), "front 15°": (15.0, 15.0, 0.0, 0.0),
            "all 15°": (15.0, 15.0, 15.0, 15.0)}


class ReportError(ValueError):
    """Bad input anywhere in the pipeline (one clear message)."""


def default_log_path() -> Path:
    """Path of the synthetic log shipped inside the package."""
    return Path(str(resources.files("terrajax") / "data" / DEFAULT_LOG))


def _deg(x) -> float:
    return float(np.degrees(float(x)))


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


class _Progress:
    def __init__(self, out: Callable[[str], None], steps: int):
        self.out, self.steps, self.k, self.t0 = out, steps, 0, time.perf_counter()

    def __call__(self, message: str) -> None:
        self.k += 1
        self.out(f"[{self.k}/{self.steps} {time.perf_counter() - self.t0:6.1f}s] {message}")


def _load_logs(paths, progress):
    import fitting

    if not paths:
        paths = [default_log_path()]
    logs = []
    for p in paths:
        try:
            logs.append(fitting.load_log(p))
        except fitting.LogError as err:
            raise ReportError(str(err)) from None
        except FileNotFoundError:
            raise ReportError(f"{p}: no such log file") from None
    progress(f"loaded {len(logs)} log(s): " + ", ".join(
        f"{lg.name or Path(str(lg.source)).stem} ({lg.n_rows} rows)" for lg in logs))
    return logs


def _fit(logs, initial, progress):
    import fitting

    result = fitting.fit_soil(logs if len(logs) > 1 else logs[0], initial=initial)
    progress(f"fitted soil: {result.message}; chi2/dof = {result.reduced_chi2:.3g}")
    if result.failed_rows:
        raise ReportError(f"the fitted model failed to solve {result.failed_rows} log rows "
                          "(load beyond what the wheel carries?)")
    return result


def _climbing_limits(soil, gravity_name, gravity):
    import terrajax as tj

    rows = []
    for motor in "AB":
        for config in "AB":
            rover = tj.rovers.ishigami2006(motor, config, gravity=gravity)
            res = tj.max_slope(soil, rover, 0.0)
            paper = PAPER_TABLE2[(motor, config)] if gravity_name == "earth" else (None, None)
            rows.append(dict(
                gravity=gravity_name, motor=motor, config=config,
                slope_deg=_deg(res.slope), limit=str(res.limit),
                mobility_deg=_deg(res.mobility_slope),
                trafficability_deg=_deg(res.trafficability_slope),
                tipover_deg=_deg(res.tipover_slope),
                slip=float(np.max(np.asarray(res.operating_point.slip))),
                loads_n=np.asarray(res.operating_point.loads).round(3).tolist(),
                torques_nm=np.asarray(res.operating_point.torques).round(4).tolist(),
                paper_deg=paper[0], paper_limit=paper[1]))
    return rows


def _crossing_limits(soil, gravity_name, gravity):
    import terrajax as tj

    rows = []
    for label, steer_deg in STEERING.items():
        rover = tj.rovers.ishigami2006("B", "A", gravity=gravity,
                                       steering=jnp.radians(jnp.array(steer_deg)))
        res = tj.max_slope(soil, rover, math.pi / 2)
        rows.append(dict(gravity=gravity_name, steering=label, slope_deg=_deg(res.slope),
                         limit=str(res.limit),
                         paper_deg=PAPER_TRAVERSE[label] if gravity_name == "earth" else None))
    return rows


def _sensitivities(fit, soil):
    """d(climbing limit)/d(fitted parameter) and the propagated standard error."""
    import terrajax as tj

    names = list(fit.names) if fit is not None else []
    fields = [("kphi" if n == "kphi_eff" else n) for n in names]
    rows = []
    for motor in "AB":
        for config in "AB":
            rover = tj.rovers.ishigami2006(motor, config)

            if not fields:
                rows.append(dict(motor=motor, config=config, gradient={}, stderr_deg=None))
                continue
            full = _slope_grad(soil, rover)
            grad = np.array([float(getattr(full, f)) for f in fields])
            cov = np.asarray(fit.covariance)
            finite = np.isfinite(np.diag(cov))
            var = float(grad[finite] @ cov[np.ix_(finite, finite)] @ grad[finite])
            rows.append(dict(
                motor=motor, config=config,
                gradient_deg_per_unit={n: float(np.degrees(g)) for n, g in zip(names, grad)},
                # Change of the limit for a one-standard-error change of each parameter.
                deg_per_stderr={n: _finite(np.degrees(g) * fit.stderr[n])
                                for n, g in zip(names, grad)},
                stderr_deg=float(np.degrees(math.sqrt(max(var, 0.0))))))
    return rows


def _canonical(soil):
    """Every field a strongly typed float64 array, so that compiled functions
    warmed up on one soil are reused (cache hits) for another."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), soil)


def _slope_of(soil, rover):
    import terrajax as tj

    return tj.max_slope(soil, rover, 0.0).slope


# Gradient with respect to every soil field at once (reverse mode costs the
# same for 1 or 13 of them), compiled once for all rover configurations.
_slope_grad = jax.jit(jax.grad(_slope_of))


SLOPES_DEG = np.arange(0.0, 40.5, 1.0)
HEADINGS_DEG = np.arange(0.0, 361.0, 10.0)


def _img_tag(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}" style="max-width:100%">'


def _markdown(results: dict[str, Any]) -> str:
    lines = ["# terrajax slope-traversability report", ""]
    lines += [f"Generated {results['generated']} by terrajax {results['version']} "
              f"(jax {results['jax_version']}, {results['device']}). "
              "Model: Ishigami et al. (2006) wheel-soil contact, SPEC.md.", ""]
    lines += ["## Data", ""]
    for lg in results["logs"]:
        lines.append(f"- `{lg['source']}`: {lg['name']} — {lg['rows']} rows, wheel r = "
                     f"{lg['radius_m']} m, b = {lg['width_m']} m"
                     + (" **(synthetic data)**" if lg["synthetic"] else ""))
    lines.append("")
    fit = results.get("fit")
    if fit:
        lines += ["## Fitted soil", "", f"{fit['message']}; χ²/dof = {fit['reduced_chi2']:.3g}, "
                  f"{fit['n_rows']} rows.", "", "| parameter | value | std. error | unit |",
                  "|---|---|---|---|"]
        for n in fit["names"]:
            lines.append(f"| {n} | {fit['values'][n]:.5g} | {fit['stderr'][n] if fit['stderr'][n] is None else format(fit['stderr'][n], '.3g')} | {fit['units'][n]} |")
        for note in fit.get("identifiability", []):
            lines.append(f"\n> {note}")
        if results.get("truth"):
            lines += ["", "Soil that generated the synthetic log, for comparison: "
                      + ", ".join(f"{k} = {v:.5g}" for k, v in results["truth"].items()), ""]
        lines += ["", "Fit error per slip angle (RMS, % of load):", "",
                  "| slip angle | rows | drawbar pull | side force |", "|---|---|---|---|"]
        for a in fit["per_angle"]:
            side = ("–" if a["rms_side_force_pct"] is None
                    else f"{a['rms_side_force_pct']:.2f} %")
            lines.append(f"| {a['slip_angle_deg']:.0f}° | {a['n']} | "
                         f"{a['rms_drawbar_pull_pct']:.2f} % | {side} |")
        lines.append("")
    else:
        lines += ["## Soil", "", "Given, not fitted: " + ", ".join(
            f"{k} = {v:.5g}" for k, v in results["soil"].items()), ""]
    lines += ["![Fig. 5 analogue](fig5.png)", "", "## Slope climbing (Table 2 analogue)", "",
              "| gravity | motor | config | model max slope | binding | mobility | "
              "trafficability | tip-over | paper |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results["climbing"]:
        paper = f"{r['paper_deg']:.0f}° ({r['paper_limit']})" if r["paper_deg"] else "–"
        lines.append(f"| {r['gravity']} | {r['motor']} | {r['config']} | {r['slope_deg']:.1f}° | "
                     f"{r['limit']} | {r['mobility_deg']:.1f}° | {r['trafficability_deg']:.1f}° | "
                     f"{r['tipover_deg']:.1f}° | {paper} |")
    lines += ["", "## Slope traversing, Motor-B (Fig. 11 analogue)", "",
              "| gravity | steering | model max slope | binding | paper |", "|---|---|---|---|---|"]
    for r in results["crossing"]:
        paper = f"{r['paper_deg']:.0f}°" if r["paper_deg"] else "–"
        lines.append(f"| {r['gravity']} | {r['steering']} | {r['slope_deg']:.1f}° | "
                     f"{r['limit']} | {paper} |")
    if results.get("sensitivity") and results["sensitivity"][0].get("deg_per_stderr"):
        names = list(results["sensitivity"][0]["deg_per_stderr"])
        lines += ["", "## Sensitivity of the climbing limit (Earth)", "",
                  "Change of the maximum slope (deg) for a one-standard-error change of each "
                  "fitted parameter (exact gradients), and the limit's standard error "
                  "propagated from the fit covariance (linearised).", "",
                  "| motor | config | " + " | ".join(names) + " | σ(max slope) |",
                  "|---|---|" + "---|" * (len(names) + 1)]
        for r in results["sensitivity"]:
            cells = " | ".join("–" if r["deg_per_stderr"][n] is None
                               else f"{r['deg_per_stderr'][n]:+.3f}" for n in names)
            lines.append(f"| {r['motor']} | {r['config']} | {cells} | ±{r['stderr_deg']:.2f}° |")
    lines += ["", "## Traversability map (Motor-B, Config-A, Earth)", "",
              "![traversability map](map.png)", "", "## Reading this report", "",
              results["notes"], ""]
    return "\n".join(lines)


def _html(markdown_text: str, folder: Path) -> str:
    """A small self-contained HTML rendering (tables, headings, images inlined)."""
    out, table = [], []

    def flush_table():
        if table:
            rows = [r for r in table if not set(r.replace("|", "").strip()) <= set("-")]
            cells = [[html.escape(c.strip()) for c in r.strip().strip("|").split("|")] for r in rows]
            out.append("<table><tr>" + "".join(f"<th>{c}</th>" for c in cells[0]) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>"
                                 for row in cells[1:]) + "</table>")
            table.clear()

    for line in markdown_text.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush_table()
        if line.startswith("# "):
            out.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.startswith("## "):
            out.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("!["):
            alt, src = line[2:].split("](")
            out.append(_img_tag(folder / src.rstrip(")"), alt))
        elif line.startswith("> "):
            out.append(f"<blockquote>{html.escape(line[2:])}</blockquote>")
        elif line.startswith("- "):
            out.append(f"<li>{html.escape(line[2:])}</li>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush_table()
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
             "padding:3px 8px;text-align:right}blockquote{color:#a40}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>terrajax report</title>"
            f"<style>{style}</style></head><body>{''.join(out)}</body></html>\n")


NOTES = (
    "Limits follow the paper's §4: mobility (a wheel's resistance torque reaches its motor's "
    "limit), trafficability (no steady slip ≤ 1 balances the slope-parallel weight), tip-over "
    "(a wheel load reaches zero). The rover geometry not given in the paper (wheelbase, track, "
    "centre-of-mass height, Config-B shift) is assumed in `terrajax.rovers`. The model with the "
    "Table 1 soil is not expected to reproduce the paper's angles; the mechanism is what to read "
    "here: Motor-A mobility-limited with the forward shift raising it, Motor-B "
    "trafficability-limited and insensitive to the shift. The uncertainty is the linearised "
    "propagation of the fit covariance, not a bound. On the Moon the same rover weighs 1/6: "
    "the traction load and the wheel loads scale together, but the soil's cohesion does not, "
    "so limits move.")


def run_report(logs=None, soil=None, rover=None, out_dir="report",
               progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the whole pipeline and write report.md, report.html, PNGs and results.json.

    Args:
        logs: Log CSV paths (default: the shipped synthetic log).
        soil: Soil preset name or TOML; with logs it is the fit's initial
            guess, without logs it replaces the fit.
        rover: Rover TOML or preset name for the map (default: the paper's
            Motor-B, Config-A).
        out_dir: Output folder (created; files replaced only on success).
        progress: Callable receiving one line per step.

    Returns:
        The results dictionary written to results.json.

    Raises:
        ReportError: bad input anywhere (nothing is written to `out_dir`).
    """
    import terrajax as tj
    from terrajax import _plots
    from terrajax._io import load_soil

    step = _Progress(progress, 7)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ReportError(f"--out {out_dir} exists and is not a folder")
    given_soil = load_soil(soil) if soil is not None else None
    if rover is not None:
        _load_rover(rover)  # validate now: nothing may fail half-way
    use_default = not logs and given_soil is None
    log_list = _load_logs(logs, step) if (logs or use_default) else []
    if not log_list:
        step("no logs: using the given soil as is")

    with jax.enable_x64(True):
        fit = _fit(log_list, given_soil, step) if log_list else None
        if fit is None:
            step("no fit")
        fitted = _canonical(fit.soil if fit is not None else given_soil)

        tmp = Path(tempfile.mkdtemp(prefix=".report-", dir=out_dir.parent if str(out_dir.parent)
                                    else "."))
        try:
            ref_log = log_list[0] if log_list else None
            wheel = (tj.Wheel(radius=ref_log.radius, width=ref_log.width) if ref_log is not None
                     else tj.Wheel(radius=0.09, width=0.11))
            load = float(np.median(np.asarray(ref_log.load)[np.asarray(ref_log.mask)])
                         ) if ref_log is not None else 64.7
            sweep = tj.sweep(fitted, wheel, load=np.array([load]), slip=np.linspace(0, 0.8, 41),
                             slip_angle=np.radians(np.arange(0, 31, 5)))
            data = None
            if fit is not None:
                d = fit.data
                # Only the rows at the plotted load (the lines are for one load).
                near = np.abs(np.asarray(d["load"]) / load - 1.0) < 0.05
                data = {k: np.asarray(d[k])[near]
                        for k in ("slip", "slip_angle", "drawbar_pull", "side_force")}
            _plots.fig5(sweep, tmp / "fig5.png", data=data,
                        title=f"fitted model (lines) and the log's rows (markers) at W = {load:.1f} N")
            step("swept the fitted model (fig5.png)")

            ctx = multiprocessing.get_context("spawn")  # never fork a process running XLA
            with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
                map_job = pool.submit(_map_job, {k: float(v) for k, v in fitted.as_dict().items()},
                                      rover, str(tmp / "map.png"))
                climbing, crossing = [], []
                for name, g in (("earth", tj.EARTH), ("moon", tj.MOON)):
                    climbing += _climbing_limits(fitted, name, g)
                    crossing += _crossing_limits(fitted, name, g)
                step("slope limits climbing and crossing, Earth and Moon")
                tmap = map_job.result()
            step("traversability map (map.png)")

            sensitivity = _sensitivities(fit, fitted) if fit is not None else []
            step("sensitivities and propagated uncertainty")

            results = _assemble(fit, fitted, log_list, climbing, crossing, sensitivity, tmap)
            (tmp / "results.json").write_text(json.dumps(results, indent=2, allow_nan=False))
            md = _markdown(results)
            (tmp / "report.md").write_text(md)
            (tmp / "report.html").write_text(_html(md, tmp))
            out_dir.mkdir(parents=True, exist_ok=True)
            for f in tmp.iterdir():
                shutil.move(str(f), out_dir / f.name)
            step(f"wrote {out_dir}/report.html, report.md, results.json, fig5.png, map.png")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return results


def _map_job(soil_fields: dict, rover_spec, png_path: str):
    """The traversability map and its PNG, in a separate process.

    The map's solver compiles for ~30 s while the main process compiles the
    limit solvers: XLA compiles on one core, so two processes use both.
    """
    import terrajax as tj
    from terrajax import _plots

    with jax.enable_x64(True):
        soil = _canonical(tj.Soil(**soil_fields))
        rover = _load_rover(rover_spec) if rover_spec is not None else tj.rovers.ishigami2006("B", "A")
        tmap = tj.traversability_map(soil, rover, np.radians(SLOPES_DEG), np.radians(HEADINGS_DEG))
        _plots.traversability_map(tmap, png_path, title="binding criterion per slope × heading")
        return tj.TraversabilityMap(*(np.asarray(x) for x in tmap))


def _load_rover(spec):
    import terrajax as tj

    if str(spec) in tj.rovers.names():
        return tj.rovers.get(str(spec))
    from terrajax._rover_io import load_rover

    return load_rover(spec)


def _assemble(fit, soil, logs, climbing, crossing, sensitivity, tmap) -> dict[str, Any]:
    import terrajax as tj

    logs_info = [dict(source=str(lg.source), name=lg.name, rows=int(lg.n_rows),
                      radius_m=float(lg.radius), width_m=float(lg.width),
                      synthetic="SYNTHETIC" in (lg.name or "").upper()) for lg in logs]
    truth = None
    if any(i["synthetic"] and Path(i["source"]).name == DEFAULT_LOG for i in logs_info):
        truth = {k: float(v) for k, v in tj.soils.get("ishigami2006-regolith").as_dict().items()}
    fit_dict = None
    if fit is not None:
        fit_dict = dict(
            message=fit.message, converged=bool(fit.converged), iterations=int(fit.iterations),
            reduced_chi2=float(fit.reduced_chi2), n_rows=int(fit.n_rows), names=list(fit.names),
            values={k: float(v) for k, v in fit.values.items()},
            stderr={k: _finite(v) for k, v in fit.stderr.items()},
            units=dict(fit.units), identifiability=list(fit.identifiability),
            correlation=np.asarray(fit.correlation).round(6).tolist(),
            per_angle=[dict(slip_angle_deg=float(a.slip_angle_deg), n=int(a.n),
                            rms_drawbar_pull_pct=float(a.rmse_drawbar_pull_pct),
                            rms_side_force_pct=_finite(a.rmse_side_force_pct))
                       for a in fit.per_angle])
    return dict(
        generated=time.strftime("%Y-%m-%d %H:%M:%S %Z"), version=tj.__version__,
        jax_version=jax.__version__, device=str(jax.devices()[0].device_kind),
        logs=logs_info, truth=truth, fit=fit_dict,
        soil={k: float(v) for k, v in soil.as_dict().items()},
        climbing=climbing, crossing=crossing, sensitivity=sensitivity,
        map=dict(slopes_deg=np.degrees(tmap.slopes).round(6).tolist(),
                 headings_deg=np.degrees(tmap.headings).round(6).tolist(),
                 limit_code=np.asarray(tmap.limit_code).tolist(), limits=list(tj.LIMITS),
                 max_slope_per_heading_deg=[_finite(v) for v in
                                            np.degrees(tmap.max_slope_per_heading())]),
        notes=NOTES)
