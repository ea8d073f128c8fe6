"""Fits of the real CMU K10-mini logs (`fitting/data/cmu_k10mini/`).

The paper model and its extensions on measured single-wheel data, n fixed at
1 as in docs/fitting.md; the slow test reproduces that page's "Extensions
on real data" figures with `scripts/validate_extensions.py`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import fitting
import terrajax as tj

TRUE = tj.soils.get("ishigami2006-regolith")
#: n fixed at 1: one width and this narrow load range do not separate n and K.
REAL_FIXED = {"n": 1.0}


def test_real_smooth_wheel_fit():
    log = fitting.load_log(fitting.builtin_log("cmu_k10mini/smooth"))
    sel = fitting.select(log, slip_min=-0.01, max_slip_angle=math.radians(30))
    assert sel.n_rows == 45
    # c fixed at 0, where these data put it (the next test): the same compiled fit.
    with pytest.warns(fitting.IdentifiabilityWarning):
        res = fitting.fit_soil(sel, fixed={**REAL_FIXED, "c": 0.0})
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


def test_the_fit_keeps_the_best_final_cost_not_the_best_screened_start():
    """Every screened start is run to completion (polish=None, the default) and the
    lowest final cost wins; each final cost equals an independent single-start fit
    continued from that start's screened end point (the 45-row driving
    design above). c is fixed at 0, where these data put
    it: a log field pushed below its start floor (1 Pa) would not round-trip through
    the screened soil."""
    fixed = {**REAL_FIXED, "c": 0.0}
    log = fitting.load_log(fitting.builtin_log("cmu_k10mini/smooth"))
    sel = fitting.select(log, slip_min=-0.01, max_slip_angle=math.radians(30))
    starts = [
        TRUE,
        TRUE.replace(phi=0.3, kx0=0.05),
        TRUE.replace(kphi=5e6, ky0=0.03),
        TRUE.replace(phi=0.7, kx0=0.004, kx1=0.02),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fitting.IdentifiabilityWarning)
        best = fitting.fit_soil(sel, fixed=fixed, starts=starts)
        one = fitting.fit_soil(sel, fixed=fixed, starts=starts, polish=1)
        two = fitting.fit_soil(sel, fixed=fixed, starts=starts, polish=2)
    assert np.isfinite(best.final_costs).all() and np.isfinite(best.start_costs).all()
    assert best.cost == np.min(best.final_costs)
    # polish=1 is the previous scheme: only the best screened start is finished.
    assert np.isfinite(one.final_costs).sum() == 1
    assert np.nanargmin(one.final_costs) == np.argmin(one.start_costs)
    assert np.isfinite(two.final_costs).sum() == 2
    assert best.cost <= two.cost <= one.cost
    np.testing.assert_array_equal(one.start_costs, best.start_costs)
    # Independent: screen start i alone (screen_iter iterations), then continue from
    # the screened soil. Starts 2 and 3 screen to a shear modulus below the 1e-4 m
    # start floor of log fields, so a fit restarted from their soil is not the same
    # run; starts 0 and 1 stay above every floor.
    screen_iter = fitting.default_plan(fitting.DEFAULT_FREE).screen_iter
    for i, soil in enumerate(starts[:2]):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fitting.IdentifiabilityWarning)
            screened = fitting.fit_soil(
                sel, initial=soil, fixed=fixed, starts=1, max_iter=screen_iter
            )
            final = fitting.fit_soil(sel, initial=screened.soil, fixed=fixed, starts=1)
        assert screened.cost == pytest.approx(best.start_costs[i], rel=1e-9), i
        assert final.cost == pytest.approx(best.final_costs[i], rel=1e-7), i


def _grouser_fit(**overrides):
    """The shipped grouser log's fit with default arguments but 4 starts (laid out by
    the default plan's Halton design) and `overrides`: the default free set (skid
    fields and lam_s: this log brakes and has grousers)."""
    with pytest.warns(fitting.DomainWarning, match="27 of 189 rows left out"):
        log = fitting.load_log(fitting.builtin_log("cmu_k10mini/grouser"))
    with pytest.warns(fitting.IdentifiabilityWarning):
        res = fitting.fit_soil(log, starts=4, **overrides)
    print(res.summary())
    assert np.isfinite(res.cost) and np.isfinite(res.reduced_chi2)
    assert np.isfinite(res.start_costs).all()
    assert res.n_rows == 162 and res.iterations > 1
    initial = tj.soils.get("ishigami2006-regolith")
    assert res.soil.phi != initial.phi and res.soil.c != initial.c
    assert res.converged == (res.status == tj.RESULTS.successful)
    # the fit is better than the start: every start's screened cost is above the final one
    assert res.cost <= res.start_costs.min()
    return log, res


def test_cmu_grouser_default_fit_is_finite():
    """Issue 14 #8 reproduction, in the default suite: the first 20 iterations of each
    start (4, not the default 128) stay finite. To convergence (126 iterations,
    25 s under the suite's -O0) in the slow test below."""
    log, res = _grouser_fit(max_iter=20)
    assert res.iterations <= 4 * 20
    # Rows kept by load_log(out_of_domain="keep") are left out by fit_soil, by line.
    raw = fitting.load_log(fitting.builtin_log("cmu_k10mini/grouser"), out_of_domain="keep")
    with pytest.warns(fitting.DomainWarning, match=r"27 of 189 rows .* lines 164, 165"):
        # 4 starts as above: the same compiled fit (max_iter is not compiled in).
        short = fitting.fit_soil(raw, starts=4, max_iter=3)
    assert [e[1] for e in short.excluded] == [line for line, _ in log.meta.dropped]
    assert "27 rows outside the model's domain left out" in short.message
    with pytest.raises(ValueError, match="outside the model's domain"):
        fitting.fit_soil(raw, out_of_domain="error")


@pytest.mark.slow  # ~25-30 s on 2 cores: 126 Levenberg-Marquardt iterations
def test_cmu_grouser_default_fit_converges():
    """Issue 14 #8 to the end: the same fit with the default iteration limit converges
    with finite values (ky1 and n1_skid run to their lower bound 0 on the way)."""
    _, res = _grouser_fit()
    assert res.converged and res.status == tj.RESULTS.successful


@pytest.mark.slow  # 7 real-data fits, ~1-2 min on 2 cores
def test_real_data_extension_figures():
    """The CMU figures of docs/fitting.md ("Extensions on real data"), by the
    script that computes them; each extended model nests the paper model (its
    default), so its optimum from the paper's start is never worse. The smooth
    wheel with braking: the default fit (skid-sinkage + front bulldozing, rows
    weighted equally, 128 Halton starts, the best 16 polished) reaches the
    issue's 8 % (7.6 %, front_bulldozing inside its box); 16 sign starts ended
    at 7.6 % or 12.7 % (14.7 % with this suite's XLA options) depending on
    changes of 1e-13 to 1e-8 in the forces. The grouser wheel: its model's share
    on one log is small (the soil absorbs it); with one soil under both wheels
    the grouser model fits the grouser rows better by more than a point."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "scripts" / "validate_extensions.py"
    spec = importlib.util.spec_from_file_location("validate_extensions", path)
    val = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(val)
    as_smooth = val.run_case("as smooth", val._log("grouser", -0.01, smooth=True))["rms"]
    grouser_log = val._log("grouser", -0.01)
    extensions = ("n1", "front_bulldozing")
    grouser = val.run_case(
        "grouser + bulldozing",
        grouser_log,
        free=fitting.default_free(grouser_log.slip, [0.005]) + extensions,
        rel_floor=val.EQUAL_ROWS,
    )["rms"]
    joint = [
        val.run_joint(
            f"joint {grousers}",
            [val._log("grouser", -0.01, smooth=not grousers), val._log("smooth", -0.01)],
            free=fitting.DEFAULT_FREE + (("lam_s",) if grousers else ()) + extensions,
        )["rms_per_log"][0]["all"]
        for grousers in (False, True)
    ]
    smooth = val._log("smooth", -1.0)
    paper = val.run_case("paper", smooth, free=fitting.DEFAULT_FREE)["rms"]
    skid = val.run_case("skid", smooth, rel_floor=val.EQUAL_ROWS)
    assert as_smooth["all"] == pytest.approx(5.8, abs=0.1)
    assert grouser["all"] <= as_smooth["all"]
    assert grouser["all"] == pytest.approx(GROUSER_RMS, abs=0.15)
    assert joint[1] <= joint[0] - 1.0
    assert joint[1] == pytest.approx(JOINT_GROUSER_RMS, abs=0.3)
    assert paper["all"] == pytest.approx(64.4, abs=0.2)
    assert skid["rms"]["failed"] == 0 and skid["converged"]
    assert skid["rms"]["all"] <= 8.0
    assert skid["rms"]["all"] == pytest.approx(SKID_RMS, abs=0.3)
    assert 0.0 < skid["soil"]["front_bulldozing"] <= 5.0


#: docs/fitting.md, "Extensions on real data" (scripts/validate_extensions.py).
GROUSER_RMS, JOINT_GROUSER_RMS, SKID_RMS = 4.1, 5.4, 7.6
