"""Soil identification: weighted least squares on single-wheel logs.

The fit minimises ``0.5 * sum(r_i**2)`` with ``r_i = (model_i - measured_i) /
sigma_i`` over drawbar pull and side force (and torque / sinkage when a log
has them), sigma from :func:`fitting.residual_scales`. Parameters live in a
transformed space where the problem is well scaled: ``log`` for positive
moduli (kc, kphi, c, n, shear moduli, rho), a logistic map of phi onto
(0, pi/2), of a0 and lam onto (0, 1), and ``a1 = min(a0, 1 - a0) tanh(u)``
so that every iterate is a valid soil.

Optimisation is one jit-compiled call: a short screening run from each of a
few spread starting soils (vmapped; Levenberg-Marquardt, or optax L-BFGS
with ``screen="lbfgs"``), then a Levenberg-Marquardt polish of the best,
all with exact Jacobians (``jax.jacfwd`` through the implicitly
differentiated sinkage solve). The Gauss-Newton information ``J^T J`` at the
optimum gives the covariance, mapped to physical units through the
transform Jacobian and scaled by the reduced chi-square unless the sigmas
are absolute. Batches of logs are fitted by ``vmap`` of the same call.

Identifiability: for one wheel width b, kc and kphi enter the model only as
``K = kc/b + kphi`` (SPEC §1). When both are free and the data hold one
width, the fit estimates K alone, reported as ``kphi_eff`` (the soil has
``kc = 0, kphi = K``), says so in ``FitResult.identifiability`` and warns.

References:
    K. Levenberg (1944), D. W. Marquardt (1963); H. B. Nielsen, "Damping
    parameter in Marquardt's method", IMM-REP-1999-05 (the damping update).
    Y. Bard, "Nonlinear Parameter Estimation", 1974 (Gauss-Newton covariance).
    Ishigami et al. (2006); SPEC.md §1, §5, §8.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import terrajax as tj
from terrajax.kernels import wheel_forces as _wheel_forces  # validation-free, traceable

from ._log import WheelLog, residual_scales, select

__all__ = ["fit_soil", "fit_soil_batch", "FitResult", "AngleStats", "IdentifiabilityWarning",
           "DEFAULT_FREE"]

SOIL_FIELDS: tuple[str, ...] = tuple(tj.soils.get("ishigami2006-regolith").as_dict())

#: Parameters fitted when `free` is not given.
DEFAULT_FREE: tuple[str, ...] = ("c", "phi", "kc", "kphi", "n", "kx0", "kx1", "ky0", "ky1")

_LOG_FIELDS = ("c", "kc", "kphi", "n", "kx0", "kx1", "ky0", "ky1", "rho")
# Smallest start value of a log-transformed field (a zero start has no logarithm).
_LOG_FLOOR = dict(c=1.0, kc=1.0, kphi=1.0, n=0.05, kx0=1e-4, kx1=1e-4, ky0=1e-4, ky1=1e-4,
                  rho=1.0)
_UNITS = dict(c="Pa", phi="rad", kc="N/m^(n+1)", kphi="N/m^(n+2)", kphi_eff="N/m^(n+2)", n="-",
              kx0="m", kx1="m/rad", ky0="m", ky1="m/rad", rho="kg/m^3", a0="-", a1="-", lam="-")
_HALF_PI = 0.5 * math.pi
_DEFAULT_INITIAL = "ishigami2006-regolith"


class IdentifiabilityWarning(UserWarning):
    """The data cannot determine some parameters separately."""


class AngleStats(NamedTuple):
    """Fit residuals of the rows at one (nominal) slip angle.

    Attributes:
        slip_angle_deg: Mean |slip angle| of the group, deg.
        n: Number of rows.
        mean_load_n: Mean load, N.
        rmse_drawbar_pull_n: RMS of fitted - measured drawbar pull, N.
        rmse_side_force_n: RMS of fitted - measured side force, N (NaN: none).
        rmse_drawbar_pull_pct: The same as % of the group's mean load.
        rmse_side_force_pct: The same as % of the group's mean load.
        bias_drawbar_pull_n: Mean of fitted - measured drawbar pull, N.
        bias_side_force_n: Mean of fitted - measured side force, N.
    """

    slip_angle_deg: float
    n: int
    mean_load_n: float
    rmse_drawbar_pull_n: float
    rmse_side_force_n: float
    rmse_drawbar_pull_pct: float
    rmse_side_force_pct: float
    bias_drawbar_pull_n: float
    bias_side_force_n: float


class FitResult(NamedTuple):
    """Outcome of :func:`fit_soil` (all NumPy / Python values).

    Attributes:
        soil: The fitted `terrajax.Soil` (fixed fields as given).
        names: Labels of the fitted parameters, in the order of `covariance`;
            ``"kphi_eff"`` stands for K = kc/b + kphi when kc, kphi are not
            separable (then ``soil.kc == 0`` and ``soil.kphi == K``).
        values: Fitted value per label, physical units (see `units`).
        stderr: Standard error per label, physical units.
        covariance: (p, p) covariance of the fitted values, physical units.
        correlation: (p, p) correlation matrix.
        units: Unit per label.
        cost: 0.5 * sum of squared weighted residuals at the optimum.
        chi2: Sum of squared weighted residuals.
        dof: Residual degrees of freedom, m - p.
        reduced_chi2: chi2 / dof (the variance scale applied unless
            ``absolute_sigma``).
        rms: Overall RMS errors: N and % of mean load, for drawbar pull and
            side force.
        per_angle: `AngleStats` per slip-angle group, ascending.
        converged: Whether the final Levenberg-Marquardt run met a tolerance.
        iterations: Iterations of the final run (screening not counted).
        message: Human-readable convergence summary.
        identifiability: Notes on parameters the data cannot pin down.
        start_costs: Cost reached by each start after screening.
        n_rows: Rows used.
        failed_rows: Rows whose sinkage solve failed at the optimum.
        data: Per-row arrays (slip, slip_angle, load, radius, width,
            drawbar_pull, side_force, has_side_force, fit_drawbar_pull,
            fit_side_force) of the rows used.
    """

    soil: tj.Soil
    names: tuple[str, ...]
    values: dict[str, float]
    stderr: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    units: dict[str, str]
    cost: float
    chi2: float
    dof: int
    reduced_chi2: float
    rms: dict[str, float]
    per_angle: tuple[AngleStats, ...]
    converged: bool
    iterations: int
    message: str
    identifiability: tuple[str, ...]
    start_costs: np.ndarray
    n_rows: int
    failed_rows: int
    data: dict[str, np.ndarray]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (angles in the soil in rad, phi also in deg)."""
        soil = {k: float(v) for k, v in self.soil.as_dict().items()}
        return _nan_to_none(dict(
            soil=soil, phi_deg=math.degrees(soil["phi"]), names=list(self.names),
            values=self.values, stderr=self.stderr, units=self.units,
            correlation=_nan_to_none(self.correlation.tolist()),
            covariance=_nan_to_none(self.covariance.tolist()),
            cost=self.cost, chi2=self.chi2, dof=self.dof, reduced_chi2=self.reduced_chi2,
            rms=self.rms, per_angle=[a._asdict() for a in self.per_angle],
            converged=self.converged, iterations=self.iterations, message=self.message,
            identifiability=list(self.identifiability),
            start_costs=_nan_to_none(np.asarray(self.start_costs).tolist()),
            n_rows=self.n_rows, failed_rows=self.failed_rows))

    def summary(self) -> str:
        """A printable table of parameters, errors and per-angle residuals."""
        lines = [f"fit: {self.message}; {self.n_rows} rows, chi2/dof = "
                 f"{self.reduced_chi2:.4g} ({self.dof} dof)"]
        for name in self.names:
            v, e = self.values[name], self.stderr[name]
            rel = abs(e / v) * 100 if v else float("nan")
            extra = f"  ({math.degrees(v):.3f} +- {math.degrees(e):.3f} deg)" if name == "phi" else ""
            lines.append(f"  {name:9s} = {v:13.6g} +- {e:10.3g} {self.units[name]:10s}"
                         f" ({rel:.2g} %){extra}")
        lines.append("  slip angle  rows  load N  RMS Fx N (% load)  RMS Fy N (% load)")
        for a in self.per_angle:
            lines.append(f"  {a.slip_angle_deg:8.1f}°  {a.n:4d}  {a.mean_load_n:6.1f}  "
                         f"{a.rmse_drawbar_pull_n:8.3f} ({a.rmse_drawbar_pull_pct:5.2f})  "
                         f"{a.rmse_side_force_n:8.3f} ({a.rmse_side_force_pct:5.2f})")
        lines += [f"  note: {n}" for n in self.identifiability]
        return "\n".join(lines)


