"""Benchmark: terrajax's own solver layer vs optimistix (with lineax), side by side.

Issue 10 asks whether to keep `terrajax.solvers` or adopt optimistix. Three
problems the project solves, each with the same residual function, start,
bracket and tolerances for both candidates:

* ``operating_point``: the paper's rover (motor B, config A) crossing a 10 deg
  slope (heading 90 deg): the 2 x 2 force balance on (slip, body slip angle)
  from (0.1, 0), `tj.solvers.dense_newton` (bounds and 0.15 step cap as in
  the operating point) vs `optimistix.Newton` (same bounds as its
  lower/upper options; rtol = atol = 1e-10, the project's
  `residual_tolerance`). The residual is the operating point's own
  `balance_residual`.
* ``sinkage_root``: a batch of wheels, u = h / r with F_z(u r) / W - 1 = 0 on
  [1e-12, 1 - 1e-6] (the public kernel `tj.kernels.forces_at_sinkage`),
  `tj.solvers.bracketed_root` vs `optimistix.Bisection` (same bracket) and
  `optimistix.Newton` (from u = 0.2, clipped to the bracket), with
  `tj.solvers.dense_newton` (n = 1, same start and bounds) as the like for
  like of the last; bracket / step width 1e-10 in u, residual 1e-10.
* ``soil_fit``: the 200-row synthetic log of `bench_fit` (8 free parameters,
  start ~2x off), the same residual vector (drawbar pull and side force over
  `fitting.residual_scales`, public kernel `tj.kernels.wheel_forces`),
  `tj.solvers.levenberg_marquardt` at fitting's default tolerances
  (ftol 1e-12, xtol 1e-11, gtol 1e-10, 100 steps) vs
  `optimistix.LevenbergMarquardt` (rtol = atol = 1e-8, 100 steps: the two
  stop on different tests, and 1e-8 is the loosest that reaches the same
  final cost, see `benchmarks.bench_solvers_fit.LM_OPTX_TOL`); the final
  cost of both is reported so the comparison is at equal quality.

Compile is measured apart from run: `jax.jit(fn).lower(args)` (trace and
lower) and `.compile()` (XLA) are timed separately, each time on a freshly
built function after `jax.clear_caches()`, with JAX's persistent
compilation cache disabled for the whole benchmark, so no cache hides a
compile. Candidates are compiled and run interleaved (round-robin), and
ratios are optimistix / terrajax (> 1: terrajax faster), as the median of
the per-round ratios. Float64 throughout.

optimistix is not a runtime dependency (``pip install -e ".[bench]"``);
without it the benchmark prints a message and records itself as skipped.

``--quick`` runs the sinkage root only (one compile round, ~30 s here);
the full run, all three with three compile rounds each, takes ~8 minutes
on a 2-core CPU, nearly all of it compiling.

Run: ``PYTHONPATH=. python3 benchmarks/bench_solvers.py [--quick] [--part
operating_point,sinkage_root,soil_fit]`` or ``python -m benchmarks run
--only solvers``.
"""

from __future__ import annotations

import math
import sys
import warnings

import jax

from benchmarks._compare import compare, round_ratio
from benchmarks.bench_solvers_fit import soil_fit

RESIDUAL_TOL = 1e-10  # terrajax.solvers' residual_tolerance(float64)
ROOT_TOL = 1e-10  # bracket / step width of the scalar roots, in u = h / r
U_LO, U_HI = 1e-12, 1.0 - 1e-6
U_START = 0.2  # Newton's start in u (the bracket's candidates need none)


