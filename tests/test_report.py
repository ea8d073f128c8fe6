"""`terrajax report` end to end (issue 6): files, numbers, steps, and failure hygiene."""

import json
import math

import numpy as np
import pytest

import terrajax as tj
from terrajax import cli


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
    assert len(timings) == 6 and all(t >= 0 for t in timings.values())
    assert any(label.startswith("traversability map") for label in timings)
    assert "## Timings" in (out / "report.md").read_text()


@pytest.mark.slow
def test_default_report_files(default_report):
    out, results = default_report
    for name in ("report.html", "report.md", "results.json", "fig5.png", "map.png"):
        assert (out / name).stat().st_size > 1000, name
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 2      # self-contained
    assert "src=\"fig5.png\"" not in page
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
