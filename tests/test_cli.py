"""Command-line entry points: outputs exist, numbers match the API, errors are one line."""

import csv
import math

import numpy as np
import pytest

import terrajax as tj
from terrajax import cli


def test_sweep_writes_csv_and_png(tmp_path):
    config = tmp_path / "sweep.toml"
    config.write_text('[sweep]\nslip_steps = 3\nangle_steps = 2\nangle_max_deg = 10.0\n'
                      '[soil]\npreset = "wong-dry-sand"\nc = 500.0\n')
    out = tmp_path / "out"
    assert cli.main(["sweep", "--config", str(config), "--load", "50", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows) == 6 and {r["status"] for r in rows} == {"successful"}
    assert (out / "fig5.png").stat().st_size > 1000
    soil = tj.soils.get("wong-dry-sand").replace(c=500.0)
    last = rows[-1]
    direct = tj.wheel_forces(soil, tj.Wheel(radius=0.09, width=0.11), 50.0,
                             float(last["slip"]), math.radians(float(last["slip_angle_deg"])))
    assert float(last["drawbar_pull_n"]) == pytest.approx(float(direct.drawbar_pull), rel=1e-9)


def test_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    assert cli.main(["sweep", "--soil", "no-such-soil", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no-such-soil" in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep]\nslips = 3\n")
    assert cli.main(["sweep", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "unknown [sweep] key 'slips'" in capsys.readouterr().err


@pytest.mark.slow
def test_limits_prints_table_and_map(tmp_path, capsys):
    rover = tmp_path / "rover.toml"
    rover.write_text('[rover]\npreset = "ishigami2006-motora-configa"\ncg_shift_m = [0.03, 0.0]\n')
    out = tmp_path / "lim"
    assert cli.main(["limits", "--rover", str(rover), "--heading-deg", "0",
                     "--map-max-slope-deg", "10", "--map-heading-step-deg", "90",
                     "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mobility" in text and (out / "map.png").exists()
    expected = tj.max_slope(tj.soils.get("ishigami2006-regolith"),
                            tj.rovers.ishigami2006("A", "A", cg_shift=0.03))
    assert f"{np.degrees(float(expected.slope)):.2f}" in text
