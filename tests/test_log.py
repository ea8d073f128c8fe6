"""Tests for fitting._log: reading, validating, writing and padding wheel logs."""

from __future__ import annotations

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fitting import (
    DomainWarning,
    LogError,
    WheelLog,
    WheelLogBatch,
    builtin_log,
    builtin_log_names,
    concat_logs,
    load_log,
    pad_log,
    pad_logs,
    residual_scales,
    save_log,
    select,
)

from log_cases import HEADER, assert_arrays_equal, write_log


# ---------------------------------------------------------------- real data


def test_builtin_names():
    assert builtin_log_names() == ["cmu_k10mini/grouser", "cmu_k10mini/smooth"]
    with pytest.raises(ValueError, match="cmu_k10mini/smooth"):
        builtin_log("cmu_k10mini/nope")


@pytest.mark.parametrize("name", ["cmu_k10mini/smooth", "cmu_k10mini/grouser"])
def test_real_logs_load(name):
    path = builtin_log(name)
    assert path.exists() and path.with_suffix(".toml").exists()
    assert (path.parent / "LICENSE").exists()
    log = load_log(path, out_of_domain="keep")  # every row, as published
    assert log.n_rows == 189
    assert log.slip.shape == (189,) and log.mask.all()
    assert log.radius == 0.058 and log.width == 0.05
    assert "CMU K10-mini" in log.name
    # slip angle converted to rad: 0..90 deg, with small negative jitter at 0
    assert -0.01 < log.slip_angle.min() < 0.0
    assert np.pi / 2 - 0.01 < log.slip_angle.max() < np.pi / 2 + 0.01
    assert log.slip.min() == -1.0 and log.slip.max() < 0.91
    assert 13.0 <= log.load.min() and log.load.max() <= 31.0
    assert log.has_side_force.all()
    assert not log.has_torque.any() and not log.has_sinkage.any()
    assert (log.drawbar_pull_std > 0).all() and (log.side_force_std > 0).all()
    assert (log.torque_std == 0).all()
    for field in WheelLog._fields[:-1]:
        assert np.isfinite(getattr(log, field)).all(), field
    assert set(log.extra) == {"load_std_n", "carriage_speed_mm_s", "rim_speed_mm_s", "trial"}
    assert log.extra["trial"].shape == (189,)


def _csv_rows_at_or_beyond_90_deg(path):
    """(line, angle) of rows with |slip_angle_deg| >= 90, read with the csv module."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [
        (i + 2, float(r["slip_angle_deg"]))
        for i, r in enumerate(rows)
        if abs(float(r["slip_angle_deg"])) >= 90.0
    ]


@pytest.mark.parametrize("name", ["cmu_k10mini/smooth", "cmu_k10mini/grouser"])
def test_real_logs_drop_out_of_domain_rows_with_lines(name):
    """Issue 14 #8: rows at slip angle >= 90 deg are reported and left out."""
    path = builtin_log(name)
    expected = _csv_rows_at_or_beyond_90_deg(path)
    assert len(expected) > 0  # the published logs do hold such rows (up to 90.29 deg)
    with pytest.warns(DomainWarning, match=rf"{len(expected)} of 189 rows left out") as rec:
        log = load_log(path)
    assert str(expected[0][0]) in str(rec[0].message)  # names the first line
    assert log.n_rows == 189 - len(expected)
    assert np.all(np.abs(log.slip_angle) < np.pi / 2)
    assert [line for line, _ in log.meta.dropped] == [line for line, _ in expected]
    assert log.meta.lines.shape == (log.n_rows,)
    assert not set(log.meta.lines) & {line for line, _ in expected}
    assert log.extra["trial"].shape == (log.n_rows,)
    with pytest.raises(LogError, match="outside the model's domain") as e:
        load_log(path, out_of_domain="error")
    assert [p[0] for p in e.value.problems] == [line for line, _ in expected]
    with pytest.raises(ValueError, match="out_of_domain"):
        load_log(path, out_of_domain="ignore")