def _nan_to_none(x):
    """JSON-safe copy: non-finite floats become None, NumPy scalars Python ones."""
    if isinstance(x, Mapping):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# --------------------------------------------------------------------------
# Transforms (static kinds, per free parameter).


def _kind(name: str, value: float) -> str:
    if name in _LOG_FIELDS:
        # kc may legitimately be negative: then a scaled identity map.
        return "log" if (name != "kc" or value > 0) else "lin"
    return {"phi": "phi", "a0": "unit", "lam": "unit", "a1": "a1"}[name]


def _forward(kind: str, u, scale, a0):
    if kind == "log":
        return jnp.exp(u)
    if kind == "lin":
        return u * scale
    if kind == "phi":
        return _HALF_PI * jax.nn.sigmoid(u)
    if kind == "unit":
        return jax.nn.sigmoid(u)
    return jnp.minimum(a0, 1.0 - a0) * jnp.tanh(u)  # a1


def _inverse(kind: str, p: float, scale: float, a0: float, name: str) -> float:
    if kind == "log":
        return math.log(max(p, _LOG_FLOOR[name]))
    if kind == "lin":
        return p / scale
    if kind in ("phi", "unit"):
        t = p / _HALF_PI if kind == "phi" else p
        t = min(max(t, 1e-9), 1.0 - 1e-9)
        return math.log(t / (1.0 - t))
    m = min(a0, 1.0 - a0)
    return math.atanh(min(max(p / m, -1.0 + 1e-9), 1.0 - 1e-9))


class _Spec(NamedTuple):
    """Static description of the parameter vector (hashable)."""

    free: tuple[str, ...]
    kinds: tuple[str, ...]


def _unpack(spec: _Spec, u, scales, base: tj.Soil) -> tj.Soil:
    """Soil with the free fields taken from the transformed vector `u`."""
    vals = {}
    for i, (name, kind) in enumerate(zip(spec.free, spec.kinds)):
        if kind != "a1":
            vals[name] = _forward(kind, u[i], scales[i], None)
    a0 = vals.get("a0", base.a0)
    for i, (name, kind) in enumerate(zip(spec.free, spec.kinds)):
        if kind == "a1":
            vals[name] = _forward(kind, u[i], scales[i], a0)
    return base.replace(**vals)


