"""Soil identification front ends: `fit_soil`, `fit_soil_batch`.

The fit minimises ``0.5 * sum(r_i**2)`` with ``r_i = (model_i - measured_i) /
sigma_i`` over drawbar pull and side force (and torque / sinkage when a log
has them), sigma from :func:`fitting.residual_scales`, in the transformed
parameter space of `fitting._transforms`. The compiled core
(`fitting._core`) screens a few spread starts with short
Levenberg-Marquardt runs, polishes the best and returns the Gauss-Newton
covariance; batches of logs are fitted by ``vmap`` of the same call. Both
front ends take one :class:`fitting.FitOptions` (or its fields as keywords).

Identifiability: for one wheel width b, kc and kphi enter the model only as
``K = kc/b + kphi`` (SPEC §1). When both are free and the data hold one
width, the fit estimates K alone, reported as ``kphi_eff`` (the soil has
``kc = 0, kphi = K``), says so in ``FitResult.identifiability`` and warns.

Domain: rows the model is not defined for (|slip angle| >= 90 deg) are left
out with a `fitting.DomainWarning` naming their lines (``FitResult.excluded``),
never fitted silently; a fit needs at least as many rows as free parameters.

References:
    K. Levenberg (1944), D. W. Marquardt (1963); H. B. Nielsen, "Damping
    parameter in Marquardt's method", IMM-REP-1999-05 (the damping update).
    Y. Bard, "Nonlinear Parameter Estimation", 1974 (Gauss-Newton covariance).
    Ishigami et al. (2006); SPEC.md §1, §5, §8.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import terrajax as tj

from ._core import (
    Config,
    Controls,
    fit_batch,
    fit_batch_jit,
    fit_core_jit,
    set_progress,
)
from ._log import WheelLog, WheelLogBatch, select
from ._design import StartPlan, default_plan, default_starts
from ._options import FitOptions, resolve_options, with_plan
from ._fit_result import make_result
from ._result import AngleStats, FitResult, IdentifiabilityWarning
from ._rows import (
    Rows,
    bucket,
    check_logs,
    exclude_out_of_domain,
    joint_rows,
    pad_rows,
    row_labels,
)
from ._start import resolve_soil, setup
from ._transforms import DEFAULT_FREE, Spec, default_free

__all__ = [
    "fit_soil",
    "fit_soil_batch",
    "FitResult",
    "AngleStats",
    "IdentifiabilityWarning",
    "DEFAULT_FREE",
    "FitOptions",
    "default_free",
    "default_starts",
    "default_plan",
    "StartPlan",
]


def _check_rows(n_rows: int, spec: Spec, n_excluded: int, what: str = "the log") -> None:
    """A fit needs at least one row per free parameter."""
    p = len(spec.free)
    if n_rows < p:
        left = (
            f" (after leaving out {n_excluded} rows outside the model's domain)"
            if n_excluded
            else ""
        )
        rows = f"{n_rows} row{'s' if n_rows != 1 else ''}"
        raise ValueError(
            f"{what} has {rows}{left} but {p} free parameters "
            f"({', '.join(spec.free)}): a fit needs at least as many rows as "
            "free parameters; fix some (fixed=) or add rows"
        )


def _config(spec: Spec, opts: FitOptions, chunk: int) -> tuple[Config, Controls]:
    cfg = Config(
        spec=spec,
        nodes=int(opts.nodes),
        screen=opts.screen,
        lbfgs_steps=int(opts.screen_iter) if opts.screen == "lbfgs" else 0,
        chunk=int(chunk),
        has_progress=opts.progress is not None,
    )
    ctl = Controls(
        screen_iter=jnp.asarray(int(opts.screen_iter)),
        max_iter=jnp.asarray(int(opts.max_iter)),
        ftol=jnp.asarray(float(opts.ftol)),
        xtol=jnp.asarray(float(opts.xtol)),
        gtol=jnp.asarray(float(opts.gtol)),
        absolute_sigma=jnp.asarray(bool(opts.absolute_sigma)),
        polish=jnp.asarray(2**31 - 1 if opts.polish is None else int(opts.polish)),
    )
    return cfg, ctl


def _jnp_rows(rows: Rows) -> Rows:
    return Rows(*(jnp.asarray(f) for f in rows))


#: A batch is fitted on several threads (`terrajax.batch_threads`) only when each
#: gets at least this many logs.
_LOGS_PER_THREAD = 2


def _fit_in_threads(per_log, scales, base, rows: Rows, gravity, ctl, cfg, lanes, threads):
    """`fit_batch_jit` on `threads` equal groups of logs, one call per thread, joined.

    One compiled call fits its logs one after another (`lanes=1`) and XLA
    spreads each small step over the cores; groups on threads keep each core
    on whole fits (measured, 20 synthetic 200-row logs: 0.86-0.94 -> 0.63 s on
    2 cores, results identical). The last group is padded with copies of the
    last log (equal groups: one compilation), dropped after.
    """
    n = per_log.shape[0]
    size = -(-n // threads)
    threads = -(-n // size)  # no group of padding alone (9 logs on 4 threads: 3 of 3)
    pad = size * threads - n

    def padded(a):
        a = np.asarray(a)
        return np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a

    per_log, rows = padded(per_log), Rows(*(padded(f) for f in rows))

    def group(i):
        part = slice(i * size, (i + 1) * size)
        return fit_batch_jit(
            jnp.asarray(per_log[part]),
            jnp.asarray(scales),
            base,
            _jnp_rows(Rows(*(f[part] for f in rows))),
            gravity,
            ctl,
            cfg,
            lanes,
        )

    outs = list(tj.in_threads(group, range(threads), threads))
    return jax.tree_util.tree_map(
        lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs
    )


def fit_soil(
    log_or_logs: WheelLog | Sequence[WheelLog],
    initial: tj.Soil | str | None = None,
    free: Sequence[str] | None = None,
    fixed: Mapping[str, float] | None = None,
    options: FitOptions | None = None,
    **overrides: Any,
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
        free: Soil fields to fit (any Soil field); default c, phi, kc, kphi,
            n, kx0, kx1, ky0, ky1, plus n1_skid and front_bulldozing when the
            logs have braking rows (slip < -0.01) and lam_s when their wheel has
            grousers (`fitting.default_free`).
        fixed: Field -> value (SI) to hold fixed (overrides `initial` and
            removes the field from `free`).
        options: A :class:`fitting.FitOptions` (default ``FitOptions()``).
        **overrides: Any `FitOptions` field by name (``starts=1,
            max_iter=40``); overrides `options`.

    Returns:
        :class:`FitResult`; ``converged`` only when a tolerance was met at a
        finite cost.

    Raises:
        ValueError: Unknown field names, empty logs, nothing free, fewer rows
            than free parameters, rows out of domain with
            ``out_of_domain="error"``.
        TypeError: An unknown keyword.

    Warns:
        IdentifiabilityWarning: kc and kphi both free with a single width.
        DomainWarning: Rows outside the model's domain were left out.

    References:
        Marquardt (1963); Nielsen (1999); Bard (1974), ch. 7 (covariance).
    """
    opts = resolve_options(options, overrides, "fit_soil")
    logs, excluded = exclude_out_of_domain(check_logs(log_or_logs), opts.out_of_domain)
    rows = joint_rows(logs, opts.rel_floor)
    if free is None:
        free = default_free(rows.slip, rows.grouser_height)
    opts = with_plan(opts, [f for f in free if f not in (fixed or {})])
    base, spec, scales, u_starts, combined, notes = setup(
        initial, free, fixed, rows.width, opts.starts, opts.bounds, opts.design
    )
    _check_rows(rows.slip.shape[0], spec, len(excluded))
    length, chunk = bucket(rows.slip.shape[0], int(opts.chunk_size))
    rows = pad_rows(rows, length)
    cfg, ctl = _config(spec, opts, chunk)
    set_progress(opts.progress)
    try:
        out = fit_core_jit(
            jnp.asarray(u_starts),
            jnp.asarray(scales),
            base,
            _jnp_rows(rows),
            opts.gravity,
            ctl,
            cfg,
        )
        out = jax.tree_util.tree_map(np.asarray, out)
    finally:
        set_progress(None)
    return make_result(out, rows, spec, combined, notes, excluded, row_labels(logs))


