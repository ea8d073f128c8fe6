"""`terrajax report`, the results dictionary: the report's parts assembled for results.json.

`terrajax_app._report` computes the parts; `assemble` turns them into the
dictionary that `terrajax_app._report_render` writes and draws from.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ._report_limits import finite_or_none

__all__ = ["DEFAULT_LOG", "NOTES", "assemble"]

#: The shipped synthetic log (paper soil and wheel, 2 % noise), by resource name.
DEFAULT_LOG = "ishigami2006_synthetic.csv"

NOTES = (
    "Limits follow the paper's §4: mobility (a wheel's resistance torque reaches its motor's "
    "limit), trafficability (no steady slip ≤ 1 balances the slope-parallel weight), tip-over "
    "(a wheel load reaches zero) and soil failure (the soil beside a wheel cannot bear its "
    "inclined load on the slope: Vesić's bearing capacity of the contact patch with load- and "
    "ground-inclination factors, the paper's §4.2 redefinition of the crossing limit). "
    "Crossing, the yaw moment is balanced by a differential wheel-speed command. The torque "
    "bound asin(Σ τ_i / r_i / (m g)) is the steepest slope the motors could climb even with no "
    "rolling resistance. The rover geometry not given in the paper (wheelbase, track, "
    "centre-of-mass height, Config-B shift) is assumed in `terrajax.rovers`. The model with the "
    "Table 1 soil is not expected to reproduce the paper's angles; the mechanism is what to read "
    "here: Motor-A mobility-limited with the forward shift raising it, Motor-B "
    "trafficability-limited and insensitive to the shift. The uncertainty is the linearised "
    "propagation of the fit covariance, not a bound. On the Moon the same rover weighs 1/6: "
    "the traction load and the wheel loads scale together, but the soil's cohesion does not, "
    "so limits move."
)


def assemble(fit, soil, logs, climbing, crossing, sensitivity, tmap) -> dict[str, Any]:
    """The results dictionary of a report from its parts (JSON-ready but for
    NumPy arrays and non-finite floats)."""
    import terrajax as tj

    logs_info = [
        dict(
            source=str(lg.source),
            name=lg.name,
            rows=int(lg.n_rows),
            radius_m=float(lg.radius),
            width_m=float(lg.width),
            synthetic="SYNTHETIC" in (lg.name or "").upper(),
        )
        for lg in logs
    ]
    truth = None
    if any(i["synthetic"] and Path(i["source"]).name == DEFAULT_LOG for i in logs_info):
        truth = {k: float(v) for k, v in tj.soils.get("ishigami2006-regolith").as_dict().items()}
    fit_dict = None
    if fit is not None:
        fit_dict = dict(
            message=fit.message,
            converged=bool(fit.converged),
            iterations=int(fit.iterations),
            reduced_chi2=float(fit.reduced_chi2),
            n_rows=int(fit.n_rows),
            names=list(fit.names),
            values={k: float(v) for k, v in fit.values.items()},
            stderr={k: finite_or_none(v) for k, v in fit.stderr.items()},
            units=dict(fit.units),
            identifiability=list(fit.identifiability),
            correlation=np.asarray(fit.correlation).round(6).tolist(),
            per_angle=[
                dict(
                    slip_angle_deg=float(a.slip_angle_deg),
                    n=int(a.n),
                    rms_drawbar_pull_pct=float(a.rmse_drawbar_pull_pct),
                    rms_side_force_pct=finite_or_none(a.rmse_side_force_pct),
                )
                for a in fit.per_angle
            ],
        )
    return dict(
        generated=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        version=tj.__version__,
        jax_version=jax.__version__,
        device=str(jax.devices()[0].device_kind),
        logs=logs_info,
        truth=truth,
        fit=fit_dict,
        soil={k: float(v) for k, v in soil.as_dict().items()},
        climbing=climbing,
        crossing=crossing,
        sensitivity=sensitivity,
        map=dict(
            slopes_deg=np.degrees(tmap.slopes).round(6).tolist(),
            headings_deg=np.degrees(tmap.headings).round(6).tolist(),
            limit_code=np.asarray(tmap.limit_code).tolist(),
            limits=list(tj.LIMITS),
            max_slope_per_heading_deg=[
                finite_or_none(v) for v in np.degrees(tmap.max_slope_per_heading())
            ],
        ),
        notes=NOTES,
    )