def _physical(spec: _Spec, u, scales, base: tj.Soil):
    soil = _unpack(spec, u, scales, base)
    return jnp.stack([jnp.asarray(getattr(soil, n), u.dtype) for n in spec.free])


# --------------------------------------------------------------------------
# Rows: the data a fit sees, with per-row wheel geometry.


class _Rows(NamedTuple):
    """Rows of one fit, grouped by wheel: arrays (G, n), geometry (G,).

    Grouping by wheel keeps the wheel scalar inside each model call (the
    kernel is vmapped over groups), and padding rows carry weight 0.
    """

    slip: Any
    slip_angle: Any
    load: Any
    radius: Any     # (G,)
    width: Any      # (G,)
    measured: Any   # (G, 4, n): drawbar pull, side force, torque, sinkage
    weight: Any     # (G, 4, n): mask / sigma, 0 where unused


def _single_rows(log: WheelLog, rel_floor: float) -> _Rows:
    """Rows of one 1-D log as a single group (only its real rows)."""
    sc = residual_scales(log, rel_floor)
    keep = np.asarray(log.mask, bool)
    load = np.asarray(log.load, float)[keep]
    radius = float(log.radius)
    tq_sigma = np.sqrt(np.asarray(log.torque_std, float)[keep] ** 2
                       + (rel_floor * load * radius) ** 2)
    sk_sigma = np.sqrt(np.asarray(log.sinkage_std, float)[keep] ** 2 + (rel_floor * radius) ** 2)
    weight = np.stack([
        1.0 / sc.drawbar_pull[keep],
        np.asarray(log.has_side_force, bool)[keep] / sc.side_force[keep],
        np.asarray(log.has_torque, bool)[keep] / tq_sigma,
        np.asarray(log.has_sinkage, bool)[keep] / sk_sigma,
    ])
    measured = np.stack([np.asarray(getattr(log, f), float)[keep] for f in
                         ("drawbar_pull", "side_force", "torque", "sinkage")])
    return _Rows(np.asarray(log.slip, float)[keep][None], np.asarray(log.slip_angle, float)[keep][None],
                 load[None], np.array([radius]), np.array([float(log.width)]), measured[None],
                 weight[None])


def _pad_rows(rows: _Rows, groups: int, length: int) -> _Rows:
    """Pad to `groups` x `length` with harmless weight-0 rows (slip 0, load 1 N)."""
    g, n = rows.slip.shape
    def pad2(a, fill):
        out = np.full((groups, length), fill)
        out[:g, :n] = a
        return out
    def pad3(a):
        out = np.zeros((groups, 4, length))
        out[:g, :, :n] = a
        return out
    geo = lambda a: np.concatenate([a, np.full(groups - g, a[0])])  # noqa: E731
    return _Rows(pad2(rows.slip, 0.0), pad2(rows.slip_angle, 0.0), pad2(rows.load, 1.0),
                 geo(rows.radius), geo(rows.width), pad3(rows.measured), pad3(rows.weight))


def _as_logs(log_or_logs) -> list[WheelLog]:
    if isinstance(log_or_logs, WheelLog):
        logs = [log_or_logs]
    else:
        logs = list(log_or_logs)
    out = []
    for lg in logs:
        if not isinstance(lg, WheelLog):
            raise TypeError(f"expected fitting.WheelLog objects, got {type(lg).__name__}")
        if lg.is_batch:
            raise ValueError("fit_soil takes single logs (a list for a joint fit); "
                             "use fit_soil_batch for a batch")
        if lg.n_rows == 0:
            raise ValueError(f"log {lg.name!r} has no rows to fit (check select())")
        out.append(lg)
    if not out:
        raise ValueError("no logs given")
    return out


def _joint_rows(logs: Sequence[WheelLog], rel_floor: float) -> _Rows:
    """Rows of logs fitted jointly: one group per distinct wheel."""
    by_wheel: dict[tuple[float, float], list[_Rows]] = {}
    for lg in logs:
        by_wheel.setdefault((float(lg.radius), float(lg.width)), []).append(
            _single_rows(lg, rel_floor))
    groups = [_Rows(*(np.concatenate(fs, axis=-1) for fs in zip(*parts)))
              for parts in by_wheel.values()]
    length = max(gr.slip.shape[-1] for gr in groups)
    groups = [_pad_rows(gr, 1, length) for gr in groups]
    return _Rows(*(np.concatenate(fs, axis=0) for fs in zip(*groups)))


# --------------------------------------------------------------------------
# The compiled core.


class _Config(NamedTuple):
    spec: _Spec
    nodes: int
    screen: str
    screen_iter: int
    max_iter: int
    ftol: float
    xtol: float
    gtol: float
    absolute_sigma: bool
    progress: Callable | None


def _model(soil, rows: _Rows, gravity, nodes):
    """Model (G, 4, n) and status (G, n); the kernel sees one scalar wheel per group."""
    def one(radius, width, load, slip, slip_angle):
        out = _wheel_forces(soil, tj.Wheel(radius=radius, width=width), load, slip, slip_angle,
                            gravity, nodes)
        return jnp.stack([out.drawbar_pull, out.side_force, out.torque, out.sinkage]), out.status

    return jax.vmap(one)(rows.radius, rows.width, rows.load, rows.slip, rows.slip_angle)


