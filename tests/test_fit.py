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
    log = fitting.synthesize(
        TRUE, wheel, [0.1, 0.3], [0.0, 0.2], [40.0], noise=0.0, path=tmp_path / "syn.csv"
    )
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
    logs = [
        fitting.synthesize(TRUE, tj.Wheel(0.09, b), slips, angles, [40.0, 70.0])
        for b in (0.11, 0.20)
    ]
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
    return [
        fitting.synthesize(
            TRUE,
            tj.Wheel(0.09, b),
            CAL_SLIPS,
            CAL_ANGLES,
            [40.0, 70.0],
            noise=noise,
            seed=2 * seed + k,
        )
        for k, b in enumerate((0.11, 0.20))
    ]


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
    z = np.array([[(r.values[n] - getattr(TRUE, n)) / r.stderr[n] for n in FREE] for r in results])
    coverage = np.mean(np.abs(z) <= 2.0)
    print(
        f"coverage within 2 SE: {coverage:.3f}; per parameter:",
        dict(zip(FREE, np.mean(np.abs(z) <= 2.0, axis=0).round(2))),
    )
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


@pytest.mark.slow
def test_single_width_combines_kc_kphi():
    wheel = tj.Wheel(0.09, 0.11)
    log = fitting.synthesize(
        TRUE, wheel, [0.0, 0.1, 0.2, 0.4, 0.7], np.deg2rad([0, 15, 30]), [40.0, 55.0, 70.0]
    )
    assert log.n_rows == 45
    with pytest.warns(fitting.IdentifiabilityWarning, match="not separately identifiable"):
        res = fitting.fit_soil(log, initial=far_start(TRUE), fixed={"n": 1.0})
    assert "kphi_eff" in res.names and "kc" not in res.names
    assert any("kc/b + kphi" in note for note in res.identifiability)
    k_true = TRUE.kc / 0.11 + TRUE.kphi
    assert res.values["kphi_eff"] == pytest.approx(k_true, rel=1e-6)
    assert res.soil.kc == 0.0 and res.soil.kphi == pytest.approx(k_true, rel=1e-6)
    assert np.isfinite(res.stderr["kphi_eff"])
    # the equivalent soil reproduces the data for this width
    ref = tj.wheel_forces(res.soil, wheel, log.load, log.slip, log.slip_angle)
    np.testing.assert_allclose(ref.drawbar_pull, log.drawbar_pull, atol=1e-6)


def test_progress_reports_every_polished_run_and_no_screening():
    """With several starts the progress callback sees each polished run's
    iterations (1, 2, ... per run, in the order they are polished) and none of the
    screening iterations."""
    log = fitting.synthesize(
        TRUE, tj.Wheel(0.09, 0.11), [0.1, 0.3, 0.6], [0.0, 0.2], [40.0, 70.0], noise=0.02
    )
    seen = []
    res = fitting.fit_soil(
        log,
        initial=TRUE.replace(phi=0.5),
        free=("phi", "kphi", "kx0"),
        starts=3,
        screen_iter=2,
        nodes=8,
        progress=lambda it, cost: seen.append(it),
    )
    runs = [[]]
    for it in seen:
        if it == 1 and runs[-1]:
            runs.append([])
        runs[-1].append(it)
    assert len(runs) == 3 and all(r == list(range(1, len(r) + 1)) for r in runs)
    assert res.iterations in [len(r) for r in runs]
    assert np.isfinite(res.final_costs).all() and res.cost == np.min(res.final_costs)


def test_bad_arguments():
    log = fitting.synthesize(TRUE, tj.Wheel(0.09, 0.11), [0.1], [0.0], [40.0])
    with pytest.raises(ValueError, match="unknown soil field"):
        fitting.fit_soil(log, free=("c", "nope"))
    with pytest.raises(ValueError, match="no free parameters"):
        fitting.fit_soil(log, free=("c",), fixed={"c": 1.0})
    with pytest.raises(ValueError, match="no rows"):
        fitting.fit_soil(fitting.select(log, slip_min=0.5))


def test_cli_registers_fit():
    from terrajax_app import cli

    args = cli.build_parser().parse_args(
        ["fit", "a.csv", "b.csv", "--fix", "n=1", "--fix", "phi_deg=30"]
    )
    assert args.logs == ["a.csv", "b.csv"]
    from terrajax_app._cli_fit import _parse_fixed

    assert _parse_fixed(args.fix) == {"n": 1.0, "phi": pytest.approx(math.radians(30))}
    assert cli.main(["fit", "does_not_exist.csv"]) == 2


# ------------------------------------------------------------------ issue 10 / 14


