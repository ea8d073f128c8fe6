"""The compiled core of a fit: chunked normal equations, LM, covariance.

The objective is ``0.5 * sum(r_i**2)``, ``r_i = (model_i - measured_i) *
weight_i``. It is handed to `terrajax.solvers.levenberg_marquardt` in
normal-equation form: the rows are cut into equal chunks, and for each chunk
the Jacobian (forward mode, `jax.jacfwd`, through the implicitly
differentiated sinkage solve; p tangents for p free parameters) is formed
and reduced at once to J^T J (p x p) and J^T r (p,) inside a `lax.scan`.
Memory therefore grows with the chunk, never with the log, and the model is
traced once per compiled function (screening of several starts and the final
polish share one `while_loop`).

The Gauss-Newton information J^T J at the optimum gives the covariance,
mapped to physical units through the transform Jacobian and scaled by the
reduced chi-square unless the sigmas are absolute (Bard 1974, ch. 7).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

import terrajax as tj
from terrajax.kernels import wheel_forces as _wheel_forces  # validation-free, traceable
from terrajax.solvers import levenberg_marquardt

from ._rows import Rows
from ._transforms import Spec, physical, unpack

__all__ = [
    "Config",
    "Controls",
    "fit_core_jit",
    "fit_batch",
    "fit_batch_jit",
    "normal_equations",
    "set_progress",
]


class Config(NamedTuple):
    """Static part of a fit (a change compiles a new function)."""

    spec: Spec
    nodes: int
    screen: str
    lbfgs_steps: int  # screening iterations of the L-BFGS screen (a scan length)
    chunk: int  # rows per chunk; the padded row count is a multiple
    has_progress: bool


class Controls(NamedTuple):
    """Traced part of a fit: changing these does not recompile."""

    screen_iter: Any
    max_iter: Any
    ftol: Any
    xtol: Any
    gtol: Any
    absolute_sigma: Any
    polish: Any  # screened starts run to completion (the best final cost wins)


# The user's progress callback, looked up at run time by a fixed trampoline so
# that a new callback (the CLI makes one per call) does not recompile the fit.
_PROGRESS: list[Callable | None] = [None]
# The job (screening run j < k, or polish run) the compiled loop is in; set by an
# ordered host callback before each run, read by the trampoline.
_JOB: list[int] = [0]


def set_progress(fn: Callable | None) -> None:
    """Installs the callback that compiled fits with `has_progress` call."""
    _PROGRESS[0] = fn


def _mark_job(job):
    _JOB[0] = int(job)


def _trampoline(it, cost, n_screen):
    fn = _PROGRESS[0]
    if fn is not None and _JOB[0] >= int(n_screen):  # polish runs only
        fn(int(it), float(cost))


def _model(soil, rows: Rows, gravity, nodes):
    """Model (C, 4) and kernel status (C,) of a chunk; one scalar state per call."""

    def one(radius, width, grouser_height, load, slip, slip_angle):
        # The grouser count enters no force (see tj.Wheel): only the height travels.
        wheel = tj.Wheel(radius=radius, width=width, grouser_height=grouser_height)
        out = _wheel_forces(soil, wheel, load, slip, slip_angle, gravity, nodes)
        return jnp.stack([out.drawbar_pull, out.side_force, out.torque, out.sinkage]), out.status

    return jax.vmap(one)(
        rows.radius, rows.width, rows.grouser_height, rows.load, rows.slip, rows.slip_angle
    )


def _chunk_equations(u, scales, base, rows: Rows, gravity, cfg: Config):
    """(cost, J^T r, J^T J, (model, status)) of one chunk of rows."""

    def residuals(v):
        soil = unpack(cfg.spec, v, scales, base)
        pred, status = _model(soil, rows, gravity, cfg.nodes)
        # where() keeps unused (possibly NaN) entries out of values and tangents.
        r = jnp.where(rows.weight > 0, (pred - rows.measured) * rows.weight, 0.0)
        return r.ravel(), (r.ravel(), (pred, status))

    jac, (r, aux) = jax.jacfwd(residuals, has_aux=True)(u)
    return 0.5 * jnp.sum(r * r), jac.T @ r, jac.T @ jac, aux


def _chunks(rows: Rows, chunk: int) -> Rows:
    n = rows.slip.shape[0]
    return jax.tree_util.tree_map(lambda a: a.reshape((n // chunk, chunk) + a.shape[1:]), rows)


def normal_equations(u, scales, base, rows: Rows, gravity, cfg: Config):
    """(cost, J^T r, J^T J, (model (N, 4), status (N,))) summed over chunks.

    A non-finite cost (a NaN anywhere in a used residual) is returned as inf.
    """
    n = rows.slip.shape[0]
    if n == cfg.chunk:
        cost, g, a, aux = _chunk_equations(u, scales, base, rows, gravity, cfg)
    else:
        p = u.shape[0]

        def step(carry, rows_c):
            cost_c, g_c, a_c, aux_c = _chunk_equations(u, scales, base, rows_c, gravity, cfg)
            c, g, a = carry
            return (c + cost_c, g + g_c, a + a_c), aux_c

        zero = jnp.zeros((), u.dtype)
        (cost, g, a), (pred, status) = jax.lax.scan(
            step,
            (zero, jnp.zeros((p,), u.dtype), jnp.zeros((p, p), u.dtype)),
            _chunks(rows, cfg.chunk),
        )
        aux = (pred.reshape((n,) + pred.shape[2:]), status.reshape(n))
    return jnp.where(jnp.isfinite(cost), cost, jnp.inf), g, a, aux


def _lbfgs_screen(fn, u_starts, steps):
    """`steps` optax L-BFGS iterations from each start (vmapped); end points, costs.

    The cost carries a custom JVP, g.t with g = J^T r from the chunked normal
    equations, so the line search's gradients stay forward-mode and
    chunk-bounded instead of reverse-mode through every row.
    """

    @jax.custom_jvp
    def loss(u):
        return fn(u)[0]

    @loss.defjvp
    def _loss_jvp(primals, tangents):
        cost, g, _, _ = fn(primals[0])
        return cost, g @ tangents[0]

    opt = optax.lbfgs()

    def run(u0):
        def step(carry, _):
            u, st = carry
            value, grad, _, _ = fn(u)
            updates, st_new = opt.update(grad, st, u, value=value, grad=grad, value_fn=loss)
            u_new = optax.apply_updates(u, updates)
            ok = jnp.all(jnp.isfinite(u_new)) & jnp.isfinite(value)
            return (jnp.where(ok, u_new, u), st_new), value

        (u, _), _ = jax.lax.scan(step, (u0, opt.init(u0)), length=steps)
        return u

    ends = jax.vmap(run)(u_starts)
    return ends, jax.vmap(loss)(ends)


def _multistart(fn, u_starts, screen_x, screen_cost, n_screen, ctl: Controls, cfg: Config, carries):
    """Screen, then run the best `ctl.polish` screened starts to completion.

    One `lax.scan` over ``n_screen + k`` jobs, each a single-start
    Levenberg-Marquardt run (so the model is traced once): job j < n_screen
    screens start j for `ctl.screen_iter` iterations; the following jobs
    polish the screened end points in order of their screened cost, at most
    `ctl.max_iter` iterations each, and the lowest *final* cost wins (the
    best start after screening is often not the best at the end) among the
    runs whose end point `carries` (every row's sinkage solve succeeds: a
    lower cost with rows the wheel cannot carry is no answer), or among all
    runs when none does. Runs past
    `ctl.polish`, and of starts whose screening cost is not finite, get 0
    iterations (nothing is evaluated). When no start has a finite screened
    cost the first start is polished, which reports the failure.

    Returns:
        (LMSolution of the winning run, (k,) screened costs, (k,) final costs
        of the polished starts, NaN for the others).
    """
    k = u_starts.shape[0]
    has_progress = cfg.has_progress

    def run(x0, steps):
        return levenberg_marquardt(
            fn,
            x0,
            max_steps=steps,
            ftol=ctl.ftol,
            xtol=ctl.xtol,
            gtol=ctl.gtol,
            callback=(lambda s, i, c: _trampoline(i, c, n_screen)) if has_progress else None,
        )

    shapes = jax.eval_shape(run, u_starts[0], ctl.max_iter)
    best0 = jax.tree_util.tree_map(lambda t: jnp.zeros(t.shape, t.dtype), shapes)
    nan = jnp.full((k,), jnp.nan, u_starts.dtype)

    def job(carry, j):
        sx, sc, final, best, best_ok = carry
        screening = j < n_screen
        rank = jnp.clip(j - n_screen, 0, k - 1)
        order = jnp.argsort(jnp.where(jnp.isnan(sc), jnp.inf, sc))  # stable: ties keep order
        idx = order[rank]
        finite = jnp.isfinite(sc[idx])
        polish = (rank < ctl.polish) & ((rank == 0) | finite)
        x0 = jnp.where(
            screening, u_starts[jnp.minimum(j, k - 1)], jnp.where(finite, sx[idx], u_starts[0])
        )
        steps = jnp.where(screening, ctl.screen_iter, jnp.where(polish, ctl.max_iter, 0))
        if has_progress:
            jax.debug.callback(_mark_job, j, ordered=True)
        sol = run(x0, steps)
        js = jnp.minimum(j, k - 1)
        sx = jnp.where(screening, sx.at[js].set(sol.x), sx)
        sc = jnp.where(screening, sc.at[js].set(sol.cost), sc)
        final = jnp.where(~screening & polish, final.at[idx].set(sol.cost), final)
        ok = carries(sol)
        better = (ok & ~best_ok) | ((ok == best_ok) & (sol.cost < best.cost))
        take = ~screening & polish & ((rank == 0) | better)
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(take, a, b), sol, best)
        best_ok = jnp.where(take, ok, best_ok)
        return (sx, sc, final, best, best_ok), None

    (_, sc, final, best, _), _ = jax.lax.scan(
        job, (screen_x, screen_cost, nan, best0, jnp.array(False)), jnp.arange(n_screen + k)
    )
    return best, sc, final


def fit_core(u_starts, scales, base, rows: Rows, gravity, ctl: Controls, cfg: Config):
    """Screen every start, polish the best few, covariance at the optimum."""
    fn = lambda u: normal_equations(u, scales, base, rows, gravity, cfg)  # noqa: E731
    used = rows.weight[:, 0] > 0

    def carries(sol):
        return jnp.all(jnp.where(used, sol.aux[1] == 0, True)) & jnp.isfinite(sol.cost)

    k = u_starts.shape[0]
    if k == 1:
        callback = None
        if cfg.has_progress:
            callback = lambda s, i, c: _trampoline(i, c, 0)  # noqa: E731
        sol = levenberg_marquardt(
            fn,
            u_starts[0],
            max_steps=ctl.max_iter,
            ftol=ctl.ftol,
            xtol=ctl.xtol,
            gtol=ctl.gtol,
            callback=callback,
        )
        start_costs = final_costs = jnp.full((1,), jnp.nan, u_starts.dtype)
        final_costs = final_costs.at[0].set(sol.cost)
    elif cfg.screen == "lbfgs" and cfg.lbfgs_steps > 0:
        ends, costs = _lbfgs_screen(fn, u_starts, cfg.lbfgs_steps)
        costs = jnp.where(jnp.isnan(costs), jnp.inf, costs)
        sol, start_costs, final_costs = _multistart(fn, u_starts, ends, costs, 0, ctl, cfg, carries)
    else:
        inf = jnp.full((k,), jnp.inf, u_starts.dtype)
        sol, start_costs, final_costs = _multistart(
            fn, u_starts, u_starts, inf, k, ctl, cfg, carries
        )
        # No screening (screen_iter = 0): only the first start ran.
        start_costs = jnp.where(ctl.screen_iter > 0, start_costs, jnp.nan)
    u = sol.x
    m = jnp.sum(rows.weight > 0)
    p = u.shape[0]
    # Pseudo-inverse by eigen-decomposition: a rank-deficient direction gets
    # infinite variance instead of an arbitrary finite number.
    evals, evecs = jnp.linalg.eigh(sol.gn_matrix)
    ok = evals > 1e-10 * jnp.max(evals)
    inv_vals = jnp.where(ok, 1.0 / jnp.where(ok, evals, 1.0), 0.0)
    cov_u = (evecs * inv_vals) @ evecs.T
    # A parameter with weight in a null direction has unbounded variance;
    # the others keep their (pseudo-inverse) variance.
    null_weight = jnp.sum(jnp.where(ok, 0.0, evecs**2), axis=1)
    unidentified = null_weight > 1e-6
    chi2 = 2.0 * sol.cost
    dof = m - p
    s2 = jnp.where(ctl.absolute_sigma, 1.0, chi2 / jnp.maximum(dof, 1))
    tmat = jax.jacfwd(lambda v: physical(cfg.spec, v, scales, base))(u)
    cov_p = s2 * tmat @ cov_u @ tmat.T
    bad = (jnp.abs(tmat) @ unidentified.astype(tmat.dtype)) > 0
    cov_p = jnp.where(bad[:, None] | bad[None, :], jnp.nan, cov_p)
    cov_p = jnp.where(jnp.diag(bad), jnp.inf, cov_p)
    # A cost that never became finite has no meaningful curvature either.
    cov_p = jnp.where(jnp.isfinite(sol.cost), cov_p, jnp.nan)
    pred, status = sol.aux
    failed = (status != 0) & (rows.weight[:, 0] > 0)
    return dict(
        u=u,
        phys=physical(cfg.spec, u, scales, base),
        cov=cov_p,
        cost=sol.cost,
        chi2=chi2,
        m=m,
        iterations=sol.steps,
        status=sol.status,
        reason=sol.reason,
        start_costs=start_costs,
        final_costs=final_costs,
        pred=pred,
        failed=jnp.sum(failed),
        row_status=status,
        min_eig=evals[0],
        max_eig=evals[-1],
        soil=unpack(cfg.spec, u, scales, base),
    )


# Not latency-bound: on a rugged cost surface (the CMU braking log) the -O0
# program's rounding sends the fit to another basin (docs/fitting.md), and a
# fit must not depend on how many fits its process ran before.
fit_core_jit = tj.jit(fit_core, static_argnames="cfg")


def fit_batch(
    u_starts, scales, base, rows: Rows, gravity, ctl: Controls, cfg: Config, lanes: int | None = 1
):
    """`fit_core` over logs (leading axis of `u_starts` and `rows`).

    Args:
        lanes: Logs fitted in lockstep. A vmapped `while_loop` runs every
            lane until the slowest stops, so on a CPU, where lanes barely
            vectorise, one log after another (``lanes=1``, a `lax.map`) costs
            the sum of the logs' iterations instead of the maximum times the
            number of logs. ``None``: all logs at once (`vmap`), for
            accelerators; k > 1: `lax.map` over groups of k vmapped logs.
    """

    def one(us, rw):
        return fit_core(us, scales, base, rw, gravity, ctl, cfg)

    n = u_starts.shape[0]
    if lanes is None or lanes >= n:
        return jax.vmap(one)(u_starts, rows)
    return jax.lax.map(
        lambda a: one(*a), (u_starts, rows), batch_size=None if lanes <= 1 else int(lanes)
    )


fit_batch_jit = tj.jit(fit_batch, static_argnames=("cfg", "lanes"))