def _residuals(u, scales, base, rows, gravity, cfg: _Config):
    """Weighted residual vector, with (model, status) as auxiliary output."""
    soil = _unpack(cfg.spec, u, scales, base)
    pred, status = _model(soil, rows, gravity, cfg.nodes)
    used = rows.weight > 0
    # where() keeps unused (possibly NaN) entries out of values and tangents.
    r = jnp.where(used, (pred - rows.measured) * rows.weight, 0.0)
    return r.ravel(), (pred, status)


def _cost(r):
    c = 0.5 * jnp.sum(r * r)
    return jnp.where(jnp.isfinite(c), c, jnp.inf)


class _LMState(NamedTuple):
    u: Any          # accepted point (transformed space)
    r: Any          # residuals there
    jac: Any        # their Jacobian
    aux: Any        # (model, status) there
    cost: Any       # 0.5 |r|^2 (inf before the first evaluation)
    cand: Any       # candidate point, evaluated by the next iteration
    step: Any       # norm of the step cand - u
    pred: Any       # predicted cost reduction of that step
    lam: Any
    nu: Any
    it: Any
    done: Any
    converged: Any


def _lm(fun, u0, max_iter, cfg: _Config, progress=None):
    """Levenberg-Marquardt with Marquardt scaling and Nielsen's damping update.

    One residual-and-Jacobian evaluation per iteration, at the candidate
    proposed by the previous one (the first iteration evaluates the start),
    so the model is traced once per loop.
    """

    def rj(u):
        jac, (r, aux) = jax.jacfwd(lambda v: (lambda o: (o[0], o))(fun(v)), has_aux=True)(u)
        return r, jac, aux

    dtype = u0.dtype
    r_shape, aux_shape = jax.eval_shape(fun, u0)
    zeros = lambda t: jnp.zeros(t.shape, t.dtype)  # noqa: E731
    tiny = jnp.finfo(dtype).tiny
    state = _LMState(
        u=u0, r=zeros(r_shape), jac=jnp.zeros(r_shape.shape + u0.shape, dtype),
        aux=jax.tree_util.tree_map(zeros, aux_shape), cost=jnp.asarray(jnp.inf, dtype),
        cand=u0, step=jnp.asarray(jnp.inf, dtype), pred=jnp.asarray(jnp.inf, dtype),
        lam=jnp.asarray(1e-3, dtype), nu=jnp.asarray(2.0, dtype), it=jnp.asarray(0),
        done=jnp.asarray(False), converged=jnp.asarray(False))

    def body(s: _LMState) -> _LMState:
        r_c, j_c, aux_c = rj(s.cand)
        c_c = _cost(r_c)
        first = ~jnp.isfinite(s.cost)
        accept = c_c < s.cost
        rho = (s.cost - c_c) / jnp.maximum(s.pred, tiny)
        lam = jnp.where(first, s.lam, jnp.where(
            accept, s.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), s.lam * s.nu))
        nu = jnp.where(accept | first, 2.0, 2.0 * s.nu)
        sel = lambda new, old: jnp.where(accept, new, old)  # noqa: E731
        u, r, jac, cost = sel(s.cand, s.u), sel(r_c, s.r), sel(j_c, s.jac), sel(c_c, s.cost)
        aux = jax.tree_util.tree_map(sel, aux_c, s.aux)
        g = jac.T @ r
        small_red = accept & ~first & ((s.cost - c_c) <= cfg.ftol * s.cost)
        small_step = accept & ~first & (s.step <= cfg.xtol * (jnp.linalg.norm(u) + cfg.xtol))
        # At round-off level a step may be rejected although the point is optimal:
        # a predicted reduction below ftol * cost is convergence too.
        small_pred = ~first & (s.pred <= cfg.ftol * s.cost)
        converged = (small_red | small_step | small_pred | (jnp.max(jnp.abs(g)) <= cfg.gtol)
                     | (cost == 0))
        a = jac.T @ jac
        d = jnp.diag(a)
        d = jnp.maximum(d, 1e-12 * jnp.max(d) + tiny)
        delta = jnp.linalg.solve(a + lam * jnp.diag(d), -g)
        # Trust cap in transformed units: at most a factor e^2 per step on log fields.
        delta = delta * jnp.minimum(1.0, 2.0 / jnp.maximum(jnp.max(jnp.abs(delta)), 1e-300))
        delta = jnp.where(jnp.isfinite(delta), delta, 0.0)
        pred = -(delta @ g) - 0.5 * delta @ (a @ delta)
        if progress is not None:
            jax.debug.callback(progress, s.it + 1, cost)
        return _LMState(u=u, r=r, jac=jac, aux=aux, cost=cost, cand=u + delta,
                        step=jnp.linalg.norm(delta), pred=pred, lam=lam, nu=nu, it=s.it + 1,
                        done=converged | (lam > 1e16) | (first & ~accept), converged=converged)

    def cond(s: _LMState):
        return (~s.done) & (s.it < max_iter)

    return jax.lax.while_loop(cond, body, state)


