"""`terrajax report`, render half: results dictionary -> PNGs, results.json, Markdown, HTML.

Pure output: every number comes from the dictionary that
`terrajax_app._report.compute_report` returns, so the files can be re-rendered
from a results.json without recomputing anything.
"""

from __future__ import annotations

import base64
import math
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ._cli_common import json_safe, write_json

__all__ = ["FIGURES", "render", "render_figures"]


def render(results: dict[str, Any], folder: Path, *, written=()) -> dict[str, Any]:
    """Write fig5.png, map.png (and, with `results["figures"]`, fig6.png, fig8.png and
    fig11.png), results.json, report.md and report.html into `folder`.

    Args:
        results: From `compute_report` (NumPy arrays allowed).
        folder: An existing (staging) folder.
        written: Figures (`FIGURES` names) already written there from these
            results (`render_figures`), not drawn again.

    Returns:
        The results as written to results.json (plain, strict-JSON values).
    """
    folder = Path(folder)
    render_figures(results, folder, [name for name in FIGURES if name not in written])
    plain = json_safe(results)
    write_json(folder / "results.json", plain)
    md = _markdown(plain)
    (folder / "report.md").write_text(md)
    (folder / "report.html").write_text(_html(md, folder))
    return plain


#: The report's figures, in the order `render` draws them.
FIGURES = ("fig5", "map", "fig6", "fig8", "fig11")


def render_figures(results: dict[str, Any], folder: Path, names=FIGURES) -> list[str]:
    """Write the figures `names` (of `FIGURES`) whose data `results` holds.

    fig5 needs `results["sweep"]`, map `results["map"]`, fig6, fig8 and fig11
    `results["figures"]`; a figure without its data is skipped.

    Returns:
        The names written.
    """
    from . import _plots

    folder = Path(folder)
    done = []
    for name in names:
        if name == "fig5" and results.get("sweep") is not None:
            _fig5(_plots, results["sweep"], folder)
        elif name == "map" and results.get("map") is not None:
            m = results["map"]
            max_slope = [
                math.nan if v is None else v for v in json_safe(m["max_slope_per_heading_deg"])
            ]
            _plots.map_figure(
                m["limit_code"],
                m["slopes_deg"],
                m["headings_deg"],
                max_slope,
                folder / "map.png",
                title=f"binding criterion per slope × heading ({m.get('rover', '')})",
                limits=m["limits"],
            )
        elif name in ("fig6", "fig8", "fig11") and results.get("figures"):
            _curve_figure(_plots, name, json_safe(results["figures"]), folder)
        else:
            continue
        done.append(name)
    return done


def _fig5(plots, sw, folder: Path) -> None:
    # fig5 draws a `terrajax.Sweep`; rebuild its fields from the stored arrays.
    sweep = SimpleNamespace(
        coords={
            "slip": np.asarray(sw["slip"], float),
            "slip_angle": np.radians(np.asarray(sw["slip_angle_deg"], float)),
        },
        drawbar_pull=np.asarray(sw["drawbar_pull_n"], float)[None],
        side_force=np.asarray(sw["side_force_n"], float)[None],
        torque=np.asarray(sw["torque_nm"], float)[None],
    )
    rows = (
        None if sw.get("rows") is None else {k: np.asarray(v, float) for k, v in sw["rows"].items()}
    )
    plots.fig5(
        sweep,
        folder / "fig5.png",
        data=rows,
        title=f"fitted model (lines) and the log's rows (markers) at W = {sw['load_n']:.1f} N",
    )


def _curve_figure(plots, name: str, figures: dict[str, Any], folder: Path) -> None:
    if name == "fig6":
        plots.fig6_torques(
            figures["torque"],
            folder / "fig6.png",
            title="resistance torque of each wheel climbing (Figs. 6/7 analogue)",
        )
    elif name == "fig8":
        tr = figures["traction"]
        plots.fig8_traction(
            tr["climbing"],
            tr["crossing"],
            folder / "fig8.png",
            title="traction load and traction (Fig. 8 analogue), Motor-B, Config-A",
        )
    else:
        plots.fig11_drift(
            figures["drift"],
            folder / "fig11.png",
            title="steady body slip angle crossing, Motor-B (Fig. 11 analogue)",
        )


def _n(value, spec: str, suffix: str = "") -> str:
    """`value` formatted, or a dash where results.json holds null (not finite)."""
    return "–" if value is None else f"{format(value, spec)}{suffix}"


