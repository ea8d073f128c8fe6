"""`terrajax report`, the paper-comparison half: slope limits, sensitivities, figure curves.

Also the model's Fig. 5 sweep beside the log's rows and the Fig. 8 (a)
traction, evaluated in one call (`model_forces`).

For the paper's rover configurations (`terrajax.rovers.ishigami2006`) on a
given soil: the climbing limits (Table 2 analogue) and the crossing limits
for each steering case (Fig. 11 analogue), each row beside the paper's value
from `terrajax.paper`; the gradient of every climbing limit with respect to
the fitted soil parameters (exact, through the implicit solves) and the
standard error propagated from the fit covariance; and the curves of the
paper's Figs. 6/7, 8 and 11 analogues. `terrajax_app._report` runs these as
steps of the pipeline.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5 (Table 2, Figs. 6-8, 11).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import terrajax as tj
from terrajax import paper

__all__ = [
    "PAPER_TABLE2",
    "PAPER_TRAVERSE",
    "STEERING",
    "FIGURE_SLOPES_DEG",
    "climbing_limits",
    "crossing_limits",
    "figure_curves",
    "figure_operating_points",
    "figure_traction_loads",
    "model_forces",
    "SWEEP_SLIPS",
    "SWEEP_ANGLES_DEG",
    "finite_or_none",
    "sensitivities",
]

#: The paper's published values (one home: `terrajax.paper`), under the
#: names the report uses.
PAPER_TABLE2 = paper.TABLE2
PAPER_TRAVERSE = paper.TRAVERSE
STEERING = paper.TRAVERSE_STEERING_DEG


def _deg(x) -> float:
    return float(np.degrees(float(x)))


def finite_or_none(x) -> float | None:
    """float(x), or None where it is not finite (JSON has no NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


def climbing_limits(soil, gravity_name, gravity, tick):
    """Max slope climbing straight up, each motor x configuration, paper Table 2 beside (Earth).

    Returns:
        (rows, gradients): the table rows, and per (motor, config) the
        derivative of the limit (rad) with respect to every soil field, as a
        `Soil` of partial derivatives (see `sensitivities`).
    """
    import terrajax as tj

    rows, gradients = [], {}
    for motor in "AB":
        for config in "AB":
            rover = tj.rovers.ishigami2006(motor, config, gravity=gravity)
            gradients[motor, config], res = _climbing_limit_and_gradient(soil, rover)
            paper = PAPER_TABLE2[(motor, config)] if gravity_name == "earth" else (None, None)
            rows.append(
                dict(
                    gravity=gravity_name,
                    motor=motor,
                    config=config,
                    slope_deg=_deg(res.slope),
                    limit=str(res.limit),
                    mobility_deg=_deg(res.mobility_slope),
                    trafficability_deg=_deg(res.trafficability_slope),
                    tipover_deg=_deg(res.tipover_slope),
                    soil_failure_deg=_deg(res.soil_failure_slope),
                    torque_bound_deg=_deg(res.torque_bound),
                    slip=float(np.max(np.asarray(res.operating_point.slip))),
                    loads_n=np.asarray(res.operating_point.loads).round(3).tolist(),
                    torques_nm=np.asarray(res.operating_point.torques).round(4).tolist(),
                    paper_deg=paper[0],
                    paper_limit=paper[1],
                )
            )
            tick.advance()
    return rows, gradients


def crossing_limits(soil, gravity_name, gravity, tick):
    """Max slope crossing (heading 90 deg), each steering case, paper Fig. 11 beside (Earth)."""
    import terrajax as tj

    rows = []
    for label, steer_deg in STEERING.items():
        rover = tj.rovers.ishigami2006(
            "B", "A", gravity=gravity, steering=jnp.radians(jnp.array(steer_deg))
        )
        res = tj.max_slope(soil, rover, math.pi / 2)
        op = res.operating_point
        rows.append(
            dict(
                gravity=gravity_name,
                steering=label,
                slope_deg=_deg(res.slope),
                limit=str(res.limit),
                soil_failure_deg=_deg(res.soil_failure_slope),
                slip_angle_deg=_deg(op.slip_angle),
                yaw_differential=finite_or_none(op.yaw_differential),
                paper_deg=PAPER_TRAVERSE[label] if gravity_name == "earth" else None,
            )
        )
        tick.advance()
    return rows


def sensitivities(fit, gradients, tick):
    """d(climbing limit)/d(fitted parameter) and the propagated standard error.

    Args:
        fit: The `FitResult` (its free parameters and covariance).
        gradients: `climbing_limits`' gradients on Earth, per (motor, config).
        tick: Progress.
    """
    names = list(fit.names) if fit is not None else []
    fields = [("kphi" if n == "kphi_eff" else n) for n in names]
    rows = []
    for motor in "AB":
        for config in "AB":
            if not fields:
                rows.append(dict(motor=motor, config=config, gradient={}, stderr_deg=None))
                continue
            full = gradients[motor, config]
            grad = np.array([float(getattr(full, f)) for f in fields])
            cov = np.asarray(fit.covariance)
            finite = np.isfinite(np.diag(cov))
            var = float(grad[finite] @ cov[np.ix_(finite, finite)] @ grad[finite])
            rows.append(
                dict(
                    motor=motor,
                    config=config,
                    gradient_deg_per_unit={n: float(np.degrees(g)) for n, g in zip(names, grad)},
                    # Change of the limit for a one-standard-error change of each parameter.
                    deg_per_stderr={
                        n: finite_or_none(np.degrees(g) * fit.stderr[n])
                        for n, g in zip(names, grad)
                    },
                    stderr_deg=float(np.degrees(math.sqrt(max(var, 0.0)))),
                )
            )
            tick.advance()
    return rows


#: Slopes of the figures' curves (Figs. 6/7, 8, 11 analogues), deg.
FIGURE_SLOPES_DEG = np.arange(0.0, 36.5, 1.0)


def _nan_where(values, keep):
    values = np.asarray(values, float)
    keep = np.asarray(keep, bool).reshape(keep.shape + (1,) * (values.ndim - keep.ndim))
    return np.where(keep, values, np.nan)


def _concrete(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def figure_traction_loads():
    """Motor-B Config-A climbing on Earth, and its wheel loads at each figure slope.

    The traction of the Fig. 8 (a) analogue is the `wheel_forces` drawbar
    pull of these wheels at s = 1, beta = 0 (`figure_curves`, ``"pull"``).

    Returns:
        (rover, loads in N of shape (slopes, wheels)).
    """
    import terrajax as tj

    rover = tj.rovers.ishigami2006("B", "A")
    return rover, np.asarray(tj.wheel_loads(rover, np.radians(FIGURE_SLOPES_DEG), 0.0))


def figure_operating_points(soil):
    """The operating points behind the figure curves, Earth (their slow part).

    They need the soil only, not the limits, so the report computes them
    alongside the slope limits. Climbing (heading 0): Config-A and Config-B
    with Motor-B. Crossing (heading 90 deg, Motor-B, Config-A): each
    steering case. Every array is NumPy (the work is done when this returns).
    """
    import terrajax as tj

    slopes = np.radians(FIGURE_SLOPES_DEG)
    climb = {
        config: _concrete(
            tj.operating_point(soil, tj.rovers.ishigami2006("B", config), slopes, 0.0)
        )
        for config in "AB"
    }
    cross, ratio = {}, None
    for label, steer_deg in STEERING.items():
        steered = tj.rovers.ishigami2006("B", "A", steering=jnp.radians(jnp.array(steer_deg)))
        op = _concrete(tj.operating_point(soil, steered, slopes, math.pi / 2))
        cross[label] = op
        if ratio is None:  # Fig. 8 (b): the first case (no steering)
            ratio = tj.soil_failure_ratio(soil, steered, op.forces, op.loads, slopes, math.pi / 2)
    return dict(climbing=climb, crossing=cross, soil_ratio=np.asarray(ratio))


def figure_curves(points, climbing, crossing):
    """Curves of the paper's Figs. 6/7, 8 and 11 analogues, Earth.

    Climbing (heading 0): per-wheel resistance torque and steady slip against
    slope for Config-A and Config-B (the motor only sets the limit line), and
    the traction load L = m g sin(alpha) beside the available traction
    sum F_x at s = 1. Crossing (heading 90 deg, Motor-B, Config-A): for each
    steering case the steady body slip angle, |sum F| at the steady state and
    the soil-failure ratio. Where no steady state exists the curves are NaN.

    Args:
        points: From `figure_operating_points`, with ``pull`` (the wheel forces
            at `figure_traction_loads`, s = 1) and ``weight`` (m g, N).
        climbing, crossing: The limit rows (`climbing_limits`,
            `crossing_limits`): the curves' limit lines.
    """
    slopes = np.radians(FIGURE_SLOPES_DEG)
    torque = {}
    for config, op in points["climbing"].items():
        steady = op.status == 0
        torque[f"Config-{config}"] = dict(
            slopes_deg=FIGURE_SLOPES_DEG,
            torques_nm=_nan_where(op.torques, steady).round(5),
            slip=_nan_where(op.slip, steady).round(6),
        )
    weight, pull = points["weight"], points["pull"]
    earth = {(r["motor"], r["config"]): r for r in climbing if r["gravity"] == "earth"}
    climb = dict(
        slopes_deg=FIGURE_SLOPES_DEG,
        load_n=(weight * np.sin(slopes)).round(4),
        traction_n=_nan_where(pull.drawbar_pull.sum(-1), pull.status.max(-1) == 0).round(4),
        limit_deg=earth[("B", "A")]["slope_deg"],
        limit=earth[("B", "A")]["limit"],
    )
    cross_rows = {r["steering"]: r for r in crossing if r["gravity"] == "earth"}
    drift, cross = {}, None
    for label, op in points["crossing"].items():
        steady = op.status == 0
        row = cross_rows[label]
        drift[label] = dict(
            slopes_deg=FIGURE_SLOPES_DEG,
            slip_angle_deg=_nan_where(np.degrees(op.slip_angle), steady).round(4),
            limit_deg=row["slope_deg"],
            limit=row["limit"],
        )
        if cross is None:  # Fig. 8 (b): the first case (no steering)
            need = np.sin(slopes)[:, None] * np.array([0.0, 1.0])
            residual = op.residual[:, :2]
            traction = (residual + need) * weight
            # Within the bulldozing dead band (beta_v = 0) the balance holds as a static
            # reaction that is not in the wheel forces: no traction value to draw there.
            steady = steady & np.all(np.abs(residual) < 1e-6, -1)
            cross = dict(
                slopes_deg=FIGURE_SLOPES_DEG,
                load_n=(weight * np.sin(slopes)).round(4),
                traction_n=_nan_where(np.hypot(*traction.T), steady).round(4),
                soil_ratio=_nan_where(points["soil_ratio"], steady).round(5),
                limit_deg=row["slope_deg"],
                limit=row["limit"],
                steering=label,
            )
    return dict(torque=torque, traction=dict(climbing=climb, crossing=cross), drift=drift)


def _climbing_limit(soil, rover):
    res = tj.max_slope(soil, rover, 0.0)
    return res.slope, res


# The climbing limit and its derivative with respect to every soil field, in
# one function compiled once for all rover configurations and both gravities:
# the limits and the sensitivities share it, where a plain `max_slope` would
# compile a second program (6.7 s of the report's 96). Reverse mode: traced,
# lowered, compiled and run for the 8 calls in 6.4-6.5 s against 7.4 s for
# `jacfwd` (session 12, one thread; in session 3 forward mode compiled in 16 s
# against 20 s). A module-level function (not the `grad` closure itself), so
# that terrajax's program cache can key it.
@tj.jit(latency_bound=True)
def _climbing_limit_and_gradient(soil, rover):
    return jax.grad(_climbing_limit, has_aux=True)(soil, rover)


SWEEP_SLIPS = np.linspace(0.0, 0.8, 41)
SWEEP_ANGLES_DEG = np.arange(0.0, 31.0, 5.0)


def model_forces(fit, fitted, ref_log):
    """The fitted model over slip x slip angle at the log's median load (Fig. 5), with
    the log's rows there, and the traction at s = 1 of Fig. 8 (a), in one
    `wheel_forces` call (one compiled program for both; the wheel per state).

    Returns:
        (sweep results, dict(pull=`WheelForces` per slope x wheel, weight=m g in N)).
    """
    import terrajax as tj

    wheel = ref_log.wheel if ref_log is not None else tj.Wheel(radius=0.09, width=0.11)
    load = (
        float(np.median(np.asarray(ref_log.load)[np.asarray(ref_log.mask)]))
        if ref_log is not None
        else 64.7
    )
    rover, loads = figure_traction_loads()
    slip, angle = np.meshgrid(SWEEP_SLIPS, np.radians(SWEEP_ANGLES_DEG), indexing="ij")
    n_sweep = slip.size

    def both(sweep_part, pull_part):
        # A rover's wheel fields may be per wheel: they broadcast against (slope, wheel).
        parts = [np.broadcast_to(np.asarray(sweep_part, float), (n_sweep,))]
        pull = np.broadcast_to(np.asarray(pull_part, float), loads.shape).ravel()
        return np.concatenate(parts + [pull])

    forces = tj.wheel_forces(
        fitted,
        jax.tree_util.tree_map(both, wheel, rover.wheel),
        both(load, loads),
        both(slip.ravel(), 1.0),
        both(angle.ravel(), 0.0),
        throw=False,
    )
    sweep_part, pull = (
        jax.tree_util.tree_map(lambda x, sl=sl, sh=sh: np.asarray(x)[sl].reshape(sh), forces)
        for sl, sh in ((slice(None, n_sweep), slip.shape), (slice(n_sweep, None), loads.shape))
    )
    out = dict(
        load_n=load,
        slip=SWEEP_SLIPS,
        slip_angle_deg=SWEEP_ANGLES_DEG,
        drawbar_pull_n=sweep_part.drawbar_pull,
        side_force_n=sweep_part.side_force,
        torque_nm=sweep_part.torque,
        status=sweep_part.status,
        rows=None,
    )
    if fit is not None:
        d = fit.data
        # Only the rows at the plotted load (the lines are for one load).
        near = np.abs(np.asarray(d["load"]) / load - 1.0) < 0.05
        out["rows"] = {
            k: np.asarray(d[k])[near] for k in ("slip", "slip_angle", "drawbar_pull", "side_force")
        }
    return out, dict(pull=pull, weight=float(rover.mass * rover.gravity))