def _lbfgs(fun, u0, steps):
    """`steps` iterations of optax L-BFGS (zoom line search) on 0.5*|r|^2."""
    def loss(u):
        return 0.5 * jnp.sum(fun(u)[0] ** 2)

    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    def step(carry, _):
        u, st = carry
        value, grad = value_and_grad(u, state=st)
        updates, st_new = opt.update(grad, st, u, value=value, grad=grad, value_fn=loss)
        u_new = optax.apply_updates(u, updates)
        ok = jnp.all(jnp.isfinite(u_new)) & jnp.isfinite(value)
        u_new = jnp.where(ok, u_new, u)
        return (u_new, st_new), value

    (u, _), _ = jax.lax.scan(step, (u0, opt.init(u0)), length=steps)
    return u


def _fit_core(u_starts, scales, base, rows, gravity, cfg: _Config):
    """Screen every start, polish the best, covariance at the optimum."""
    fun = lambda u: _residuals(u, scales, base, rows, gravity, cfg)  # noqa: E731
    k = u_starts.shape[0]
    if k > 1 and cfg.screen_iter > 0:
        if cfg.screen == "lbfgs":
            ends = jax.vmap(lambda u: _lbfgs(fun, u, cfg.screen_iter))(u_starts)
            costs = jax.vmap(lambda u: _cost(fun(u)[0]))(ends)
        else:
            screened = jax.vmap(lambda u: _lm(fun, u, cfg.screen_iter, cfg))(u_starts)
            ends, costs = screened.u, screened.cost
        best = jnp.argmin(jnp.where(jnp.isnan(costs), jnp.inf, costs))
        u0 = ends[best]
    else:
        u0 = u_starts[0]
        costs = jnp.full((k,), jnp.nan, u_starts.dtype)
    final = _lm(fun, u0, cfg.max_iter, cfg, cfg.progress)
    u, jac = final.u, final.jac
    m = jnp.sum(rows.weight > 0)
    p = u.shape[0]
    a = jac.T @ jac
    # Pseudo-inverse by eigen-decomposition: a rank-deficient direction gets
    # infinite variance instead of an arbitrary finite number.
    evals, evecs = jnp.linalg.eigh(a)
    ok = evals > 1e-10 * jnp.max(evals)
    inv_vals = jnp.where(ok, 1.0 / jnp.where(ok, evals, 1.0), 0.0)
    cov_u = (evecs * inv_vals) @ evecs.T
    # A parameter with weight in a null direction has unbounded variance;
    # the others keep their (pseudo-inverse) variance.
    null_weight = jnp.sum(jnp.where(ok, 0.0, evecs**2), axis=1)
    unidentified = null_weight > 1e-6
    chi2 = 2.0 * final.cost
    dof = m - p
    s2 = 1.0 if cfg.absolute_sigma else chi2 / jnp.maximum(dof, 1)
    tmat = jax.jacfwd(lambda v: _physical(cfg.spec, v, scales, base))(u)
    cov_p = s2 * tmat @ cov_u @ tmat.T
    bad = (jnp.abs(tmat) @ unidentified.astype(tmat.dtype)) > 0
    cov_p = jnp.where(bad[:, None] | bad[None, :], jnp.nan, cov_p)
    cov_p = jnp.where(jnp.diag(bad), jnp.inf, cov_p)
    soil = _unpack(cfg.spec, u, scales, base)
    pred, status = final.aux
    failed = jnp.sum((status != 0) & (rows.weight[:, 0] > 0))
    return dict(u=u, phys=_physical(cfg.spec, u, scales, base), cov=cov_p, cost=final.cost,
                chi2=chi2, m=m, iterations=final.it, converged=final.converged,
                start_costs=costs, pred=pred, failed=failed, min_eig=evals[0],
                max_eig=evals[-1], soil=soil)


_fit_core_jit = jax.jit(_fit_core, static_argnames="cfg")


def _fit_batch(u_starts, scales, base, rows, gravity, cfg: _Config):
    return jax.vmap(lambda us, rw: _fit_core(us, scales, base, rw, gravity, cfg))(u_starts, rows)


_fit_batch_jit = jax.jit(_fit_batch, static_argnames="cfg")


# --------------------------------------------------------------------------
# Python front end.


def _resolve_soil(soil) -> tj.Soil:
    if soil is None:
        return tj.soils.get(_DEFAULT_INITIAL)
    if isinstance(soil, tj.Soil):
        return soil
    return tj.load_soil(soil)