def _fit_lines(results: dict[str, Any]) -> list[str]:
    fit = results["fit"]
    lines = [
        "## Fitted soil",
        "",
        f"{fit['message']}; χ²/dof = {_n(fit['reduced_chi2'], '.3g')}, {fit['n_rows']} rows.",
        "",
    ]
    for problem in results.get("fit_problems") or []:
        lines += [f"> **Fit rejected, reported on by request (--force):** {problem}", ""]
    lines += ["| parameter | value | std. error | unit |", "|---|---|---|---|"]
    for n in fit["names"]:
        lines.append(
            f"| {n} | {_n(fit['values'][n], '.5g')} | {_n(fit['stderr'][n], '.3g')} "
            f"| {fit['units'][n]} |"
        )
    for note in fit.get("identifiability", []):
        lines.append(f"\n> {note}")
    if results.get("truth"):
        lines += [
            "",
            "Soil that generated the synthetic log, for comparison: "
            + ", ".join(f"{k} = {v:.5g}" for k, v in results["truth"].items()),
            "",
        ]
    lines += [
        "",
        "Fit error per slip angle (RMS, % of load):",
        "",
        "| slip angle | rows | drawbar pull | side force |",
        "|---|---|---|---|",
    ]
    for a in fit["per_angle"]:
        lines.append(
            f"| {_n(a['slip_angle_deg'], '.0f', '°')} | {a['n']} | "
            f"{_n(a['rms_drawbar_pull_pct'], '.2f', ' %')} | "
            f"{_n(a['rms_side_force_pct'], '.2f', ' %')} |"
        )
    return lines + [""]


