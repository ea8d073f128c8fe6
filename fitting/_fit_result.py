"""A `FitResult` from the compiled core's output: values, errors, notes, status.

Host-side NumPy: the standard errors and correlations from the Gauss-Newton
covariance, the identifiability notes (parameters on a bound, driven to 0,
singular or poorly determined), the fitted rows and the status, which
carries the worst of the solver's and the rows' (a row whose sinkage solve
fails at the optimum makes the fit unsuccessful, named by its log line).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

import terrajax as tj
from terrajax.solvers import lm_message

from ._result import UNITS, FitResult, residual_stats
from ._rows import Rows
from ._transforms import LOG_FLOOR, Spec

__all__ = ["make_result"]


def make_result(
    out: dict,
    rows: Rows,
    spec: Spec,
    combined: bool,
    notes: list[str],
    excluded: Sequence[tuple[str, int, str]],
    labels: Sequence[tuple[str, int]],
) -> FitResult:
    """FitResult from the compiled core's output (NumPy) and the padded rows.

    `labels` names each real row (log, line) so that rows whose sinkage solve
    fails at the optimum can be reported by line.
    """
    out = {k: (v if k == "soil" else np.asarray(v)) for k, v in out.items()}
    names = tuple("kphi_eff" if (combined and f == "kphi") else f for f in spec.free)
    cov = out["cov"]
    se = np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    soil = tj.Soil(**{k: float(np.asarray(v)) for k, v in out["soil"].as_dict().items()})
    values = {n: float(v) for n, v in zip(names, out["phys"], strict=True)}
    stderr = {n: float(e) for n, e in zip(names, se, strict=True)}
    cost = float(out["cost"])
    notes = list(notes)
    for n, kind, u_i in zip(names, spec.kinds, out["u"], strict=True):
        v, e = values[n], stderr[n]
        floor = LOG_FLOOR.get("kphi" if n == "kphi_eff" else n, 1.0)
        if not math.isfinite(cost):
            break  # no parameter means anything; the message says why
        if kind == "box" and abs(u_i) > 12.0:  # within ~6e-6 of the box's width
            lo, hi = spec.box(names.index(n))
            side, bound = ("upper", hi) if u_i > 0 else ("lower", lo)
            notes.append(
                f"{n} is at its {side} bound {bound:.3g} (its physical box [{lo:.3g}, "
                f"{hi:.3g}], FitOptions.bounds): the data pull it further; its standard "
                "error is meaningless there"
            )
            stderr[n] = float("nan")  # the map's vanishing slope would report ~0
        elif kind == "log" and u_i < math.log(floor) - 15.0:
            notes.append(
                f"{n} was driven to its lower bound 0 ({v:.3g}): the data prefer "
                f"{n} = 0; its standard error is meaningless there"
            )
        elif not np.isfinite(e):
            notes.append(
                f"{n} is not identifiable from these data (singular information "
                "matrix, standard error reported as inf); its value is arbitrary"
            )
        elif v != 0 and abs(e / v) > 1.0:
            notes.append(
                f"{n} is poorly determined: standard error {abs(e / v) * 100:.0f} % of its value"
            )
    weight = np.asarray(rows.weight)
    used = weight[:, 0] > 0
    pred = np.asarray(out["pred"])
    data = dict(
        slip=rows.slip[used],
        slip_angle=rows.slip_angle[used],
        load=rows.load[used],
        radius=rows.radius[used],
        width=rows.width[used],
        grouser_height=rows.grouser_height[used],
        drawbar_pull=rows.measured[used, 0],
        side_force=rows.measured[used, 1],
        has_side_force=(weight[:, 1] > 0)[used],
        fit_drawbar_pull=pred[used, 0],
        fit_side_force=pred[used, 1],
    )
    rms, per_angle = residual_stats(data)
    dof = int(out["m"]) - len(names)
    status = int(out["status"])
    converged = status == tj.RESULTS.successful
    it = int(out["iterations"])
    msg = lm_message(int(out["reason"]), it)
    failed = int(out["failed"])
    if failed:
        # The fit carries the worst status of its parts: rows off their contract
        # (a load the wheel cannot carry with this soil) make it unsuccessful.
        row_status = np.asarray(out["row_status"])[: len(labels)]
        bad = np.flatnonzero(row_status != tj.RESULTS.successful)
        if converged:
            status = int(row_status[bad].max())
        log_names = sorted({labels[i][0] for i in bad})
        where = ", ".join(str(labels[i][1]) for i in bad[:20]) + (
            f", ... and {bad.size - 20} more" if bad.size > 20 else ""
        )
        msg += (
            f"; sinkage solve failed on {failed} rows at the optimum "
            f"(log "
            f"{', '.join(map(repr, log_names))}, lines/rows {where})"
        )
    if excluded:
        msg += f"; {len(excluded)} rows outside the model's domain left out"
    return FitResult(
        soil=soil,
        names=names,
        values=values,
        stderr=stderr,
        covariance=cov,
        correlation=corr,
        units={n: UNITS[n] for n in names},
        cost=cost,
        chi2=float(out["chi2"]),
        dof=dof,
        reduced_chi2=float(out["chi2"]) / max(dof, 1),
        rms=rms,
        per_angle=per_angle,
        converged=converged,
        iterations=it,
        message=msg,
        identifiability=tuple(notes),
        start_costs=out["start_costs"],
        final_costs=out["final_costs"],
        n_rows=int(used.sum()),
        failed_rows=failed,
        data=data,
        status=status,
        excluded=tuple(excluded),
    )