def _setup(initial, free, fixed, widths, starts):
    """Base soil, spec, scales, start vectors and identifiability notes."""
    base = _resolve_soil(initial)
    base = tj.Soil(**{k: float(v) for k, v in base.as_dict().items()})
    fixed = dict(fixed or {})
    for name in list(free) + list(fixed):
        if name not in SOIL_FIELDS:
            raise ValueError(f"unknown soil field {name!r}; fields: {', '.join(SOIL_FIELDS)}")
    if fixed:
        base = base.replace(**{k: float(v) for k, v in fixed.items()})
    free = tuple(f for f in SOIL_FIELDS if f in set(free) and f not in fixed)
    if not free:
        raise ValueError("no free parameters: every requested field is fixed")
    notes: list[str] = []
    combined = False
    unique_w = np.unique(np.asarray(widths, float))
    if "kc" in free and "kphi" in free and unique_w.size == 1:
        b = float(unique_w[0])
        k_eff = float(base.kc) / b + float(base.kphi)
        if k_eff <= 0:
            raise ValueError(f"initial kc/b + kphi = {k_eff!r} <= 0 for width b={b} m")
        base = base.replace(kc=0.0, kphi=k_eff)
        free = tuple(f for f in free if f != "kc")
        combined = True
        msg = (f"kc and kphi are not separately identifiable from logs of a single wheel width "
               f"(b = {b} m): only K = kc/b + kphi enters the model. Fitted K as 'kphi_eff' "
               "(the fitted soil has kc = 0, kphi = K, exact for this width only); "
               "fit logs of two or more widths jointly to separate them.")
        notes.append(msg)
        warnings.warn(msg, IdentifiabilityWarning, stacklevel=3)
    base_vals = {k: float(v) for k, v in base.as_dict().items()}
    kinds = tuple(_kind(f, base_vals[f]) for f in free)
    scales = np.array([max(abs(base_vals[f]), 1e3) if k == "lin" else 1.0
                       for f, k in zip(free, kinds)])
    spec = _Spec(free, kinds)

    def to_u(soil_vals):
        return np.array([_inverse(k, soil_vals[f], s, soil_vals["a0"], f)
                         for f, k, s in zip(free, kinds, scales)])

    u0 = to_u(base_vals)
    if isinstance(starts, int):
        if starts < 1:
            raise ValueError(f"starts must be >= 1, got {starts}")
        # Deterministic spread: sign patterns of a Sylvester-Hadamard matrix,
        # half a unit in transformed space (a factor ~1.65 on log fields).
        size = 1 << max(1, (len(free) - 1).bit_length())
        had = np.array([[1.0]])
        while had.shape[0] < size:
            had = np.block([[had, had], [had, -had]])
        rows_u = [u0] + [u0 + 0.5 * had[(k % (size - 1)) + 1, :len(free)] * (1 if k < size else -1)
                         for k in range(starts - 1)]
    else:
        rows_u = []
        for s in starts:
            s = _resolve_soil(s)
            vals = dict({k: float(v) for k, v in s.as_dict().items()}, **dict(fixed))
            if combined:
                vals["kphi"] = vals["kc"] / float(unique_w[0]) + vals["kphi"]
            rows_u.append(to_u(vals))
        if not rows_u:
            raise ValueError("starts is empty")
    return base, spec, scales, np.stack(rows_u), combined, notes


def _angle_groups(angles_rad: np.ndarray, tol_deg: float = 2.5) -> np.ndarray:
    """Group label per row: clusters of |slip angle| no wider than gaps of tol."""
    deg = np.degrees(np.abs(angles_rad))
    order = np.argsort(deg)
    labels = np.empty(deg.size, int)
    g = 0
    for i, idx in enumerate(order):
        if i and deg[idx] - deg[order[i - 1]] > tol_deg:
            g += 1
        labels[idx] = g
    return labels


def _stats(data: dict[str, np.ndarray]) -> tuple[dict[str, float], tuple[AngleStats, ...]]:
    e_dp = data["fit_drawbar_pull"] - data["drawbar_pull"]
    has = data["has_side_force"]
    e_sf = (data["fit_side_force"] - data["side_force"])
    load = data["load"]

    def rms(x):
        return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")

    overall = dict(rmse_drawbar_pull_n=rms(e_dp), rmse_side_force_n=rms(e_sf[has]),
                   rmse_drawbar_pull_pct=100 * rms(e_dp) / float(np.mean(load)),
                   rmse_side_force_pct=100 * rms(e_sf[has]) / float(np.mean(load[has]))
                   if has.any() else float("nan"))
    labels = _angle_groups(data["slip_angle"])
    per = []
    for g in range(labels.max() + 1 if labels.size else 0):
        sel = labels == g
        sh = sel & has
        ml = float(np.mean(load[sel]))
        per.append(AngleStats(
            slip_angle_deg=float(np.mean(np.degrees(np.abs(data["slip_angle"][sel])))),
            n=int(sel.sum()), mean_load_n=ml,
            rmse_drawbar_pull_n=rms(e_dp[sel]), rmse_side_force_n=rms(e_sf[sh]),
            rmse_drawbar_pull_pct=100 * rms(e_dp[sel]) / ml,
            rmse_side_force_pct=100 * rms(e_sf[sh]) / ml,
            bias_drawbar_pull_n=float(np.mean(e_dp[sel])),
            bias_side_force_n=float(np.mean(e_sf[sh])) if sh.any() else float("nan")))
    return overall, tuple(per)


