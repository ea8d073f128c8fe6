"""Result types of a soil fit: `FitResult`, per-angle residual statistics.

Everything here is host-side NumPy/Python: the compiled core returns arrays
and `fitting._fit_result.make_result` turns them into these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

import terrajax as tj

__all__ = [
    "FitResult",
    "AngleStats",
    "IdentifiabilityWarning",
    "UNITS",
    "angle_groups",
    "residual_stats",
]

#: Unit per fitted-parameter label: the soil's own (`terrajax.Soil.units`),
#: plus the single-width combination K = kc/b + kphi.
UNITS = {**tj.Soil.units(), "kphi_eff": tj.Soil.units()["kphi"]}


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
        converged: Whether the final Levenberg-Marquardt run met a tolerance at
            a finite cost (never for a non-finite cost).
        iterations: Iterations of the final run (screening not counted).
        message: Human-readable convergence summary.
        identifiability: Notes on parameters the data cannot pin down.
        start_costs: Cost reached by each start after screening (NaN without
            screening: one start, or ``screen_iter=0``).
        final_costs: Final cost of each start run to completion (the best
            ``polish`` after screening; NaN for the others). `cost` is the
            lowest among those whose rows all carry their load (every sinkage
            solve succeeds), or among all when none does.
        n_rows: Rows used.
        failed_rows: Rows whose sinkage solve failed at the optimum.
        data: Per-row arrays (slip, slip_angle, load, radius, width,
            drawbar_pull, side_force, has_side_force, fit_drawbar_pull,
            fit_side_force) of the rows used.
        status: `terrajax.RESULTS` code, the worst of the final
            Levenberg-Marquardt run (successful only when a tolerance was met
            at a finite cost) and of the rows' sinkage solves at the optimum
            (e.g. load_exceeds_capacity when the fitted soil cannot carry a
            row's load; `message` names those rows' lines).
        excluded: Rows left out of the fit as outside the model's domain,
            as ``(log name, line, reason)``; ``line`` is the CSV line
            (header = 1) or, for a log not read from a file, the 0-based row
            index.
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
    status: int = 0
    excluded: tuple[tuple[str, int, str], ...] = ()
    final_costs: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (angles in the soil in rad, phi also in deg)."""
        soil = {k: float(v) for k, v in self.soil.as_dict().items()}
        return _nan_to_none(
            dict(
                soil=soil,
                phi_deg=math.degrees(soil["phi"]),
                names=list(self.names),
                values=self.values,
                stderr=self.stderr,
                units=self.units,
                correlation=_nan_to_none(self.correlation.tolist()),
                covariance=_nan_to_none(self.covariance.tolist()),
                cost=self.cost,
                chi2=self.chi2,
                dof=self.dof,
                reduced_chi2=self.reduced_chi2,
                rms=self.rms,
                per_angle=[a._asdict() for a in self.per_angle],
                converged=self.converged,
                iterations=self.iterations,
                message=self.message,
                identifiability=list(self.identifiability),
                start_costs=_nan_to_none(np.asarray(self.start_costs).tolist()),
                final_costs=_nan_to_none(
                    np.asarray(
                        np.nan if self.final_costs is None else self.final_costs, float
                    ).tolist()
                ),
                n_rows=self.n_rows,
                failed_rows=self.failed_rows,
                status=self.status,
                excluded=[list(e) for e in self.excluded],
            )
        )

    def summary(self) -> str:
        """A printable table of parameters, errors and per-angle residuals."""
        lines = [
            f"fit: {self.message}; {self.n_rows} rows, chi2/dof = "
            f"{self.reduced_chi2:.4g} ({self.dof} dof)"
        ]
        for name in self.names:
            v, e = self.values[name], self.stderr[name]
            rel = abs(e / v) * 100 if v else float("nan")
            extra = (
                f"  ({math.degrees(v):.3f} +- {math.degrees(e):.3f} deg)" if name == "phi" else ""
            )
            lines.append(
                f"  {name:9s} = {v:13.6g} +- {e:10.3g} {self.units[name]:10s} ({rel:.2g} %){extra}"
            )
        lines.append("  slip angle  rows  load N  RMS Fx N (% load)  RMS Fy N (% load)")
        for a in self.per_angle:
            lines.append(
                f"  {a.slip_angle_deg:8.1f}°  {a.n:4d}  {a.mean_load_n:6.1f}  "
                f"{a.rmse_drawbar_pull_n:8.3f} ({a.rmse_drawbar_pull_pct:5.2f})  "
                f"{a.rmse_side_force_n:8.3f} ({a.rmse_side_force_pct:5.2f})"
            )
        lines += [f"  note: {n}" for n in self.identifiability]
        if self.excluded:
            lines.append(
                f"  note: {len(self.excluded)} rows outside the model's domain were "
                "left out (FitResult.excluded)"
            )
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


def angle_groups(angles_rad: np.ndarray, tol_deg: float = 2.5) -> np.ndarray:
    """Group label per row: rows whose |slip angle| differ by gaps of at most `tol_deg`.

    Args:
        angles_rad: Slip angle per row, rad.
        tol_deg: Largest gap inside one group, deg.

    Returns:
        Integer label per row, 0 for the smallest |slip angle| group.
    """
    deg = np.degrees(np.abs(angles_rad))
    order = np.argsort(deg)
    labels = np.empty(deg.size, int)
    g = 0
    for i, idx in enumerate(order):
        if i and deg[idx] - deg[order[i - 1]] > tol_deg:
            g += 1
        labels[idx] = g
    return labels


def residual_stats(data: dict[str, np.ndarray]) -> tuple[dict[str, float], tuple[AngleStats, ...]]:
    e_dp = data["fit_drawbar_pull"] - data["drawbar_pull"]
    has = data["has_side_force"]
    e_sf = data["fit_side_force"] - data["side_force"]
    load = data["load"]

    def rms(x):
        return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")

    overall = dict(
        rmse_drawbar_pull_n=rms(e_dp),
        rmse_side_force_n=rms(e_sf[has]),
        rmse_drawbar_pull_pct=100 * rms(e_dp) / float(np.mean(load)),
        rmse_side_force_pct=100 * rms(e_sf[has]) / float(np.mean(load[has]))
        if has.any()
        else float("nan"),
    )
    labels = angle_groups(data["slip_angle"])
    per = []
    for g in range(labels.max() + 1 if labels.size else 0):
        sel = labels == g
        sh = sel & has
        ml = float(np.mean(load[sel]))
        per.append(
            AngleStats(
                slip_angle_deg=float(np.mean(np.degrees(np.abs(data["slip_angle"][sel])))),
                n=int(sel.sum()),
                mean_load_n=ml,
                rmse_drawbar_pull_n=rms(e_dp[sel]),
                rmse_side_force_n=rms(e_sf[sh]),
                rmse_drawbar_pull_pct=100 * rms(e_dp[sel]) / ml,
                rmse_side_force_pct=100 * rms(e_sf[sh]) / ml,
                bias_drawbar_pull_n=float(np.mean(e_dp[sel])),
                bias_side_force_n=float(np.mean(e_sf[sh])) if sh.any() else float("nan"),
            )
        )
    return overall, tuple(per)
