"""The soil-fit part of `benchmarks.bench_solvers`: terrajax's LM vs optimistix's.

The 200-row synthetic log of `bench_fit` (8 free parameters, start ~2x off),
the same residual vector for both candidates; see `benchmarks.bench_solvers`
for the protocol (cold compiles apart from runs, interleaved rounds).
"""

from __future__ import annotations

import math

import jax

from benchmarks._compare import compare

#: optimistix LM's rtol = atol: the loosest of 1e-10, 1e-8, 1e-6, 1e-5, 1e-4 whose
#: final cost on this log equals the 1e-10 run's to 1e-14 relative (measured: 65,
#: 52, 45, 41, 37 steps; cost 98.51600141607928, ...7926, ...9485, ...80336,
#: ...66459517; at 12 nodes per panel, the default before session 11).
LM_OPTX_TOL = 1e-8


def soil_fit(quick: bool, budget_s: float) -> dict:
    """The 200-row soil fit: `tj.solvers.levenberg_marquardt` vs optimistix's LM."""
    import jax.numpy as jnp
    import optimistix as optx

    import fitting
    import terrajax as tj

    from benchmarks.bench_fit import FREE, _problem

    _, wheel, logs, start = _problem(1)
    log = logs[0]
    sc = fitting.residual_scales(log)
    data = {
        k: jnp.asarray(v)
        for k, v in dict(
            load=log.load,
            slip=log.slip,
            angle=log.slip_angle,
            dp=log.drawbar_pull,
            sf=log.side_force,
            dp_scale=sc.drawbar_pull,
            sf_scale=sc.side_force,
        ).items()
    }
    # The transforms of bench_fit's SciPy baseline: phi logistic on (0, pi/2), others log.
    u0 = jnp.asarray(
        [
            math.log(float(start.phi) / (0.5 * math.pi - float(start.phi)))
            if f == "phi"
            else math.log(float(getattr(start, f)))
            for f in FREE
        ]
    )

    def residuals(u):
        soil = start.replace(
            **{
                f: 0.5 * math.pi * jax.nn.sigmoid(v) if f == "phi" else jnp.exp(v)
                for f, v in zip(FREE, u, strict=True)
            }
        )
        out = tj.kernels.wheel_forces(soil, wheel, data["load"], data["slip"], data["angle"])
        return jnp.concatenate(
            [
                (out.drawbar_pull - data["dp"]) / data["dp_scale"],
                (out.side_force - data["sf"]) / data["sf_scale"],
            ]
        )

    def ours():
        def solve(u0):
            sol = tj.solvers.levenberg_marquardt(
                tj.solvers.residual_normal_equations(residuals),
                u0,
                max_steps=100,
                ftol=1e-12,
                xtol=1e-11,
                gtol=1e-10,
            )
            return sol.x, sol.cost, sol.steps, sol.status

        return solve

    def theirs():
        def solve(u0):
            solver = optx.LevenbergMarquardt(rtol=LM_OPTX_TOL, atol=LM_OPTX_TOL)
            sol = optx.least_squares(
                lambda u, _: residuals(u), solver, u0, max_steps=100, throw=False
            )
            r = residuals(sol.value)
            return sol.value, 0.5 * jnp.sum(r * r), sol.stats["num_steps"], sol.result._value

        return solve

    out, res = compare(
        f"soil fit ({int(log.n_rows)} rows, {len(FREE)} free, LM): optimistix / terrajax",
        {"terrajax levenberg_marquardt": ours, "optimistix LevenbergMarquardt": theirs},
        (u0,),
        quick,
        budget_s,
        "terrajax levenberg_marquardt",
    )
    for k, (u, cost, steps, status) in res.items():
        out["candidates"][k].update(
            cost=float(cost), steps=int(steps), status=int(status), u=[float(v) for v in u]
        )
    (ua, ca, *_), (ub, cb, *_) = res.values()
    out["max_abs_u_difference"] = float(jnp.max(jnp.abs(ua - ub)))
    out["cost_difference"] = float(cb - ca)
    out["rows"] = int(log.n_rows)
    print(
        "  final cost: "
        + ", ".join(
            f"{k} {c['cost']:.16g} ({c['steps']} steps, status {c['status']})"
            for k, c in out["candidates"].items()
        )
        + f"; max |u difference| {out['max_abs_u_difference']:.1e} (log-parameters)"
    )
    return out