def _operating_point(quick: bool, budget_s: float) -> dict:
    import jax.numpy as jnp
    import optimistix as optx

    import terrajax as tj

    # The operating point's own residual: in `_force_balance.__all__` but not
    # re-exported by `terrajax`, so it is imported from its module.
    from terrajax._force_balance import balance_residual

    soil = tj.soils.get("ishigami2006-regolith")
    rover = tj.rovers.ishigami2006("B", "A")
    slope, heading = math.radians(10.0), math.radians(90.0)
    x0 = jnp.asarray([0.1, 0.0])
    lower, upper = jnp.asarray([-0.5, -1.3]), jnp.asarray([1.0, 1.3])

    def residual(x):
        return balance_residual(soil, rover, slope, heading, x[..., 0], x[..., 1])

    def ours():
        def solve(x0):
            res = tj.solvers.dense_newton(
                lambda x: (residual(x), None),
                x0,
                lower=lower,
                upper=upper,
                max_step=(0.15, 0.15),
                tol=RESIDUAL_TOL,
            )
            return res.x, res.steps, res.status

        return solve

    def theirs():
        def solve(x0):
            sol = optx.root_find(
                lambda x, _: residual(x),
                optx.Newton(rtol=RESIDUAL_TOL, atol=RESIDUAL_TOL),
                x0,
                options=dict(lower=lower, upper=upper),
                max_steps=30,
                throw=False,
            )
            return sol.value, sol.stats["num_steps"], sol.result._value

        return solve

    out, res = compare(
        "operating point (2x2 dense Newton, 4 wheels): optimistix / terrajax",
        {"terrajax dense_newton": ours, "optimistix Newton": theirs},
        (x0,),
        quick,
        budget_s,
        "terrajax dense_newton",
    )
    xs = {k: jnp.asarray(v[0]) for k, v in res.items()}
    for k, (x, steps, status) in res.items():
        out["candidates"][k].update(
            x=[float(v) for v in x],
            steps=int(steps),
            status=int(status),
            max_abs_residual=float(jnp.max(jnp.abs(residual(x)))),
        )
    a, b = xs.values()
    out["max_abs_x_difference"] = float(jnp.max(jnp.abs(a - b)))
    print(
        f"  solution (slip, beta_v): {[f'{v:.12g}' for v in a]}; |difference| "
        f"{out['max_abs_x_difference']:.1e}; steps "
        f"{[c['steps'] for c in out['candidates'].values()]}; max |residual| "
        + str([f"{c['max_abs_residual']:.1e}" for c in out["candidates"].values()])
    )
    return out


def _sinkage_root(quick: bool, budget_s: float) -> dict:
    import jax.numpy as jnp
    import optimistix as optx

    import terrajax as tj

    soil = tj.soils.get("ishigami2006-regolith")
    wheel = tj.Wheel(0.09, 0.11)
    n = 64 if quick else 256
    rng = jax.random.split(jax.random.PRNGKey(0), 3)
    loads = jax.random.uniform(rng[0], (n,), minval=10.0, maxval=80.0)
    slips = jax.random.uniform(rng[1], (n,), minval=-0.5, maxval=0.9)
    angles = jax.random.uniform(rng[2], (n,), minval=-0.5, maxval=0.5)

    def g(u, load, slip, angle):
        return (
            tj.kernels.forces_at_sinkage(soil, wheel, u * wheel.radius, slip, angle).normal_force
            / load
            - 1.0
        )

    def ours():
        def solve(load, slip, angle):
            res = tj.solvers.bracketed_root(
                lambda u: g(u, load, slip, angle),
                jnp.full_like(load, U_LO),
                jnp.full_like(load, U_HI),
                tol=ROOT_TOL,
                max_steps=100,
            )
            return res.root, res.status

        return solve

    def optx_solver(solver, y0):
        def build():
            def one(load, slip, angle):
                sol = optx.root_find(
                    lambda u, _: g(u, load, slip, angle),
                    solver,
                    y0,
                    options=dict(lower=U_LO, upper=U_HI),
                    max_steps=100,
                    throw=False,
                )
                return sol.value, sol.result._value

            return jax.vmap(one)

        return build

    def ours_newton():
        def solve(load, slip, angle):
            def f(u):
                return g(u[..., 0], load, slip, angle)[..., None], None

            res = tj.solvers.dense_newton(
                f,
                jnp.full(load.shape + (1,), U_START),
                lower=U_LO,
                upper=U_HI,
                max_step=(1.0,),
                tol=RESIDUAL_TOL,
                max_steps=100,
            )
            return res.x[..., 0], res.status

        return solve

    bisection = optx_solver(optx.Bisection(rtol=ROOT_TOL, atol=ROOT_TOL), 0.5 * (U_LO + U_HI))
    newton = optx_solver(optx.Newton(rtol=ROOT_TOL, atol=ROOT_TOL), U_START)
    out, res = compare(
        f"scalar bracketed root (sinkage of {n} wheels): optimistix / terrajax",
        {
            "terrajax bracketed_root": ours,
            "optimistix Bisection": bisection,
            "terrajax dense_newton": ours_newton,
            "optimistix Newton": newton,
        },
        (loads, slips, angles),
        quick,
        budget_s,
        "terrajax bracketed_root",
    )
    base = res["terrajax bracketed_root"][0]
    for k, (u, status) in res.items():
        out["candidates"][k].update(
            max_abs_residual=float(jnp.max(jnp.abs(g(u, loads, slips, angles)))),
            failed=int(jnp.sum(status != 0)),
            max_abs_u_difference=float(jnp.max(jnp.abs(u - base))),
        )
    out["states"] = n
    # Like for like: optimistix Newton against terrajax's Newton, per round.
    nt = out["candidates"]["terrajax dense_newton"]["run_s"]["times"]
    no = out["candidates"]["optimistix Newton"]
    no["run_ratio_vs_dense_newton"] = round_ratio(no["run_s"]["times"], nt)
    ct = [
        out["candidates"][k]["total_compile_s"]["times"]
        for k in ("optimistix Newton", "terrajax dense_newton")
    ]
    no["compile_ratio_vs_dense_newton"] = round_ratio(*ct)
    print(
        "  max |F_z/W - 1|: "
        + ", ".join(f"{k} {c['max_abs_residual']:.1e}" for k, c in out["candidates"].items())
        + "; max |u - u_terrajax|: "
        + ", ".join(
            f"{k} {c['max_abs_u_difference']:.1e}"
            for k, c in out["candidates"].items()
            if k != "terrajax bracketed_root"
        )
    )
    print(
        f"  optimistix Newton / terrajax dense_newton: compile "
        f"{no['compile_ratio_vs_dense_newton']:.2f}, run {no['run_ratio_vs_dense_newton']:.2f}"
    )
    return out


