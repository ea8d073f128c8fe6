"""Benchmark: soil identification with fitting.fit_soil vs scipy.optimize.least_squares.

Same model (SPEC §2-§5), same data, same weights, same transformed parameter
space and same start on both sides; the SciPy route uses the vectorised NumPy
model of `benchmarks.baselines.numpy_wheel_forces` with a finite-difference
Jacobian (least_squares' default '2-point'), which is what one would write
without automatic differentiation.

Data: a 126-row synthetic log (one wheel r = 0.09 m, b = 0.11 m; 9 slips x 7
slip angles x 2 loads; 2 % noise), 8 free parameters (c, phi, K = kphi with
kc = 0, n, kx0, kx1, ky0, ky1), start a factor ~2 away from the truth.

Run: ``PYTHONPATH=. python3 benchmarks/bench_fit.py [--quick]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import jax
import numpy as np

FREE = ("c", "phi", "kphi", "n", "kx0", "kx1", "ky0", "ky1")


def _problem(n_logs: int):
    import fitting
    import terrajax as tj

    true = tj.soils.get("ishigami2006-regolith").replace(kc=0.0, kphi=814e3 + 1.37e3 / 0.11)
    wheel = tj.Wheel(0.09, 0.11)
    slips = np.linspace(0.0, 0.8, 9)
    angles = np.deg2rad(np.arange(0.0, 31.0, 5.0))
    logs = [fitting.synthesize(true, wheel, slips, angles, [40.0, 70.0], noise=0.02, seed=s)
            for s in range(n_logs)]
    factors = dict(c=0.5, phi=0.75, kphi=2.0, n=0.6, kx0=2.0, kx1=0.5, ky0=2.0, ky1=0.5)
    start = true.replace(**{k: getattr(true, k) * f for k, f in factors.items()})
    return true, wheel, logs, start


def _scipy_fit(log, start, wheel):
    """least_squares (trf, 2-point FD Jacobian) on the NumPy model, same transforms."""
    from scipy.optimize import least_squares

    import fitting
    from benchmarks.baselines import numpy_wheel_forces

    sc = fitting.residual_scales(log)
    base = {k: float(v) for k, v in start.as_dict().items()}
    log_fields = [f for f in FREE if f != "phi"]

    def unpack(u):
        soil = dict(base)
        for f, v in zip(FREE, u):
            soil[f] = (0.5 * math.pi / (1.0 + math.exp(-v))) if f == "phi" else math.exp(v)
        return soil

    def residuals(u):
        out = numpy_wheel_forces(unpack(u), wheel.radius, wheel.width, log.load, log.slip,
                                 log.slip_angle)
        r = np.concatenate([(out["drawbar_pull"] - log.drawbar_pull) / sc.drawbar_pull,
                            (out["side_force"] - log.side_force) / sc.side_force])
        return np.where(np.isfinite(r), r, 1e6)

    u0 = np.array([math.log(base[f] / (0.5 * math.pi - base[f])) if f == "phi"
                   else math.log(base[f]) for f in FREE])
    assert set(log_fields) | {"phi"} == set(FREE)
    res = least_squares(residuals, u0, method="trf", x_scale="jac", xtol=1e-12, ftol=1e-12,
                        gtol=1e-12, max_nfev=2000)
    return res, unpack(res.x)


def _median_time(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def run(quick: bool = False) -> dict:
    """Run the benchmark, print a table, return the measurements (seconds, ratios)."""
    import fitting

    repeats = 3 if quick else 5
    n_batch = 20 if quick else 100
    n_scipy = 1 if quick else 3
    with jax.enable_x64(True):
        true, wheel, logs, start = _problem(max(n_batch, n_scipy))
        log = logs[0]
        kw = dict(initial=start, free=FREE)

        t = time.perf_counter()
        fitting.fit_soil(log, starts=1, **kw)
        compile_single = time.perf_counter() - t
        t_single, res1 = _median_time(lambda: fitting.fit_soil(log, starts=1, **kw), repeats)
        fitting.fit_soil(log, **kw)
        t_multi, res4 = _median_time(lambda: fitting.fit_soil(log, **kw), repeats)

        t = time.perf_counter()
        fitting.fit_soil_batch(logs[:n_batch], starts=1, **kw)
        compile_batch = time.perf_counter() - t
        t_batch, batch = _median_time(
            lambda: fitting.fit_soil_batch(logs[:n_batch], starts=1, **kw), 1 if not quick else 1)

    scipy_times, scipy_costs = [], []
    for k in range(n_scipy):
        t = time.perf_counter()
        sres, _ = _scipy_fit(logs[k], start, wheel)
        scipy_times.append(time.perf_counter() - t)
        scipy_costs.append(float(sres.cost))
    t_scipy = statistics.median(scipy_times)
    jax_costs = [r.cost for r in batch[:n_scipy]]
    out = dict(
        rows=int(log.n_rows), free=len(FREE), compile_single_s=compile_single,
        single_fit_s=t_single, single_fit_iterations=res1.iterations, single_fit_cost=res1.cost,
        multistart_fit_s=t_multi, multistart_cost=res4.cost,
        scipy_fit_s=t_scipy, scipy_cost=scipy_costs[0], scipy_nfev=int(sres.nfev),
        speedup_single=t_scipy / t_single, speedup_multistart=t_scipy / t_multi,
        batch_logs=n_batch, compile_batch_s=compile_batch, batch_s=t_batch,
        batch_per_log_s=t_batch / n_batch,
        scipy_batch_estimate_s=t_scipy * n_batch, speedup_batch=t_scipy * n_batch / t_batch,
        cost_jax_minus_scipy=[j - s for j, s in zip(jax_costs, scipy_costs)],
        max_rel_param_diff_vs_truth=max(abs(res1.values[f] / getattr(true, f) - 1) for f in FREE),
    )
    print(f"fit benchmark: {out['rows']} rows, {out['free']} free parameters "
          f"(medians of {repeats} repeats, CPU)")
    print(f"  {'method':44s} {'time s':>9s} {'cost':>12s} {'speed-up':>9s}")
    print(f"  {'scipy least_squares (NumPy model, FD jac)':44s} {t_scipy:9.3f} "
          f"{scipy_costs[0]:12.6f} {1.0:9.1f}")
    print(f"  {'fit_soil, 1 start (LM, exact jac)':44s} {t_single:9.3f} {res1.cost:12.6f} "
          f"{out['speedup_single']:9.1f}")
    print(f"  {'fit_soil, 4 starts (default)':44s} {t_multi:9.3f} {res4.cost:12.6f} "
          f"{out['speedup_multistart']:9.1f}")
    print(f"  {f'fit_soil_batch, {n_batch} logs, one call':44s} {t_batch:9.3f} "
          f"{'':12s} {out['speedup_batch']:9.1f}  (vs {n_batch} x scipy)")
    print(f"  compile: single {compile_single:.1f} s, batch {compile_batch:.1f} s; "
          f"cost JAX - SciPy on {n_scipy} logs: "
          + ", ".join(f"{d:.2e}" for d in out["cost_jax_minus_scipy"]))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    run(quick=ap.parse_args().quick)