def test_lm_solver_matches_scipy_least_squares():
    """The solver layer's LM against SciPy's MINPACK LM on an exponential fit."""
    import jax
    import jax.numpy as jnp
    from scipy.optimize import least_squares

    from terrajax.solvers import levenberg_marquardt, residual_normal_equations

    t = np.linspace(0.0, 4.0, 40)
    rng = np.random.default_rng(3)
    y = 2.5 * np.exp(-1.3 * t) + 0.4 + 0.01 * rng.standard_normal(t.size)

    def res_np(x):
        return x[0] * np.exp(-x[1] * t) + x[2] - y

    ref = least_squares(res_np, [1.0, 0.5, 0.0], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    with jax.enable_x64(True):
        fn = residual_normal_equations(lambda x: x[0] * jnp.exp(-x[1] * t) + x[2] - y)
        # three starts: a good one, a far one, one where the cost is not finite
        starts = jnp.array([[1.0, 0.5, 0.0], [10.0, 5.0, -3.0], [1.0, jnp.nan, 0.0]])
        sol = jax.jit(lambda s: levenberg_marquardt(fn, s, screen_steps=4))(starts)
        np.testing.assert_allclose(np.asarray(sol.x), ref.x, rtol=1e-8)
        assert float(sol.cost) == pytest.approx(ref.cost, rel=1e-10)
        assert int(sol.status) == tj.RESULTS.successful
        costs = np.asarray(sol.start_costs)
        assert np.isfinite(costs[:2]).all() and costs[2] == np.inf
        # J^T r at the optimum is ~0 and J^T J matches the finite-difference Jacobian
        assert np.max(np.abs(np.asarray(sol.grad))) < 1e-8
        jac = np.stack(
            [(res_np(ref.x + h) - res_np(ref.x - h)) / 2e-6 for h in np.eye(3) * 1e-6], axis=1
        )
        np.testing.assert_allclose(np.asarray(sol.gn_matrix), jac.T @ jac, rtol=1e-6)


def test_lm_solver_never_converges_on_a_non_finite_cost():
    import jax
    import jax.numpy as jnp

    from terrajax.solvers import LM_REASONS, levenberg_marquardt, lm_message

    def fn(x):  # inf everywhere, zero gradient: the old LM called this "converged"
        return jnp.inf, jnp.zeros(2), jnp.zeros((2, 2)), None

    with jax.enable_x64(True):
        sol = levenberg_marquardt(fn, jnp.zeros((3, 2)), screen_steps=2)
    assert int(sol.status) == tj.RESULTS.invalid_input
    assert LM_REASONS[int(sol.reason)] == "cost not finite at the start point"
    assert lm_message(int(sol.reason), int(sol.steps)).startswith("not converged")
    assert np.all(np.asarray(sol.start_costs) == np.inf)


def test_too_few_rows_is_an_error_naming_the_numbers():
    log = fitting.synthesize(TRUE, tj.Wheel(0.09, 0.11), [0.1], [0.0], [40.0])
    with (
        pytest.warns(fitting.IdentifiabilityWarning),
        pytest.raises(ValueError, match=r"has 1 row but 8 free parameters \(c, phi, kphi"),
    ):
        fitting.fit_soil(log)
    # fixing enough parameters makes it a well-posed fit
    with pytest.raises(ValueError, match="has 1 row but 2 free parameters"):
        fitting.fit_soil(log, free=("c", "phi"))
    logs = [fitting.synthesize(TRUE, tj.Wheel(0.09, 0.11), [0.1, 0.2, 0.3], [0.0], [40.0]), log]
    with pytest.raises(ValueError, match=r"element 1 of the batch has 1 row but 2 free"):
        fitting.fit_soil_batch(logs, free=("c", "phi"))
    # A stacked batch is split back into its logs, padding rows dropped (1 row, not 3).
    with pytest.raises(ValueError, match=r"element 1 of the batch has 1 row but 2 free"):
        fitting.fit_soil_batch(fitting.pad_logs(logs), free=("c", "phi"))


def test_options_object_and_keywords():
    opts = fitting.FitOptions(max_iter=3, starts=1)
    assert opts.replace(max_iter=5).max_iter == 5 and opts.max_iter == 3
    with pytest.raises(ValueError, match="screen must be"):
        fitting.FitOptions(screen="newton")
    with pytest.raises(ValueError, match="chunk_size"):
        fitting.FitOptions(chunk_size=0)
    log = fitting.synthesize(TRUE, tj.Wheel(0.09, 0.11), [0.1], [0.0], [40.0])
    with pytest.raises(TypeError, match="unexpected keyword argument.*max_iters"):
        fitting.fit_soil(log, max_iters=3)
    with pytest.raises(ValueError, match="progress"):
        fitting.fit_soil_batch([log], progress=print)


def test_rows_the_fitted_soil_cannot_carry_make_the_fit_unsuccessful():
    """A composite result carries the worst status of its parts (issue 14 #1)."""
    wheel = tj.Wheel(0.09, 0.11)
    # Default nodes: the synthetic log reuses wheel_forces' compiled kernel.
    log = fitting.synthesize(TRUE, wheel, [0.1, 0.2, 0.3, 0.4, 0.5], [0.0], [40.0], grid=False)
    load = np.array(log.load)
    load[3] = 5e3  # far beyond what h < r carries in this soil (~1 kN)
    res = fitting.fit_soil(log._replace(load=load), TRUE, ("c", "phi"), starts=1)
    assert res.failed_rows == 1
    assert res.status == tj.RESULTS.load_exceeds_capacity
    assert "sinkage solve failed on 1 rows" in res.message and "rows 3" in res.message


def test_synthesize_in_pieces_equals_one_call(monkeypatch):
    """Long synthetic logs are computed in pieces (bounded memory): same numbers."""
    from fitting import _synth  # private on purpose: shrink the piece size

    wheel = tj.Wheel(0.09, 0.11)
    args = (TRUE, wheel, [0.1, 0.3, 0.5], [0.0, 0.2], [40.0])
    whole = fitting.synthesize(*args, noise=0.02, seed=4, with_sinkage=True)
    monkeypatch.setattr(_synth, "_PIECE", 4)  # 6 rows: a piece of 4 and a padded one
    pieces = fitting.synthesize(*args, noise=0.02, seed=4, with_sinkage=True)
    for field in ("drawbar_pull", "side_force", "sinkage", "load", "slip"):
        np.testing.assert_array_equal(getattr(pieces, field), getattr(whole, field), field)
    with pytest.raises(RuntimeError, match=r"load_exceeds_capacity\) for load=50000.0 N.*row 5"):
        fitting.synthesize(
            TRUE, wheel, [0.1, 0.2, 0.3, 0.1, 0.2, 0.3], [0.0], [40.0] * 5 + [5e4], grid=False
        )


# ------------------------------------------------------------ extensions (issue 12)