PARTS = ("operating_point", "sinkage_root", "soil_fit")


def run(quick: bool = False, budget_s: float = 90.0, parts=None) -> dict:
    """Compare the candidates on `parts` (default: all; ``quick``: the sinkage root only).

    Args:
        quick: One cold compile per candidate, few run repeats, 64 wheels; and
            only ``sinkage_root`` unless `parts` says otherwise (the other two
            compile for 20-30 s per candidate on a 2-core CPU).
        budget_s: Time budget of all the run-time repeats together, s.
        parts: Subset of `PARTS`.

    Returns:
        dict of environment and one entry per part, or {"skipped": why}
        when optimistix or lineax cannot be imported.
    """
    try:
        import lineax  # noqa: F401
        import optimistix
    except ImportError as e:
        msg = (
            f"optimistix/lineax not importable ({e}); install the 'bench' extra "
            "(pip install -e '.[bench]') to compare solvers"
        )
        print(f"\nsolvers: skipped: {msg}")
        return {"skipped": msg}
    parts = (("sinkage_root",) if quick else PARTS) if parts is None else tuple(parts)
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown parts {sorted(unknown)}; choose from {PARTS}")
    x64 = jax.config.jax_enable_x64
    cache = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)
    out = {
        "optimistix": optimistix.__version__,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "persistent_cache": False,
        "quick": quick,
        "compile_rounds": 1 if quick else 3,
    }
    table = dict(operating_point=_operating_point, sinkage_root=_sinkage_root, soil_fit=soil_fit)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for name in parts:
                out[name] = table[name](quick, budget_s / len(parts))
    finally:
        jax.config.update("jax_enable_x64", x64)
        jax.config.update("jax_enable_compilation_cache", cache)
    print(
        f"(compile = trace+lower + XLA from cold caches, {out['compile_rounds']} "
        f"round(s) each; run = median compiled call; x = optimistix / terrajax, median "
        f"of per-round ratios; {out['device']})"
    )
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    picked = args[args.index("--part") + 1].split(",") if "--part" in args else None
    run(quick="--quick" in args, parts=picked)
