"""Bad wheel logs: every bad row, column and sidecar key named, all at once.

`fitting.load_log` reports each problem by file, line and column (or
sidecar key) in one `LogError`, never a silent NaN; grouser sidecar keys
are checked and carried into the log's `tj.Wheel`.
"""

from __future__ import annotations

import numpy as np
import pytest

from fitting import DomainWarning, LogError, builtin_log, concat_logs, load_log, save_log
from log_cases import HEADER, SIDECAR, write_log


# ---------------------------------------------------------------- bad logs


def raises_at(path, line, column):
    with pytest.raises(LogError) as e:
        load_log(path)
    msg = str(e.value)
    assert path.name in msg, msg
    assert f"line {line}" in msg, msg
    assert repr(column) in msg, msg
    assert any(p[0] == line and p[1] == column for p in e.value.problems)
    return e.value


def test_missing_required_column(tmp_path):
    path = write_log(tmp_path, "slip,slip_angle_deg,drawbar_pull_n\n0.1,0,1\n")
    err = raises_at(path, 1, "load_n")
    assert "available columns: slip, slip_angle_deg, drawbar_pull_n" in str(err)


def test_nan_value(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n0.2,0,20,nan\n")
    raises_at(path, 3, "drawbar_pull_n")
    path = write_log(tmp_path, f"{HEADER},side_force_n\n0.1,0,20,1,inf\n", name="inf.csv")
    raises_at(path, 2, "side_force_n")


def test_slip_out_of_range(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n0.2,0,20,1\n1.5,0,20,1\n")
    err = raises_at(path, 4, "slip")
    assert "1.5" in str(err) and "[-1, 1]" in str(err)


def test_negative_and_zero_load(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,-20,1\n0.1,0,0,1\n")
    err = raises_at(path, 2, "load_n")
    assert any(p[0] == 3 and p[1] == "load_n" for p in err.problems)


def test_empty_file(tmp_path):
    path = write_log(tmp_path, "")
    with pytest.raises(LogError, match="empty file") as e:
        load_log(path)
    assert path.name in str(e.value)
    header_only = write_log(tmp_path, HEADER + "\n", name="header.csv")
    with pytest.raises(LogError, match="no data rows") as e:
        load_log(header_only)
    assert "header.csv" in str(e.value) and "line 1" in str(e.value)


def test_non_numeric_and_missing_value(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n0.1,abc,20,1\n0.1,0,,1\n")
    err = raises_at(path, 3, "slip_angle_deg")
    assert "'abc'" in str(err)
    assert any(p[0] == 4 and p[1] == "load_n" for p in err.problems)


def test_negative_std(tmp_path):
    path = write_log(tmp_path, f"{HEADER},drawbar_pull_std_n,load_std_n\n0.1,0,20,1,-0.5,-1\n")
    err = raises_at(path, 2, "drawbar_pull_std_n")
    assert any(p[0] == 2 and p[1] == "load_std_n" for p in err.problems)


def test_wrong_field_count(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1,7\n")
    with pytest.raises(LogError, match="line 2: expected 4 fields"):
        load_log(path)


def test_all_bad_rows_reported_together(tmp_path):
    rows = "".join(f"{1.5 + i},0,20,1\n" for i in range(30))
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n{rows}0.1,0,-1,x\n")
    with pytest.raises(LogError) as e:
        load_log(path)
    assert len(e.value.problems) == 32
    msg = str(e.value)
    assert "32 problems" in msg and "... and 12 more" in msg
    assert "line 3" in msg and "line 22" in msg and "line 23" not in msg


def test_unknown_column_kept_and_empty_optional_masked(tmp_path):
    path = write_log(
        tmp_path,
        f"{HEADER},side_force_n,operator,humidity\n0.1,0,20,1,,bob,0.4\n0.2,15,21,2,3,amy,\n",
    )
    log = load_log(path)
    assert log.extra["operator"].tolist() == ["bob", "amy"]
    np.testing.assert_array_equal(log.extra["humidity"], [0.4, np.nan])
    assert log.has_side_force.tolist() == [False, True]
    assert log.side_force.tolist() == [0.0, 3.0]
    assert log.slip_angle[1] == pytest.approx(np.pi / 12)


# ---------------------------------------------------------------- grousers (issue 12)


def test_grouser_sidecar_gives_the_full_wheel(tmp_path):
    import terrajax as tj

    path = write_log(
        tmp_path,
        f"{HEADER}\n0.1,0,20,1\n",
        sidecar=SIDECAR + "grouser_height_m = 0.008\ngrouser_count = 12\n",
    )
    log = load_log(path)
    assert isinstance(log.wheel, tj.Wheel)
    assert (float(log.wheel.radius), float(log.wheel.width)) == (0.1, 0.05)
    assert float(log.wheel.grouser_height) == 0.008 and float(log.wheel.grouser_count) == 12
    # round trip keeps the grousers; a smooth log writes no grouser keys
    save_log(tmp_path / "copy.csv", log)
    assert load_log(tmp_path / "copy.csv").wheel.grouser_count == 12
    smooth = load_log(write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n", name="s.csv"))
    assert float(smooth.wheel.grouser_height) == 0.0 and smooth.meta.grouser_count == 0
    save_log(tmp_path / "s2.csv", smooth)
    assert "grouser" not in (tmp_path / "s2.toml").read_text()


def test_real_grouser_log_has_its_grousers():
    with pytest.warns(DomainWarning):
        log = load_log(builtin_log("cmu_k10mini/grouser"))
    assert float(log.wheel.grouser_height) == 0.005


@pytest.mark.parametrize(
    "extra, bad",
    [
        ("grouser_height_m = -0.001\n", "grouser_height_m"),
        ("grouser_height_m = 0.2\n", "grouser_height_m"),  # not below the radius 0.1 m
        ('grouser_height_m = "5 mm"\n', "grouser_height_m"),
        ("grouser_count = 2.5\n", "grouser_count"),
        ("grouser_count = -1\n", "grouser_count"),
    ],
)
def test_bad_grouser_sidecar_is_named(tmp_path, extra, bad):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n", sidecar=SIDECAR + extra)
    with pytest.raises(LogError, match=bad):
        load_log(path)


def test_concat_refuses_different_grousers(tmp_path):
    a = load_log(write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n", name="a.csv"))
    b = load_log(
        write_log(
            tmp_path,
            f"{HEADER}\n0.1,0,20,1\n",
            name="b.csv",
            sidecar=SIDECAR + "grouser_height_m = 0.005\n",
        )
    )
    with pytest.raises(ValueError, match="different wheels"):
        concat_logs([a, b])