def _result(out: dict, rows: _Rows, spec: _Spec, combined: bool, notes: list[str],
            cfg: _Config) -> FitResult:
    out = {k: (v if k == "soil" else np.asarray(v)) for k, v in out.items()}
    names = tuple("kphi_eff" if (combined and f == "kphi") else f for f in spec.free)
    phys = out["phys"]
    cov = out["cov"]
    se = np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    soil = tj.Soil(**{k: float(np.asarray(v)) for k, v in out["soil"].as_dict().items()})
    values = {n: float(v) for n, v in zip(names, phys)}
    stderr = {n: float(e) for n, e in zip(names, se)}
    notes = list(notes)
    for n, kind, u_i in zip(names, spec.kinds, np.asarray(out["u"])):
        v, e = values[n], stderr[n]
        floor = _LOG_FLOOR.get("kphi" if n == "kphi_eff" else n, 1.0)
        if kind == "log" and u_i < math.log(floor) - 15.0:
            notes.append(f"{n} was driven to its lower bound 0 ({v:.3g}): the data prefer "
                         f"{n} = 0; its standard error is meaningless there")
        elif not np.isfinite(e):
            notes.append(f"{n} is not identifiable from these data (singular information "
                         "matrix, standard error reported as inf); its value is arbitrary")
        elif v != 0 and abs(e / v) > 1.0:
            notes.append(f"{n} is poorly determined: standard error {abs(e / v) * 100:.0f} % "
                         "of its value")
    used = np.asarray(rows.weight)[:, 0] > 0
    pred = np.asarray(out["pred"])
    shape = rows.slip.shape
    geo = lambda a: np.broadcast_to(np.asarray(a)[:, None], shape)[used]  # noqa: E731
    data = dict(slip=rows.slip[used], slip_angle=rows.slip_angle[used], load=rows.load[used],
                radius=geo(rows.radius), width=geo(rows.width),
                drawbar_pull=rows.measured[:, 0][used], side_force=rows.measured[:, 1][used],
                has_side_force=(np.asarray(rows.weight)[:, 1] > 0)[used],
                fit_drawbar_pull=pred[:, 0][used], fit_side_force=pred[:, 1][used])
    rms, per_angle = _stats(data)
    m = int(out["m"])
    dof = m - len(names)
    converged = bool(out["converged"])
    it = int(out["iterations"])
    msg = (f"converged in {it} iterations" if converged else
           f"not converged after {it} iterations (max_iter={cfg.max_iter} or stalled)")
    if int(out["failed"]):
        msg += f"; sinkage solve failed on {int(out['failed'])} rows at the optimum"
    return FitResult(
        soil=soil, names=names, values=values, stderr=stderr, covariance=cov,
        correlation=corr, units={n: _UNITS[n] for n in names}, cost=float(out["cost"]),
        chi2=float(out["chi2"]), dof=dof, reduced_chi2=float(out["chi2"]) / max(dof, 1),
        rms=rms, per_angle=per_angle, converged=converged, iterations=it, message=msg,
        identifiability=tuple(notes), start_costs=out["start_costs"], n_rows=int(used.sum()),
        failed_rows=int(out["failed"]), data=data)


def _config(spec, nodes, screen, screen_iter, max_iter, ftol, xtol, gtol, absolute_sigma,
            progress) -> _Config:
    if screen not in ("lm", "lbfgs"):
        raise ValueError(f"screen must be 'lm' or 'lbfgs', got {screen!r}")
    return _Config(spec, int(nodes), screen, int(screen_iter), int(max_iter), float(ftol),
                   float(xtol), float(gtol), bool(absolute_sigma), progress)


def fit_soil(
    log_or_logs: WheelLog | Sequence[WheelLog],
    initial: tj.Soil | str | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    fixed: Mapping[str, float] | None = None,
    *,
    starts: int | Sequence[tj.Soil | str] = 4,
    screen: str = "lm",
    screen_iter: int = 6,
    max_iter: int = 100,
    ftol: float = 1e-12,
    xtol: float = 1e-11,
    gtol: float = 1e-10,
    rel_floor: float = 0.02,
    absolute_sigma: bool = False,
    gravity: float = 9.80665,
    nodes: int = tj.DEFAULT_NODES,
    progress: Callable[[int, float], None] | None = None,
) -> FitResult:
    """Fit soil parameters to one log, or jointly to several logs of the same soil.

    Several logs (e.g. wheels of different widths on the same soil) are
    fitted jointly, each row with its own wheel geometry; two or more widths
    make kc and kphi separable. Must run with float64 enabled
    (``jax.enable_x64``) for tight convergence.

    Args:
        log_or_logs: A :class:`fitting.WheelLog` or a sequence of them.
        initial: Start soil (a `terrajax.Soil`, preset name or TOML path);
            default the ``ishigami2006-regolith`` preset. Fields that are
            not free keep its values.
        free: Soil fields to fit (any of the 13); default c, phi, kc, kphi,
            n, kx0, kx1, ky0, ky1.
        fixed: Field -> value (SI) to hold fixed (overrides `initial` and
            removes the field from `free`).
        starts: Number of starts (the initial soil plus spread copies of it,
            half a unit apart in transformed space), or explicit start soils.
        screen: Screening optimiser per start: ``"lm"`` or ``"lbfgs"`` (optax).
        screen_iter: Screening iterations per start (0: only the first start).
        max_iter: Iteration limit of the final Levenberg-Marquardt run.
        ftol: Relative cost-reduction tolerance.
        xtol: Relative step tolerance in transformed space.
        gtol: Absolute gradient tolerance in transformed space.
        rel_floor: Residual sigma floor as a fraction of load
            (:func:`fitting.residual_scales`).
        absolute_sigma: Trust the sigmas as absolute (no chi-square scaling
            of the covariance).
        gravity: m/s^2.
        nodes: Quadrature nodes per panel of the model.
        progress: Optional callback ``progress(iteration, cost)`` called from
            the compiled loop at every final-stage iteration.

    Returns:
        :class:`FitResult`.

    Raises:
        ValueError: Unknown field names, empty logs, nothing free.

    Warns:
        IdentifiabilityWarning: kc and kphi both free with a single width.

    References:
        Marquardt (1963); Nielsen (1999); Bard (1974), ch. 7 (covariance).
    """
    logs = _as_logs(log_or_logs)
    rows = _joint_rows(logs, rel_floor)
    base, spec, scales, u_starts, combined, notes = _setup(initial, free, fixed, rows.width,
                                                           starts)
    cfg = _config(spec, nodes, screen, screen_iter, max_iter, ftol, xtol, gtol, absolute_sigma,
                  progress)
    out = _fit_core_jit(jnp.asarray(u_starts), jnp.asarray(scales), base,
                        _Rows(*(jnp.asarray(f) for f in rows)), gravity, cfg)
    out = jax.tree_util.tree_map(np.asarray, out)
    return _result(out, rows, spec, combined, notes, cfg)