def _limit_lines(results: dict[str, Any]) -> list[str]:
    lines = [
        "## Slope climbing (Table 2 analogue)",
        "",
        "| gravity | motor | config | model max slope | binding | mobility | "
        "trafficability | tip-over | soil failure | torque bound | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    beyond = []
    for r in results["climbing"]:
        paper = f"{r['paper_deg']:.0f}° ({r['paper_limit']})" if r["paper_deg"] else "–"
        bound = r.get("torque_bound_deg")
        lines.append(
            f"| {r['gravity']} | {r['motor']} | {r['config']} | "
            f"{_n(r['slope_deg'], '.1f', '°')} | {r['limit']} | "
            f"{_n(r['mobility_deg'], '.1f', '°')} | "
            f"{_n(r['trafficability_deg'], '.1f', '°')} | "
            f"{_n(r['tipover_deg'], '.1f', '°')} | "
            f"{_n(r.get('soil_failure_deg'), '.1f', '°')} | "
            f"{_n(bound, '.1f', '°')} | {paper} |"
        )
        if r["paper_deg"] and bound is not None and r["paper_deg"] > bound:
            beyond.append(
                f"Motor-{r['motor']}/Config-{r['config']} {r['paper_deg']:.0f}° > {bound:.1f}°"
            )
    lines += [
        "",
        "Torque bound: asin(Σ τ_i / r_i / (m g)), the steepest slope the motors "
        "could hold even with no rolling resistance (a driven wheel's drawbar pull stays "
        "below T_R / r in this model). 90° means the motors could lift the rover.",
    ]
    if beyond:
        lines += [
            "",
            "> The paper's angle exceeds the torque bound for "
            + "; ".join(beyond)
            + ": with the stated torque, wheel radius and mass no "
            "model of this kind reaches it (the torque may be rated at another point of "
            "the drivetrain).",
        ]
    if results.get("figures"):
        lines += [
            "",
            "![Figs. 6/7 analogue: resistance torque of each wheel and steady slip "
            "climbing](fig6.png)",
        ]
    lines += [
        "",
        "## Slope traversing, Motor-B (Fig. 11 analogue)",
        "",
        "| gravity | steering | model max slope | binding | body slip angle there | "
        "yaw differential | paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results["crossing"]:
        paper = f"{r['paper_deg']:.0f}°" if r["paper_deg"] else "–"
        lines.append(
            f"| {r['gravity']} | {r['steering']} | {_n(r['slope_deg'], '.1f', '°')} | "
            f"{r['limit']} | {_n(r.get('slip_angle_deg'), '.1f', '°')} | "
            f"{_n(r.get('yaw_differential'), '.3f')} | {paper} |"
        )
    if results.get("figures"):
        lines += [
            "",
            "![Fig. 8 analogue: traction load and traction, climbing and crossing](fig8.png)",
            "",
            "![Fig. 11 analogue: steady body slip angle crossing](fig11.png)",
        ]
    sens = results.get("sensitivity")
    if sens and sens[0].get("deg_per_stderr"):
        names = list(sens[0]["deg_per_stderr"])
        lines += [
            "",
            "## Sensitivity of the climbing limit (Earth)",
            "",
            "Change of the maximum slope (deg) for a one-standard-error change of each "
            "fitted parameter (exact gradients), and the limit's standard error "
            "propagated from the fit covariance (linearised).",
            "",
            "| motor | config | " + " | ".join(names) + " | σ(max slope) |",
            "|---|---|" + "---|" * (len(names) + 1),
        ]
        for r in sens:
            cells = " | ".join(_n(r["deg_per_stderr"][n], "+.3f") for n in names)
            lines.append(
                f"| {r['motor']} | {r['config']} | {cells} | ±{_n(r['stderr_deg'], '.2f', '°')} |"
            )
    return lines


def _markdown(results: dict[str, Any]) -> str:
    lines = ["# terrajax slope-traversability report", ""]
    lines += [
        f"Generated {results['generated']} by terrajax {results['version']} "
        f"(jax {results['jax_version']}, {results['device']}). "
        "Model: Ishigami et al. (2006) wheel-soil contact, SPEC.md.",
        "",
    ]
    lines += ["## Data", ""]
    for lg in results["logs"]:
        lines.append(
            f"- `{lg['source']}`: {lg['name']} — {lg['rows']} rows, wheel r = "
            f"{lg['radius_m']} m, b = {lg['width_m']} m"
            + (" **(synthetic data)**" if lg["synthetic"] else "")
        )
    lines.append("")
    if results.get("fit"):
        lines += _fit_lines(results)
    else:
        lines += [
            "## Soil",
            "",
            "Given, not fitted: " + ", ".join(f"{k} = {v:.5g}" for k, v in results["soil"].items()),
            "",
        ]
    lines += ["![Fig. 5 analogue](fig5.png)", ""] + _limit_lines(results)
    lines += [
        "",
        f"## Traversability map ({results['map'].get('rover', '')}, Earth)",
        "",
        "![traversability map](map.png)",
        "",
        "## Reading this report",
        "",
        results["notes"],
        "",
    ]
    if results.get("timings_s"):
        lines += [
            "## Timings",
            "",
            "Wall time per step of this run (compilation included; "
            "a warm compilation cache makes a second run faster):",
            "",
            "| step | s |",
            "|---|---|",
        ]
        lines += [f"| {label} | {t:.1f} |" for label, t in results["timings_s"].items()]
        lines.append("")
        if results.get("alongside_s"):
            lines += [
                "A second thread computed these beside the sweep and the slope limits "
                "(their steps above are the wait for them; the map step also drew "
                "the figures that were ready):",
                "",
                "| computed alongside | s |",
                "|---|---|",
            ]
            lines += [f"| {label} | {t:.1f} |" for label, t in results["alongside_s"].items()]
            lines.append("")
    return "\n".join(lines)


#: `![alt](file.png)` of a figure in the report's folder (embedded in the HTML).
_FIGURE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+\.png)\)")


def _html(markdown_text: str, folder: Path) -> str:
    """report.md as one self-contained HTML page (Python-Markdown, figures embedded).

    Markdown with the "tables" extension. Raw HTML in the text (a log name,
    say) is shown as text, not interpreted. Every `![alt](file.png)` of a
    figure in `folder` is inlined as a base64 data URI.
    """
    import markdown

    # Embedded after the conversion: Markdown's link parser scans a data URI
    # character by character (about 1 s for the report's figures).
    uris = {
        name: "data:image/png;base64," + base64.b64encode((folder / name).read_bytes()).decode()
        for name in dict.fromkeys(m[2] for m in _FIGURE.finditer(markdown_text))
    }
    converter = markdown.Markdown(extensions=["tables"], output_format="html")
    # The page is generated from data: no raw HTML passes through.
    converter.preprocessors.deregister("html_block")
    converter.inlinePatterns.deregister("html")
    body = converter.convert(markdown_text)
    body = re.sub(r'src="([^"]+)"', lambda m: f'src="{uris.get(m[1], m[1])}"', body)
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:3px 8px;text-align:right}blockquote{color:#a40}img{max-width:100%}"
    )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>terrajax report</title>"
        f"<style>{style}</style></head><body>{body}</body></html>\n"
    )