def fit_soil_batch(
    logs: Sequence[WheelLog | Sequence[WheelLog]] | WheelLog,
    initial: tj.Soil | str | None = None,
    free: Sequence[str] | None = None,
    fixed: Mapping[str, float] | None = None,
    options: FitOptions | None = None,
    *,
    devices: int | None = 1,
    lanes: int | None = 1,
    **overrides: Any,
) -> list[FitResult]:
    """Fit many logs independently in one compiled call (on a CPU, one per thread).

    Logs of unequal length are padded to a common bucketed length, the
    padding rows weighted 0; each log keeps its own wheel geometry. An
    element may itself be a list of logs of one soil, fitted jointly.

    Args:
        logs: Logs (or lists of logs, or a batch from :func:`fitting.pad_logs`).
        initial, free, fixed, options, **overrides: As in :func:`fit_soil`,
            shared by every log (``progress`` is not supported here).
        devices: Local devices to split the logs over (`None`: all of them),
            via `terrajax.shard_leading_axis`; results equal the
            single-device run. More than one device compiles per call.
        lanes: Logs fitted in lockstep on a device. 1 (default): one after
            another inside the compiled call, each stopping at its own
            convergence (on a CPU the cheapest: a vmapped loop runs every log
            until the slowest stops); ``None``: all at once (`vmap`), for
            accelerators; k: groups of k. On one CPU device with
            ``lanes`` not None the logs are also split into equal groups, one
            compiled call per thread (`terrajax.set_batch_threads`; at least
            two logs per thread).

    Returns:
        One :class:`FitResult` per element of `logs`, in order; each equals
        what :func:`fit_soil` returns for it (up to round-off).

    Raises:
        ValueError: Empty input, an element with fewer rows than free
            parameters, or elements that differ in whether kc and kphi are
            separable (one width vs several).
    """
    opts = resolve_options(options, overrides, "fit_soil_batch")
    if opts.progress is not None:
        raise ValueError("fit_soil_batch does not take a progress callback")
    if isinstance(logs, WheelLogBatch):  # e.g. from pad_logs: split back into single logs
        logs = [select(lg) for lg in logs.logs()]  # drop padding rows
    elif isinstance(logs, WheelLog):
        logs = [logs]
    groups = [check_logs(e) for e in logs]
    if not groups:
        raise ValueError("fit_soil_batch needs at least one log")
    kept = [exclude_out_of_domain(g, opts.out_of_domain) for g in groups]
    parts = [joint_rows(g, opts.rel_floor) for g, _ in kept]
    n_widths = {np.unique(p.width).size for p in parts}
    if 1 in n_widths and len(n_widths) > 1:
        raise ValueError(
            "fit_soil_batch: some elements have one wheel width and others "
            "several; kc/kphi identifiability must agree; fit them separately"
        )
    if free is None:
        free = default_free(
            np.concatenate([p.slip for p in parts]),
            np.concatenate([p.grouser_height for p in parts]),
        )
    opts = with_plan(opts, [f for f in free if f not in (fixed or {})])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        base, spec, scales, u_starts, combined, notes = setup(
            initial, free, fixed, parts[0].width, opts.starts, opts.bounds, opts.design
        )
    if combined:
        # The combination depends on each log's width: redo the start per log below.
        notes = [
            notes[0].split(" (b = ")[0] + " (one width per log): fitted K = kc/b + kphi "
            "as 'kphi_eff' per log (soil kc = 0, kphi = K)."
        ]
        warnings.warn(notes[0], IdentifiabilityWarning, stacklevel=2)
    for w in caught:
        if not issubclass(w.category, IdentifiabilityWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    for i, ((_, exc), part) in enumerate(zip(kept, parts, strict=True)):
        _check_rows(part.slip.shape[0], spec, len(exc), f"element {i} of the batch")
    length, chunk = bucket(max(p.slip.shape[0] for p in parts), int(opts.chunk_size))
    padded = [pad_rows(p, length) for p in parts]
    rows = Rows(*(np.stack(fs) for fs in zip(*padded, strict=True)))
    cfg, ctl = _config(spec, opts, chunk)
    per_log = np.repeat(np.asarray(u_starts)[None], len(parts), axis=0)
    if combined:
        # K = kc/b + kphi depends on each log's width: shift each log's kphi start.
        init = resolve_soil(initial)
        init = init.replace(**{k: float(v) for k, v in dict(fixed or {}).items()})
        k_idx = spec.free.index("kphi")
        for i, part in enumerate(parts):
            k_i = float(init.kc) / float(part.width[0]) + float(init.kphi)
            per_log[i, :, k_idx] += math.log(k_i / float(base.kphi))
    n_dev = jax.local_device_count() if devices is None else int(devices)
    threads = min(tj.batch_threads(), len(parts) // _LOGS_PER_THREAD)
    if n_dev == 1 and lanes is not None and threads > 1:
        out = _fit_in_threads(per_log, scales, base, rows, opts.gravity, ctl, cfg, lanes, threads)
    elif n_dev == 1:
        out = fit_batch_jit(
            jnp.asarray(per_log),
            jnp.asarray(scales),
            base,
            _jnp_rows(rows),
            opts.gravity,
            ctl,
            cfg,
            lanes,
        )
    else:
        sharded = tj.shard_leading_axis(
            lambda us, rw: fit_batch(
                us, jnp.asarray(scales), base, rw, opts.gravity, ctl, cfg, lanes
            ),
            n_dev,
        )
        out = jax.jit(sharded)(jnp.asarray(per_log), _jnp_rows(rows))
    out = jax.tree_util.tree_map(np.asarray, out)
    results = []
    for i, (g, exc) in enumerate(kept):
        oi = jax.tree_util.tree_map(lambda x, i=i: x[i], out)
        results.append(make_result(oi, padded[i], spec, combined, notes, exc, row_labels(g)))
    return results