def fit_soil_batch(
    logs: Sequence[WheelLog | Sequence[WheelLog]] | WheelLog,
    initial: tj.Soil | str | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    fixed: Mapping[str, float] | None = None,
    *,
    starts: int | Sequence[tj.Soil | str] = 4,
    screen: str = "lm",
    screen_iter: int = 6,
    max_iter: int = 100,
    ftol: float = 1e-12,
    xtol: float = 1e-11,
    gtol: float = 1e-10,
    rel_floor: float = 0.02,
    absolute_sigma: bool = False,
    gravity: float = 9.80665,
    nodes: int = tj.DEFAULT_NODES,
    devices: int | None = 1,
) -> list[FitResult]:
    """Fit many logs independently in one compiled, vmapped call.

    Logs of unequal length are padded (:func:`fitting.pad_logs`) and the
    padding rows masked out; each log keeps its own wheel geometry. An
    element may itself be a list of logs of one soil, fitted jointly.

    Args:
        logs: Logs (or lists of logs, or a batch from :func:`fitting.pad_logs`).
        initial, free, fixed, starts, screen, screen_iter, max_iter, ftol,
        xtol, gtol, rel_floor, absolute_sigma, gravity, nodes: As in
            :func:`fit_soil`, shared by every log.
        devices: Local devices to split the logs over (`None`: all of them),
            via `terrajax.shard_leading_axis`; results equal the
            single-device run. More than one device compiles per call.

    Returns:
        One :class:`FitResult` per element of `logs`, in order; each equals
        what :func:`fit_soil` returns for it (up to round-off).

    Raises:
        ValueError: Empty input, or elements that differ in whether kc and
            kphi are separable (one width vs several).
    """
    if isinstance(logs, WheelLog):
        if logs.is_batch:  # e.g. from pad_logs: split back into single logs
            logs = [WheelLog(*(np.asarray(f)[i] for f in logs[:-1]), meta=logs.meta[i])
                    for i in range(len(logs.meta))]
            logs = [select(lg) for lg in logs]  # drop padding rows
        else:
            logs = [logs]
    groups = [_as_logs(e) for e in logs]
    if not groups:
        raise ValueError("fit_soil_batch needs at least one log")
    parts = [_joint_rows(g, rel_floor) for g in groups]
    n_groups = max(p.slip.shape[0] for p in parts)
    length = max(p.slip.shape[1] for p in parts)
    rows = _Rows(*(np.stack(fs) for fs in zip(*(_pad_rows(p, n_groups, length) for p in parts))))
    n_widths = {np.unique(p.width).size for p in parts}
    if 1 in n_widths and len(n_widths) > 1:
        raise ValueError("fit_soil_batch: some elements have one wheel width and others "
                         "several; kc/kphi identifiability must agree; fit them separately")
    widths = parts[0].width
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        base, spec, scales, u_starts, combined, notes = _setup(initial, free, fixed, widths,
                                                               starts)
    if combined:
        # The combination depends on each log's width: redo the start per log below.
        notes = [notes[0].split(" (b = ")[0] + " (one width per log): fitted K = kc/b + kphi "
                 "as 'kphi_eff' per log (soil kc = 0, kphi = K)."]
        warnings.warn(notes[0], IdentifiabilityWarning, stacklevel=2)
    for w in caught:
        if not issubclass(w.category, IdentifiabilityWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    cfg = _config(spec, nodes, screen, screen_iter, max_iter, ftol, xtol, gtol, absolute_sigma,
                  None)
    jrows = _Rows(*(jnp.asarray(f) for f in rows))
    per_log = np.repeat(np.asarray(u_starts)[None], len(parts), axis=0)
    if combined:
        # K = kc/b + kphi depends on each log's width: shift each log's kphi start.
        init = _resolve_soil(initial)
        init = init.replace(**{k: float(v) for k, v in dict(fixed or {}).items()})
        k_idx = spec.free.index("kphi")
        for i, part in enumerate(parts):
            k_i = float(init.kc) / float(part.width[0]) + float(init.kphi)
            per_log[i, :, k_idx] += math.log(k_i / float(base.kphi))
    n_dev = jax.local_device_count() if devices is None else int(devices)
    if n_dev == 1:
        out = _fit_batch_jit(jnp.asarray(per_log), jnp.asarray(scales), base, jrows, gravity,
                             cfg)
    else:
        sharded = tj.shard_leading_axis(
            lambda us, rw: _fit_batch(us, jnp.asarray(scales), base, rw, gravity, cfg), n_dev)
        out = jax.jit(sharded)(jnp.asarray(per_log), jrows)
    out = jax.tree_util.tree_map(np.asarray, out)
    results = []
    for i in range(rows.slip.shape[0]):
        oi = jax.tree_util.tree_map(lambda x: x[i], out)
        ri = _Rows(*(np.asarray(f)[i] for f in rows))
        results.append(_result(oi, ri, spec, combined, notes, cfg))
    return results
