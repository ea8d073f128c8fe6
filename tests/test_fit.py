"""Tests for fitting.fit_soil / fit_soil_batch / synthesize (issue 3 acceptance).

Compilation dominates the run time (each distinct problem shape and free set
compiles the whole fit once), so the tests share shapes on purpose: the
calibration batch and the batch-vs-single check use one design, the
single-width synthetic check and the real-data fit another.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import fitting
import terrajax as tj

TRUE = tj.soils.get("ishigami2006-regolith")
FREE = fitting.DEFAULT_FREE


def far_start(soil: tj.Soil) -> tj.Soil:
    """Every free parameter a factor 2 away (alternating up/down; phi halved)."""
    changes = {}
    for i, name in enumerate(FREE):
        factor = 2.0 if i % 2 else 0.5
        changes[name] = getattr(soil, name) * factor
    return soil.replace(**changes)


def test_synthesize_grid_and_file(tmp_path):
    wheel = tj.Wheel(0.09, 0.11)
    log = fitting.synthesize(TRUE, wheel, [0.1, 0.3], [0.0, 0.2], [40.0], noise=0.0,
                             path=tmp_path / "syn.csv")
    assert log.n_rows == 4 and log.mask.all()
    ref = tj.wheel_forces(TRUE, wheel, 40.0, log.slip, log.slip_angle)
    np.testing.assert_allclose(log.drawbar_pull, ref.drawbar_pull, rtol=1e-12)
    back = fitting.load_log(tmp_path / "syn.csv")
    np.testing.assert_array_equal(back.drawbar_pull, log.drawbar_pull)
    assert back.radius == 0.09 and back.width == 0.11
    noisy = fitting.synthesize(TRUE, wheel, [0.1, 0.3], [0.0, 0.2], [40.0], noise=0.02, seed=1)
    assert np.all(noisy.drawbar_pull_std == pytest.approx(0.8))
    assert not np.allclose(noisy.drawbar_pull, log.drawbar_pull)
    with pytest.raises(ValueError, match="noise"):
        fitting.synthesize(TRUE, wheel, [0.1], [0.0], [40.0], noise=-1)


@pytest.mark.slow
def test_recovery_noiseless_two_widths():
    """Acceptance: 2 widths x 9 slips x 7 angles x 2 loads, start 2x away -> <= 1e-4."""
    slips = np.linspace(0.0, 0.8, 9)
    angles = np.deg2rad(np.arange(0.0, 31.0, 5.0))
    logs = [fitting.synthesize(TRUE, tj.Wheel(0.09, b), slips, angles, [40.0, 70.0])
            for b in (0.11, 0.20)]
    assert sum(lg.n_rows for lg in logs) == 252
    start = far_start(TRUE)
    with warnings.catch_warnings():
        warnings.simplefilter("error", fitting.IdentifiabilityWarning)  # 2 widths: no warning
        res = fitting.fit_soil(logs, initial=start)
    assert res.converged, res.message
    assert res.names == FREE and not res.identifiability
    for name in FREE:
        assert abs(getattr(res.soil, name) / getattr(TRUE, name) - 1) <= 1e-4, name
    assert res.rms["rmse_drawbar_pull_n"] < 1e-6
    assert len(res.per_angle) == 7 and res.per_angle[3].slip_angle_deg == pytest.approx(15.0)


CAL_SLIPS = np.array([0.0, 0.1, 0.25, 0.45, 0.7])
CAL_ANGLES = np.deg2rad([0.0, 10.0, 20.0, 30.0])


def cal_dataset(seed: int, noise: float = 0.02):
    return [fitting.synthesize(TRUE, tj.Wheel(0.09, b), CAL_SLIPS, CAL_ANGLES, [40.0, 70.0],
                               noise=noise, seed=2 * seed + k)
            for k, b in enumerate((0.11, 0.20))]


@pytest.fixture(scope="module")
def calibration():
    datasets = [cal_dataset(seed) for seed in range(50)]
    results = fitting.fit_soil_batch(datasets, initial=TRUE, starts=1, max_iter=40)
    return datasets, results


@pytest.mark.slow
def test_calibrated_error_bars(calibration):
    """Acceptance: 2 % noise, 50 datasets, truth within 2 SE for >= 90 % of parameters."""
    _, results = calibration
    assert len(results) == 50
    assert all(r.converged for r in results)
    z = np.array([[(r.values[n] - getattr(TRUE, n)) / r.stderr[n] for n in FREE]
                  for r in results])
    coverage = np.mean(np.abs(z) <= 2.0)
    print(f"coverage within 2 SE: {coverage:.3f}; per parameter:",
          dict(zip(FREE, np.mean(np.abs(z) <= 2.0, axis=0).round(2))))
    assert coverage >= 0.90
    # and the bars are not inflated: standardised errors have spread ~1
    assert 0.6 < np.std(z) < 1.6
    chi2 = np.array([r.reduced_chi2 for r in results])
    # sigma = 2.83 % load (std 2 % + floor 2 %) vs 2 % noise: chi2/dof ~ 0.5
    assert 0.35 < np.median(chi2) < 0.65


@pytest.mark.slow
def test_batch_matches_individual(calibration):
    datasets, results = calibration
    for k in (0, 7):
        single = fitting.fit_soil(datasets[k], initial=TRUE, starts=1, max_iter=40)
        for n in FREE:
            assert single.values[n] == pytest.approx(results[k].values[n], rel=1e-7), n
            assert single.stderr[n] == pytest.approx(results[k].stderr[n], rel=1e-5), n
        np.testing.assert_allclose(single.correlation, results[k].correlation, atol=1e-6)


# Single width: shares its compiled fit with the real-data test (same free set,
# 45 rows, n fixed), on purpose.
REAL_FIXED = {"n": 1.0}


@pytest.mark.slow
def test_single_width_combines_kc_kphi():
    wheel = tj.Wheel(0.09, 0.11)
    log = fitting.synthesize(TRUE, wheel, [0.0, 0.1, 0.2, 0.4, 0.7], np.deg2rad([0, 15, 30]),
                             [40.0, 55.0, 70.0])
    assert log.n_rows == 45
    with pytest.warns(fitting.IdentifiabilityWarning, match="not separately identifiable"):
        res = fitting.fit_soil(log, initial=far_start(TRUE), fixed=REAL_FIXED)
    assert "kphi_eff" in res.names and "kc" not in res.names
    assert any("kc/b + kphi" in note for note in res.identifiability)
    k_true = TRUE.kc / 0.11 + TRUE.kphi
    assert res.values["kphi_eff"] == pytest.approx(k_true, rel=1e-6)
    assert res.soil.kc == 0.0 and res.soil.kphi == pytest.approx(k_true, rel=1e-6)
    assert np.isfinite(res.stderr["kphi_eff"])
    # the equivalent soil reproduces the data for this width
    ref = tj.wheel_forces(res.soil, wheel, log.load, log.slip, log.slip_angle)
    np.testing.assert_allclose(ref.drawbar_pull, log.drawbar_pull, atol=1e-6)


def test_real_smooth_wheel_fit():
    log = fitting.load_log(fitting.builtin_log("cmu_k10mini/smooth"))
    sel = fitting.select(log, slip_min=-0.01, max_slip_angle=math.radians(30))
    assert sel.n_rows == 45
    with pytest.warns(fitting.IdentifiabilityWarning):
        res = fitting.fit_soil(sel, fixed=REAL_FIXED)
    print(res.summary())
    assert res.converged and res.failed_rows == 0
    assert [round(a.slip_angle_deg) for a in res.per_angle] == [0, 15, 30]
    for a in res.per_angle:
        assert a.n == 15
        # the model fits driving slips at <= 30 deg to within 10 % of load
        assert a.rmse_drawbar_pull_pct < 10 and a.rmse_side_force_pct < 10
    assert 0.3 < res.reduced_chi2 < 3
    assert 20 < math.degrees(res.soil.phi) < 45
    d = res.to_dict()
    assert d["per_angle"][0]["n"] == 15 and "kphi_eff" in d["stderr"]


def test_bad_arguments():
    log = fitting.synthesize(TRUE, tj.Wheel(0.09, 0.11), [0.1], [0.0], [40.0])
    with pytest.raises(ValueError, match="unknown soil field"):
        fitting.fit_soil(log, free=("c", "nope"))
    with pytest.raises(ValueError, match="no free parameters"):
        fitting.fit_soil(log, free=("c",), fixed={"c": 1.0})
    with pytest.raises(ValueError, match="no rows"):
        fitting.fit_soil(fitting.select(log, slip_min=0.5))


def test_cli_registers_fit():
    from terrajax import cli

    args = cli.build_parser().parse_args(["fit", "a.csv", "b.csv", "--fix", "n=1",
                                          "--fix", "phi_deg=30"])
    assert args.logs == ["a.csv", "b.csv"]
    from terrajax._cli_fit import _parse_fixed

    assert _parse_fixed(args.fix) == {"n": 1.0, "phi": pytest.approx(math.radians(30))}
    assert cli.main(["fit", "does_not_exist.csv"]) == 2
