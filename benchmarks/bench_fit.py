"""Benchmark: soil identification with fitting.fit_soil vs scipy.optimize.least_squares.

Three parts, each with compile and run reported apart (compile = first call
minus a warm call of the same shape):

* ``speed``: one 200-row synthetic log (one wheel r = 0.09 m, b = 0.11 m;
  10 slips x 10 slip angles x 2 loads; 2 % noise), 8 free parameters (c,
  phi, K = kphi with kc = 0, n, kx0, kx1, ky0, ky1), start a factor ~2 away
  from the truth. `fit_soil` with 1 start and with the default 4 starts, and
  a `fit_soil_batch` of 100 such logs (``--quick``: 20), against SciPy
  `least_squares` on the same log, weights, transformed parameters and start,
  with the vectorised NumPy model of `benchmarks.baselines.numpy_wheel_forces`
  and a finite-difference Jacobian ('2-point', what one writes without
  automatic differentiation). Issue 10 targets: one fit <= 0.2 s after
  compile, >= 20x SciPy at the same final cost, 100-log batch <= 10 s.
* ``jacobian``: one chunk's Jacobian by `jax.jacfwd` (what the fit uses)
  against `jax.linearize` + `vmap` of the linear map.
* ``memory`` (`benchmarks.bench_fit_memory`): 1e3, 1e4 and 1e5-row logs,
  each fitted in a fresh process (peak RSS from `getrusage`), 1 start and a
  fixed number of iterations (``--iters``, default 2; compile = a
  1-iteration first call minus one iteration) so that the time per iteration and the memory
  bound are measured without waiting for convergence. Issue 14 target: a
  100,000-row log within 1.5 GB peak RSS.

* ``polish``: the real CMU smooth-wheel log with braking (81 rows, 9 free
  parameters, n fixed, rows weighted equally), the default fit (128 Halton
  starts screened, the best 16 polished to completion, up to 400 iterations
  each, front_bulldozing boxed) against the scheme of session 4 (16 sign
  starts, only the best screened one polished, 100 iterations, unboxed),
  alternately in one process after one warm-up call each; time, iterations
  and RMS error.

Run: ``PYTHONPATH=. python3 benchmarks/bench_fit.py [--quick]
[--part speed|jacobian|memory|polish]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
import warnings

import jax
import numpy as np

from benchmarks.bench_fit_memory import memory

FREE = ("c", "phi", "kphi", "n", "kx0", "kx1", "ky0", "ky1")


def _problem(n_logs: int, slips=None, angles=None, loads=(40.0, 70.0)):
    import fitting
    import terrajax as tj

    true = tj.soils.get("ishigami2006-regolith").replace(kc=0.0, kphi=814e3 + 1.37e3 / 0.11)
    wheel = tj.Wheel(0.09, 0.11)
    slips = np.linspace(0.0, 0.8, 10) if slips is None else slips
    angles = np.deg2rad(np.linspace(0.0, 30.0, 10)) if angles is None else angles
    logs = [
        fitting.synthesize(true, wheel, slips, angles, list(loads), noise=0.02, seed=s)
        for s in range(n_logs)
    ]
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

    def unpack(u):
        soil = dict(base)
        for f, v in zip(FREE, u, strict=True):
            soil[f] = (0.5 * math.pi / (1.0 + math.exp(-v))) if f == "phi" else math.exp(v)
        return soil

    def residuals(u):
        out = numpy_wheel_forces(
            unpack(u), wheel.radius, wheel.width, log.load, log.slip, log.slip_angle
        )
        r = np.concatenate(
            [
                (out["drawbar_pull"] - log.drawbar_pull) / sc.drawbar_pull,
                (out["side_force"] - log.side_force) / sc.side_force,
            ]
        )
        return np.where(np.isfinite(r), r, 1e6)

    u0 = np.array(
        [
            math.log(base[f] / (0.5 * math.pi - base[f])) if f == "phi" else math.log(base[f])
            for f in FREE
        ]
    )
    res = least_squares(
        residuals,
        u0,
        method="trf",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=2000,
    )
    return res, unpack(res.x)


def _timed(fn, repeats):
    """(first-call seconds, median warm seconds, last result)."""
    t = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), out


def speed(quick: bool = False) -> dict:
    """One fit, multistart fit, batch fit and SciPy on the 200-row log."""
    import fitting

    repeats = 2 if quick else 5
    n_batch = 20 if quick else 100
    n_scipy = 1 if quick else 3
    warnings.simplefilter("ignore")
    with jax.enable_x64(True):
        true, wheel, logs, start = _problem(max(n_batch, n_scipy))
        log = logs[0]
        kw = dict(initial=start, free=FREE)
        first1, t1, res1 = _timed(lambda: fitting.fit_soil(log, starts=1, **kw), repeats)
        first4, t4, res4 = _timed(lambda: fitting.fit_soil(log, **kw), repeats)
        # lanes=1: logs one after another in the compiled call (the CPU default)
        firstb, tb, batch = _timed(
            lambda: fitting.fit_soil_batch(logs[:n_batch], starts=1, **kw), 1
        )
    scipy_times, scipy_costs, nfev = [], [], []
    for k in range(n_scipy):
        t = time.perf_counter()
        sres, _ = _scipy_fit(logs[k], start, wheel)
        scipy_times.append(time.perf_counter() - t)
        scipy_costs.append(float(sres.cost))
        nfev.append(int(sres.nfev))
    t_scipy = statistics.median(scipy_times)
    out = dict(
        rows=int(log.n_rows),
        free=len(FREE),
        single_compile_s=first1 - t1,
        single_fit_s=t1,
        single_iterations=res1.iterations,
        single_cost=res1.cost,
        single_status=res1.status,
        multistart_iterations=res4.iterations,
        batch_iterations=[r.iterations for r in batch],
        multistart_compile_s=first4 - t4,
        multistart_fit_s=t4,
        multistart_cost=res4.cost,
        scipy_fit_s=t_scipy,
        scipy_cost=scipy_costs[0],
        scipy_nfev=nfev,
        speedup_single=t_scipy / t1,
        speedup_multistart=t_scipy / t4,
        batch_logs=n_batch,
        batch_first_call_s=firstb,
        batch_s=tb,
        batch_compile_s=firstb - tb,
        batch_per_log_s=tb / n_batch,
        speedup_batch=t_scipy * n_batch / tb,
        cost_jax_minus_scipy=[
            r.cost - s for r, s in zip(batch[:n_scipy], scipy_costs, strict=True)
        ],
        max_rel_param_diff_vs_truth=max(abs(res1.values[f] / getattr(true, f) - 1) for f in FREE),
    )
    print(
        f"fit benchmark: {out['rows']} rows, {out['free']} free parameters "
        f"(medians of {repeats} repeats, CPU, {os.cpu_count()} cores)"
    )
    print(f"  {'method':44s} {'compile s':>9s} {'run s':>9s} {'cost':>12s} {'speed-up':>9s}")
    print(
        f"  {'scipy least_squares (NumPy model, FD jac)':44s} {'':9s} {t_scipy:9.3f} "
        f"{scipy_costs[0]:12.6f} {1.0:9.1f}  ({nfev[0]} evaluations)"
    )
    print(
        f"  {'fit_soil, 1 start':44s} {out['single_compile_s']:9.1f} {t1:9.3f} "
        f"{res1.cost:12.6f} {out['speedup_single']:9.1f}  ({res1.iterations} iterations)"
    )
    print(
        f"  {'fit_soil, 4 starts (default)':44s} {out['multistart_compile_s']:9.1f} "
        f"{t4:9.3f} {res4.cost:12.6f} {out['speedup_multistart']:9.1f}  "
        f"(4 x {6} screening + {res4.iterations} iterations)"
    )
    print(
        f"  {f'fit_soil_batch, {n_batch} logs, one call':44s} {out['batch_compile_s']:9.1f} "
        f"{tb:9.3f} {'':12s} {out['speedup_batch']:9.1f}  (vs {n_batch} x scipy; "
        f"{sum(out['batch_iterations'])} iterations in all)"
    )
    print(
        "  cost JAX - SciPy per log: " + ", ".join(f"{d:.2e}" for d in out["cost_jax_minus_scipy"])
    )
    return out


def jacobian(quick: bool = False) -> dict:
    """Per-chunk Jacobian: jacfwd (used) vs linearize + vmap, on the 200-row log."""
    import jax.numpy as jnp

    import terrajax as tj

    # fitting's private chunked model on purpose: this measures the design
    # choice inside it (jacfwd vs linearize+vmap), which no public call exposes.
    from fitting import _core, _rows, _transforms

    warnings.simplefilter("ignore")
    with jax.enable_x64(True):
        true, _, logs, start = _problem(1)
        rows = _rows.joint_rows(logs, 0.02)
        length, chunk = _rows.bucket(rows.slip.shape[0], 256)
        rows = _rows.Rows(*(jnp.asarray(f) for f in _rows.pad_rows(rows, length)))
        spec = _transforms.Spec(FREE, tuple("phi" if f == "phi" else "log" for f in FREE))
        cfg = _core.Config(spec, 16, "lm", 0, chunk, False)
        u = jnp.asarray(
            [
                _transforms.inverse(k, float(getattr(start, f)), 1.0, 0.4, f)
                for f, k in zip(spec.free, spec.kinds, strict=True)
            ]
        )
        scales = jnp.ones(len(FREE))

        def resid(v):
            soil = _transforms.unpack(spec, v, scales, true)
            pred, _ = _core._model(soil, rows, tj.EARTH, cfg.nodes)
            return jnp.where(rows.weight > 0, (pred - rows.measured) * rows.weight, 0.0).ravel()

        def lin(v):
            y, f = jax.linearize(resid, v)
            return y, jax.vmap(f, out_axes=1)(jnp.eye(v.shape[0]))

        out = {}
        for name, fn in (
            ("primal", tj.jit(resid)),
            ("jacfwd", tj.jit(jax.jacfwd(resid))),
            ("linearize_vmap", tj.jit(lin)),
        ):
            first, warm, _ = _timed(lambda fn=fn: jax.block_until_ready(fn(u)), 3 if quick else 10)
            out[name] = dict(compile_s=first - warm, run_s=warm)
    print(f"jacobian of one {chunk}-row chunk, {len(FREE)} parameters:")
    for k, v in out.items():
        print(f"  {k:16s} compile {v['compile_s']:6.1f} s  run {v['run_s'] * 1e3:8.2f} ms")
    return out


def polish(quick: bool = False) -> dict:
    """Default multi-start fit vs the previous scheme on the CMU braking log."""
    jax.config.update("jax_enable_x64", True)
    import fitting
    import terrajax as tj

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fitting.DomainWarning)
        log = fitting.load_log(fitting.builtin_log("cmu_k10mini/smooth"))
    log = fitting.select(log, slip_min=-1.0, max_slip_angle=math.radians(30))
    cases = {
        "previous (16 sign starts, polish=1, max_iter=100, unboxed)": dict(
            starts=16, design="sign", screen_iter=6, polish=1, max_iter=100, bounds={}
        ),
        "default (128 Halton starts, the best 16 polished, max_iter=400, boxed)": {},
    }
    results, calls = {}, {}
    for name, kw in cases.items():

        def call(kw=kw, name=name):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", fitting.IdentifiabilityWarning)
                res = fitting.fit_soil(log, fixed={"n": 1.0}, rel_floor=0.3, **kw)
            out = tj.wheel_forces(
                res.soil, log.wheel, log.load, log.slip, log.slip_angle, throw=False
            )
            err = (np.asarray(out.drawbar_pull) - np.asarray(log.drawbar_pull)) / np.asarray(
                log.load
            )
            results[name] = dict(
                iterations=int(res.iterations),
                cost=float(res.cost),
                rms_pct=float(100 * np.sqrt(np.mean(err**2))),
            )

        call()  # compile
        calls[name] = call
    from benchmarks._common import interleaved

    times = interleaved(calls, 2 if quick else 5)
    rows = [dict(case=k, median_s=times[k]["median"], **results[k]) for k in cases]
    for r in rows:
        print(
            f"{r['case']}: {r['median_s']:.2f} s, {r['iterations']} iterations (final run), "
            f"cost {r['cost']:.4g}, RMS {r['rms_pct']:.1f} % of load"
        )
    return dict(rows=rows)


def run(quick: bool = False) -> dict:
    """Every part (used by `python -m benchmarks`)."""
    return dict(speed=speed(quick), jacobian=jacobian(quick), memory=memory(quick))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--part", choices=("speed", "jacobian", "memory", "polish", "all"), default="all"
    )
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--sizes", help="comma-separated row counts for --part memory")
    ap.add_argument("--json", help="write the measurements here")
    a = ap.parse_args()
    if a.part == "all":
        result = run(a.quick)
    elif a.part == "memory":
        sizes = None if a.sizes is None else [int(x) for x in a.sizes.split(",")]
        result = memory(a.quick, a.iters, a.chunk, sizes)
    else:
        result = globals()[a.part](a.quick)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=2, default=float)
