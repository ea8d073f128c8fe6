"""`terrajax report` end to end (issue 6): files, numbers, steps, and failure hygiene."""

import base64
import json
import math
from html.parser import HTMLParser

import numpy as np
import pytest

import terrajax as tj
from terrajax_app import cli


@pytest.fixture(scope="module")
def default_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "report"
    out.mkdir()  # an older run's set, with a file this run does not write
    (out / ".terrajax-output").write_text("")
    (out / "left-over.txt").write_text("from an older run")
    assert cli.main(["report", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_report_runs_in_process_step_by_step(default_report):
    out, results = default_report
    assert not (out / "left-over.txt").exists()  # the folder was replaced as a whole
    assert [p.name for p in out.parent.iterdir()] == ["report"]  # no staging left
    timings = results["timings_s"]
    assert len(timings) == 7 and all(t >= 0 for t in timings.values())  # the 7 compute steps
    assert any(label.startswith("traversability map") for label in timings)
    assert "## Timings" in (out / "report.md").read_text()


@pytest.mark.slow
def test_default_report_files(default_report):
    out, results = default_report
    for name in (
        "report.html",
        "report.md",
        "results.json",
        "fig5.png",
        "map.png",
        "fig6.png",
        "fig8.png",
        "fig11.png",
    ):
        assert (out / name).stat().st_size > 1000, name
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 5  # self-contained
    assert 'src="fig5.png"' not in page
    data = page[page.index("<h2>Data</h2>") : page.index("<h2>", page.index("<h2>Data</h2>") + 1)]
    assert "<ul>" in data and "<strong>(synthetic data)</strong>" in data
    assert "`" not in data and "**" not in data
    assert results["logs"][0]["synthetic"] is True
    assert "SYNTHETIC" in (out / "report.md").read_text().upper()


@pytest.mark.slow
def test_limits_in_report_agree_with_max_slope(default_report):
    import jax

    _, results = default_report
    soil = tj.Soil(**results["soil"])
    with jax.enable_x64(True):
        for row in results["climbing"]:
            g = tj.EARTH if row["gravity"] == "earth" else tj.MOON
            rover = tj.rovers.ishigami2006(row["motor"], row["config"], gravity=g)
            res = tj.max_slope(soil, rover, 0.0)
            assert row["slope_deg"] == pytest.approx(math.degrees(float(res.slope)), abs=1e-9)
            assert row["limit"] == res.limit
    # The paper's mechanism (Table 2): Motor-A mobility-limited, raised by the
    # forward shift; Motor-B trafficability-limited.
    earth = {(r["motor"], r["config"]): r for r in results["climbing"] if r["gravity"] == "earth"}
    assert earth["A", "A"]["limit"] == "mobility"
    assert earth["A", "B"]["slope_deg"] > earth["A", "A"]["slope_deg"]
    assert earth["B", "A"]["limit"] == "trafficability"


@pytest.mark.slow
def test_sweep_and_traction_in_report_agree_with_the_kernel(default_report):
    """The report evaluates its Fig. 5 sweep and its Fig. 8 (a) traction in one
    `wheel_forces` call with the wheel per state: the same numbers as `tj.sweep`
    on the log's wheel and `tj.wheel_forces` on the rover's (1e-10 of the load;
    the traction is rounded to 1e-4 N in the results)."""
    import jax

    _, results = default_report
    soil = tj.Soil(**results["soil"])
    log = results["logs"][0]
    sweep = results["sweep"]
    with jax.enable_x64(True):
        ref = tj.sweep(
            soil,
            tj.Wheel(radius=log["radius_m"], width=log["width_m"]),
            load=np.array([sweep["load_n"]]),
            slip=np.asarray(sweep["slip"]),
            slip_angle=np.radians(sweep["slip_angle_deg"]),
        )
        ours = np.asarray(sweep["drawbar_pull_n"], float)
        assert np.max(np.abs(ours - np.asarray(ref.drawbar_pull)[0])) <= 1e-10 * sweep["load_n"]
        rover = tj.rovers.ishigami2006("B", "A")
        climb = results["figures"]["traction"]["climbing"]
        loads = np.asarray(tj.wheel_loads(rover, np.radians(climb["slopes_deg"]), 0.0))
        pull = tj.wheel_forces(soil, rover.wheel, loads, 1.0, 0.0, throw=False)
        expected = np.where(
            np.asarray(pull.status).max(-1) == 0, np.asarray(pull.drawbar_pull).sum(-1), np.nan
        )
    np.testing.assert_allclose(np.asarray(climb["traction_n"], float), expected, atol=1e-4)


@pytest.mark.slow
def test_fitted_soil_within_error_bars_of_truth(default_report):
    _, results = default_report
    fit, truth = results["fit"], results["truth"]
    assert fit["converged"]
    for name in fit["names"]:
        true = (truth["kc"] / 0.11 + truth["kphi"]) if name == "kphi_eff" else truth[name]
        err = fit["stderr"][name]
        assert err is not None and err > 0, name
        # 3 standard errors: 9 parameters at once, each ~99.7 % if calibrated.
        assert abs(fit["values"][name] - true) <= 3 * err, (name, fit["values"][name], true, err)


@pytest.mark.slow
def test_sensitivity_and_uncertainty_present(default_report):
    _, results = default_report
    rows = results["sensitivity"]
    assert len(rows) == 4
    for r in rows:
        assert r["stderr_deg"] is not None and np.isfinite(r["stderr_deg"])
        assert set(r["gradient_deg_per_unit"]) == set(results["fit"]["names"])


def test_bad_input_stops_cleanly(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("slip,slip_angle_deg,load_n,drawbar_pull_n\n0.1,0,50,3\n1.5,0,50,3\n")
    (tmp_path / "bad.toml").write_text("radius_m = 0.09\nwidth_m = 0.11\n")
    out = tmp_path / "out"
    assert cli.main(["report", "--log", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "line 3" in err and "slip" in err
    assert not out.exists() or not any(out.iterdir())
    assert not any(p.name.startswith("out.") for p in tmp_path.iterdir())  # no staging left


def test_log_with_fewer_rows_than_parameters_stops_before_fitting(tmp_path, capsys):
    log = tmp_path / "one.csv"
    log.write_text("slip,slip_angle_deg,load_n,drawbar_pull_n\n0.1,0,50,3\n")
    (tmp_path / "one.toml").write_text("radius_m = 0.09\nwidth_m = 0.11\n")
    out = tmp_path / "out"
    assert cli.main(["report", "--log", str(log), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert "1 log row, fewer than the 9 fitted soil parameters" in captured.err
    assert "fitting the soil" not in captured.out
    assert not out.exists()


def _results_with_gaps():
    """A results dictionary as compute_report makes it, with non-finite numbers in it."""
    nan, inf = float("nan"), float("inf")
    slopes, heads = np.arange(0.0, 4.0), np.arange(0.0, 361.0, 90.0)
    limit = dict(
        gravity="earth",
        motor="A",
        config="A",
        slope_deg=nan,
        limit="trafficability",
        mobility_deg=6.9,
        trafficability_deg=nan,
        tipover_deg=45.0,
        slip=0.1,
        loads_n=[1.0] * 4,
        torques_nm=[0.1] * 4,
        paper_deg=14.0,
        paper_limit="mobility",
        soil_failure_deg=90.0,
        torque_bound_deg=12.5,
    )
    return dict(
        generated="now",
        version=tj.__version__,
        jax_version="x",
        device="cpu",
        logs=[
            dict(source="a.csv", name="a", rows=20, radius_m=0.09, width_m=0.11, synthetic=False)
        ],
        truth=None,
        fit=dict(
            message="converged in 1 iterations",
            converged=True,
            iterations=1,
            reduced_chi2=inf,
            n_rows=20,
            names=["c"],
            values={"c": 800.0},
            stderr={"c": inf},
            units={"c": "Pa"},
            identifiability=[],
            correlation=[[1.0]],
            per_angle=[
                dict(slip_angle_deg=0.0, n=20, rms_drawbar_pull_pct=nan, rms_side_force_pct=None)
            ],
        ),
        fit_problems=["the cost is inf"],
        soil={k: float(v) for k, v in tj.soils.get("ishigami2006-regolith").as_dict().items()},
        climbing=[limit],
        crossing=[
            dict(
                gravity="earth",
                steering="none",
                slope_deg=nan,
                limit="trafficability",
                paper_deg=15.0,
            )
        ],
        sensitivity=[
            dict(
                motor="A",
                config="A",
                gradient_deg_per_unit={"c": nan},
                deg_per_stderr={"c": None},
                stderr_deg=nan,
            )
        ],
        map=dict(
            slopes_deg=slopes,
            headings_deg=heads,
            rover="test rover",
            limit_code=np.full((4, 5), 3),
            limits=list(tj.LIMITS),
            max_slope_per_heading_deg=[nan] * 5,
        ),
        notes="notes",
        timings_s={"fitting the soil": 1.25},
        sweep=dict(
            load_n=50.0,
            slip=np.linspace(0, 0.8, 3),
            slip_angle_deg=np.array([0.0, 5.0]),
            drawbar_pull_n=np.ones((3, 2)),
            side_force_n=np.zeros((3, 2)),
            torque_nm=np.ones((3, 2)),
            status=np.zeros((3, 2), int),
            rows=None,
        ),
        figures=_figures_with_gaps(),
    )


def _figures_with_gaps():
    """Figure curves as compute_report makes them (NaN where no steady state)."""
    nan = float("nan")
    slopes = np.arange(0.0, 5.0)
    curve = np.array([0.1, 0.2, 0.3, nan, nan])
    torque = {
        c: dict(
            slopes_deg=slopes,
            torques_nm=np.stack([curve * (k + 1) for k in range(4)], -1),
            slip=curve,
        )
        for c in ("Config-A", "Config-B")
    }
    line = dict(
        slopes_deg=slopes,
        load_n=slopes * 6.0,
        traction_n=curve * 100,
        limit_deg=2.5,
        limit="trafficability",
    )
    drift = {
        s: dict(slopes_deg=slopes, slip_angle_deg=-curve * 10, limit_deg=nan, limit="soil_failure")
        for s in ("none", "front 15°", "all 15°")
    }
    return dict(
        torque=torque,
        traction=dict(climbing=line, crossing=dict(line, soil_ratio=curve)),
        drift=drift,
    )


def test_render_writes_strict_json_and_marks_a_forced_fit(tmp_path):
    from terrajax_app._report_render import render

    plain = render(_results_with_gaps(), tmp_path)
    text = (tmp_path / "results.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == plain and plain["climbing"][0]["slope_deg"] is None
    md = (tmp_path / "report.md").read_text()
    assert "Fit rejected, reported on by request (--force):** the cost is inf" in md
    assert "| earth | A | A | – | trafficability | 6.9° | – | 45.0° |" in md
    assert "| fitting the soil | 1.2 |" in md or "| fitting the soil | 1.3 |" in md
    for png in ("fig5.png", "map.png", "fig6.png", "fig8.png", "fig11.png"):
        assert (tmp_path / png).stat().st_size > 1000
        assert f"]({png})" in md, png
    page = (tmp_path / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 5
    seen = _structure(page)  # well nested; list items in a list; no Markdown left over
    assert all(parents[-1] == "ul" for tag, parents, _ in seen if tag == "li")
    assert "<li><code>a.csv</code>: a" in page and "`" not in page and "**" not in page
    tables = sum(line.startswith("|---") for line in md.splitlines())
    assert sum(tag == "table" for tag, _, _ in seen) == tables > 3
    # The torque bound beside the paper's value, and the note where the paper exceeds it.
    assert "| 45.0° | 90.0° | 12.5° | 14° (mobility) |" in md
    assert "exceeds the torque bound for Motor-A/Config-A 14° > 12.5°" in md


class _Structure(HTMLParser):
    """Each element's tag with the tags of the elements open around it."""

    def __init__(self):
        super().__init__()
        self.stack, self.seen = [], []

    def handle_starttag(self, tag, attrs):
        self.seen.append((tag, tuple(self.stack), dict(attrs)))
        if tag not in ("img", "meta", "br", "hr"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, (tag, self.stack)
        self.stack.pop()


def _structure(page: str) -> list:
    parser = _Structure()
    parser.feed(page)
    assert parser.stack == [], parser.stack  # every element closed
    return parser.seen


def test_html_renders_lists_code_bold_tables_and_embeds_figures(tmp_path):
    """The report's Markdown -> HTML: list items inside one list, code and bold
    converted, tables with a header row, raw HTML shown as text, figures inlined
    (issue 11: `<li>` without a list, raw backticks and ** in the Data section)."""
    from terrajax_app._report_render import _html

    png = b"\x89PNG\r\n\x1a\n" + bytes(range(40))
    (tmp_path / "fig.png").write_bytes(png)
    md = "\n".join(
        [
            "## Data",
            "",
            "- `logs/a_b.csv`: first <b>log</b> — 3 rows **(synthetic data)**",
            "- `logs/c.csv`: second",
            "",
            "| a | b |",
            "|---|---|",
            "| 1 | 2 |",
            "",
            "![a figure](fig.png)",
            "",
        ]
    )
    page = _html(md, tmp_path)
    seen = _structure(page)
    items = [(parents, attrs) for tag, parents, attrs in seen if tag == "li"]
    assert len(items) == 2 and all(parents[-1] == "ul" for parents, _ in items)
    assert sum(tag == "ul" for tag, _, _ in seen) == 1
    codes = [parents for tag, parents, _ in seen if tag == "code"]
    assert len(codes) == 2 and all(p[-1] == "li" for p in codes)
    assert [p[-1] for tag, p, _ in seen if tag == "strong"] == ["li"]
    assert "<code>logs/a_b.csv</code>" in page and "<strong>(synthetic data)</strong>" in page
    assert "`" not in page and "**" not in page
    assert "&lt;b&gt;log&lt;/b&gt;" in page and not any(t == "b" for t, _, _ in seen)
    assert [p[-1] for tag, p, _ in seen if tag == "th"] == ["tr", "tr"]
    assert [p[-1] for tag, p, _ in seen if tag == "td"] == ["tr", "tr"]
    (img,) = [attrs for tag, _, attrs in seen if tag == "img"]
    assert img["alt"] == "a figure"
    assert base64.b64decode(img["src"].removeprefix("data:image/png;base64,")) == png