def test_lines_follow_select(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n0.5,10,20,1\n\n0.7,95,20,1\n0.2,5,20,1\n")
    with pytest.warns(DomainWarning, match="lines 5"):
        log = load_log(path)
    assert log.meta.lines.tolist() == [2, 3, 6]  # blank line 4 skipped, line 5 dropped
    assert log.meta.dropped == ((5, "|slip angle| >= 90 deg is outside the model's domain"),)
    assert select(log, slip_min=0.15).meta.lines.tolist() == [3, 6]


def test_real_smooth_first_row_units():
    log = load_log(builtin_log("cmu_k10mini/smooth"))
    # 0.231046,-0.1784,24.2635,0.7934,-0.4206,1.3579,0.2584,...
    assert log.slip[0] == 0.231046
    assert log.slip_angle[0] == pytest.approx(np.deg2rad(-0.1784))
    assert log.load[0] == 24.2635
    assert log.drawbar_pull[0] == 0.7934
    assert log.side_force[0] == -0.4206
    assert log.drawbar_pull_std[0] == 1.3579


def test_select_real():
    log = load_log(builtin_log("cmu_k10mini/smooth"))
    sel = select(log, slip_min=-0.01, max_slip_angle=np.deg2rad(30))
    assert 0 < sel.n_rows < log.n_rows
    assert (sel.slip >= -0.01).all()
    assert (np.abs(sel.slip_angle) <= np.deg2rad(31)).all()
    # every 0/15/30 deg row with slip >= -0.01 is kept despite angle jitter
    nominal = np.round(np.rad2deg(log.slip_angle) / 15) * 15
    expected = (log.slip >= -0.01) & (nominal <= 30)
    assert sel.n_rows == expected.sum()
    assert sel.extra["trial"].shape == (sel.n_rows,)
    assert sel.radius == log.radius


def test_pytree_jit_vmap():
    log = load_log(builtin_log("cmu_k10mini/smooth"))
    leaves, treedef = jax.tree_util.tree_flatten(log)
    assert len(leaves) == len(WheelLog._fields) - 1  # meta has no leaves
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert back.meta is log.meta

    @jax.jit
    def total(lg):
        return jnp.sum(jnp.where(lg.mask, lg.load, 0.0)) + lg.radius

    assert float(total(log)) == pytest.approx(log.load.sum() + 0.058, rel=1e-5)

    batch = pad_logs([log, select(log, max_slip_angle=0.0)])
    sums = jax.vmap(lambda lg: jnp.sum(jnp.where(lg.mask, lg.drawbar_pull, 0.0)))(batch)
    assert sums.shape == (2,)


# ---------------------------------------------------------------- round trip


def test_round_trip(tmp_path):
    src = write_log(
        tmp_path,
        "slip,slip_angle_deg,load_n,drawbar_pull_n,side_force_n,torque_nm,sinkage_m,"
        "drawbar_pull_std_n,side_force_std_n,torque_std_nm,sinkage_std_m,note,trial\n"
        "0.1,0,20,1.5,0.1,0.3,0.01,0.2,0.1,0.01,0.001,a b,1\n"
        '-1,45.3,25.5,-10,,0.4,0.012,0,0.3,0.02,0.001,"x,y",2\n'
        "0.333333333333,-0.0273,1e1,2.2,3.3,,,1,,0.03,,,\n",
        name="src.csv",
        sidecar='radius_m = 0.25\nwidth_m = 0.125\nname = "my \\"wheel\\" é\\ttab"\n',
    )
    log = load_log(src)
    assert log.has_side_force.tolist() == [True, False, True]
    assert log.has_torque.tolist() == [True, True, False]
    assert log.side_force[1] == 0.0 and log.sinkage_std[2] == 0.0
    assert log.extra["note"].tolist() == ["a b", "x,y", ""]
    np.testing.assert_array_equal(log.extra["trial"], [1.0, 2.0, np.nan])

    out = tmp_path / "out.csv"
    save_log(out, log)
    back = load_log(out)
    assert_arrays_equal(log, back)
    assert (back.radius, back.width, back.name) == (0.25, 0.125, 'my "wheel" é\ttab')
    assert back.meta.extra.keys() == log.meta.extra.keys()
    assert back.meta == log.meta.__class__(
        radius=0.25, width=0.125, name=log.name, source=str(out), extra=log.extra
    )


def test_round_trip_real_and_padding_dropped(tmp_path):
    log = load_log(builtin_log("cmu_k10mini/grouser"), out_of_domain="keep")
    out = tmp_path / "g.csv"
    save_log(out, pad_log(log, 200))  # padding rows are not written
    back = load_log(out, out_of_domain="keep")
    assert back.n_rows == 189
    assert_arrays_equal(log, back)
    assert back.name == log.name
    for k in log.extra:
        np.testing.assert_array_equal(log.extra[k], back.extra[k])


def test_geometry_arguments_override_sidecar(tmp_path):
    path = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n")
    log = load_log(path, radius=0.3)
    assert (log.radius, log.width, log.name) == (0.3, 0.05, "log")
    nosidecar = write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n", name="bare.csv", sidecar=None)
    assert load_log(nosidecar, radius=0.2, width=0.1).radius == 0.2
    with pytest.raises(LogError, match="radius_m") as e:
        load_log(nosidecar)
    assert "bare.csv" in str(e.value) and "width_m" in str(e.value)
    with pytest.raises(LogError, match="positive"):
        load_log(path, width=0.0)
    bad = write_log(
        tmp_path,
        f"{HEADER}\n0.1,0,20,1\n",
        name="neg.csv",
        sidecar="radius_m = -0.1\nwidth_m = 0.05\n",
    )
    with pytest.raises(LogError, match="neg.toml key radius_m"):
        load_log(bad)


# ---------------------------------------------------------------- padding


def _small(tmp_path, n, name):
    rows = "".join(f"{0.1 * i - 0.2},{5 * i},{20 + i},{i},{i / 2}\n" for i in range(n))
    return load_log(write_log(tmp_path, f"{HEADER},side_force_n\n{rows}", name=name))


def test_pad_logs_shapes_and_masks(tmp_path):
    a, b = _small(tmp_path, 3, "a.csv"), _small(tmp_path, 5, "b.csv")
    batch = pad_logs([a, b])
    assert batch.is_batch
    for field in WheelLog._fields[:-1]:
        arr = getattr(batch, field)
        assert arr.shape == (2, 5), field
        assert np.isfinite(arr).all(), field
    assert batch.mask.tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    assert batch.has_side_force[0].tolist() == [True] * 3 + [False] * 2
    assert (batch.load[0, 3:] == 1.0).all() and (batch.slip[0, 3:] == 0.0).all()
    assert batch.n_rows.tolist() == [3, 5]
    assert batch.name == ("a", "b")
    assert batch.radius.tolist() == [0.1, 0.1]
    np.testing.assert_array_equal(batch.slip[1], b.slip)

    assert pad_logs([a, b], 8).slip.shape == (2, 8)
    with pytest.raises(ValueError, match="more than length"):
        pad_logs([a, b], 4)
    with pytest.raises(ValueError):
        pad_logs([])


def test_concat_logs(tmp_path):
    a, b = _small(tmp_path, 3, "a.csv"), _small(tmp_path, 5, "b.csv")
    c = concat_logs([pad_log(a, 6), b])
    assert c.n_rows == 8 and c.mask.all()
    np.testing.assert_array_equal(c.load, np.concatenate([a.load, b.load]))
    assert c.name == "a + b"
    other = load_log(
        write_log(
            tmp_path,
            f"{HEADER}\n0.1,0,20,1\n",
            name="o.csv",
            sidecar="radius_m = 0.2\nwidth_m = 0.05\n",
        )
    )
    with pytest.raises(ValueError, match="different wheels"):
        concat_logs([a, other])


# ---------------------------------------------------------------- weights


def test_residual_scales_floor_and_fallback(tmp_path):
    path = write_log(
        tmp_path,
        f"{HEADER},side_force_n,drawbar_pull_std_n,side_force_std_n\n"
        "0.1,0,20,1,1,1.0,0.5\n"
        "0.2,0,20,1,1,0,0.5\n"  # zero std -> median fallback
        "0.3,0,50,1,1,3.0,\n"  # empty std -> median fallback
        "0.4,0,10,1,1,0.001,0.5\n",  # tiny std -> floor dominates
    )
    log = load_log(path)
    s = residual_scales(log, rel_floor=0.02)
    floor = 0.02 * log.load
    med = np.median([1.0, 3.0, 0.001])
    expected_dp = np.sqrt(np.array([1.0, med, 3.0, 0.001]) ** 2 + floor**2)
    np.testing.assert_allclose(s.drawbar_pull, expected_dp)
    np.testing.assert_allclose(s.side_force, np.sqrt(0.5**2 + floor**2))
    assert (s.drawbar_pull >= floor).all() and (s.drawbar_pull > 0).all()
    assert s.drawbar_pull[3] == pytest.approx(0.2, rel=1e-4)

    # no std columns at all: pure floor
    bare = load_log(write_log(tmp_path, f"{HEADER}\n0.1,0,20,1\n0.2,0,30,1\n", name="bare.csv"))
    s = residual_scales(bare, rel_floor=0.05)
    np.testing.assert_allclose(s.drawbar_pull, [1.0, 1.5])
    np.testing.assert_allclose(s.side_force, [1.0, 1.5])
    with pytest.raises(ValueError):
        residual_scales(bare, rel_floor=0.0)


def test_residual_scales_batch(tmp_path):
    log = load_log(builtin_log("cmu_k10mini/smooth"))
    batch = pad_logs([log, select(log, max_slip_angle=0.0)])
    s = residual_scales(batch)
    assert s.drawbar_pull.shape == batch.load.shape
    assert np.isfinite(s.drawbar_pull).all() and (s.drawbar_pull > 0).all()
    np.testing.assert_allclose(s.drawbar_pull[0], residual_scales(log).drawbar_pull)


def test_batch_is_its_own_type_and_splits_back(tmp_path):
    """One type per shape (issue 11): a single log is a `WheelLog` with scalar
    geometry, a stack from `pad_logs` a `WheelLogBatch` with one value per log;
    `logs()` gives the single logs back, and single-log operations refuse a stack."""
    import fitting

    a, b = _small(tmp_path, 3, "a.csv"), _small(tmp_path, 5, "b.csv")
    assert type(a) is WheelLog and not a.is_batch
    assert isinstance(a.meta, fitting.LogMeta) and a.n_rows == 3 and type(a.n_rows) is int
    assert a.radius == 0.1 and a.wheel.radius == 0.1 and a.name == "a"
    batch = pad_logs([a, b])
    assert type(batch) is WheelLogBatch and not isinstance(batch, WheelLog)
    assert batch.n_logs == 2 and batch.wheel.width.tolist() == [0.05, 0.05]
    back = batch.logs()
    assert [type(lg) for lg in back] == [WheelLog, WheelLog]
    assert back[1].meta == b.meta and back[0].n_rows == 3 and back[0].slip.shape == (5,)
    assert_arrays_equal(select(back[0]), a)
    assert_arrays_equal(back[1], b)
    leaves, tree = jax.tree_util.tree_flatten(batch)  # a pytree of its 15 arrays
    assert len(leaves) == 15 and type(jax.tree_util.tree_unflatten(tree, leaves)) is WheelLogBatch
    for refuse in (
        select,
        lambda lg: save_log(tmp_path / "x.csv", lg),
        lambda lg: pad_logs([lg]),
        lambda lg: concat_logs([lg]),
    ):
        with pytest.raises(ValueError, match="batch"):
            refuse(batch)
    assert not (tmp_path / "x.csv").exists()
    with pytest.raises(ValueError, match="fit_soil_batch"):
        fitting.fit_soil(batch)
