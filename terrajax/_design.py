"""Rover design tools: traction efficiency, motor sizing, design optimisation.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._buckets import BUCKET_STATES, run_bucketed
from ._climb import straight_limits
from ._contact import DEFAULT_NODES
from ._gravity import EARTH
from ._jit import jit
from ._limits import LIMITS, max_slope, max_slope_climbing_jit
from ._operating_point import unchecked_operating_point
from ._params import Soil, Wheel
from ._rover import Rover
from ._wheel_forces import wheel_forces_jit
from ._slope_result import combine_limits

__all__ = [
    "DesignResult",
    "TractionEfficiency",
    "optimise_design",
    "required_torque",
    "traction_efficiency",
]


class TractionEfficiency(NamedTuple):
    """Result of `traction_efficiency`.

    Attributes:
        slip: Slip grid, -.
        drawbar_pull: F_x, N.
        torque: T_R, N*m.
        effectiveness: Slip-traction effectiveness F_x / s, N (paper §4.2).
        power_efficiency: F_x (1 - s) r / T_R, - (drawbar power / shaft power).
        best_slip: Slip maximising F_x / s on the grid (refined), -.
        best_effectiveness: F_x / s there, N.
    """

    slip: jax.Array
    drawbar_pull: jax.Array
    torque: jax.Array
    effectiveness: jax.Array
    power_efficiency: jax.Array
    best_slip: jax.Array
    best_effectiveness: jax.Array


def traction_efficiency(
    soil: Soil,
    wheel: Wheel,
    load,
    slip_angle=0.0,
    *,
    slips=None,
    gravity=EARTH,
    nodes: int = DEFAULT_NODES,
) -> TractionEfficiency:
    """Slip-traction effectiveness F_x/s and the slip that maximises it.

    The paper (§4.2) recommends driving at the slip that maximises the
    drawbar pull per unit slip. F_x/s is singular at s = 0 (F_x(0) != 0), so
    the grid starts above 0; the optimum is refined by a parabola through
    the best grid point and its neighbours.

    Args:
        soil, wheel: Parameters.
        load: Normal load, N (scalar).
        slip_angle: rad.
        slips: Slip grid in (0, 1]; default 200 points in [0.005, 1].
        gravity: m/s^2.
        nodes: Quadrature nodes per panel.

    Returns:
        `TractionEfficiency`.
    """
    slips = jnp.linspace(0.005, 1.0, 200) if slips is None else jnp.asarray(slips)
    load_b, slip_b, beta_b = jnp.broadcast_arrays(
        jnp.asarray(load, slips.dtype), slips, jnp.asarray(slip_angle, slips.dtype)
    )
    # The compiled kernel, padded like `wheel_forces` (so it shares that
    # function's compilations), then a small compiled post-processing; it used
    # to run the kernel op by op (~4 s a call).
    args = (soil, wheel, load_b, slip_b, beta_b, gravity)
    f = run_bucketed(wheel_forces_jit, args, (2, 3, 4), load_b.shape, BUCKET_STATES, nodes)
    return _traction_efficiency_jit(wheel, slips, f)


def _traction_efficiency(wheel, slips, f):
    positive = slips > 0
    eff = jnp.where(positive, f.drawbar_pull / jnp.where(positive, slips, 1.0), -jnp.inf)
    power = f.drawbar_pull * (1 - slips) * wheel.radius / f.torque
    k = jnp.clip(jnp.argmax(eff), 1, slips.shape[0] - 2)
    x0, x1, x2 = slips[k - 1], slips[k], slips[k + 1]
    y0, y1, y2 = eff[k - 1], eff[k], eff[k + 1]
    denom = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / denom
    b = (x2**2 * (y0 - y1) + x1**2 * (y2 - y0) + x0**2 * (y1 - y2)) / denom
    vertex = jnp.where(a < 0, -b / (2 * jnp.where(a < 0, a, -1.0)), x1)
    best = jnp.clip(vertex, x0, x2)
    # The parabola a x^2 + b x + c through the three points, at its vertex.
    best_eff = jnp.where(a < 0, a * (best**2 - x1**2) + b * (best - x1) + y1, y1)
    return TractionEfficiency(
        slip=slips,
        drawbar_pull=f.drawbar_pull,
        torque=f.torque,
        effectiveness=eff,
        power_efficiency=power,
        best_slip=best,
        best_effectiveness=best_eff,
    )


_traction_efficiency_jit = jit(_traction_efficiency)


# --------------------------------------------------------------------------
# Motor sizing.


def _required_torque(soil, rover, slope, s_max, nodes):
    op = unchecked_operating_point(soil, rover, slope, 0.0, s_max, nodes, True)
    return jnp.max(op.torques, -1), op.status


_required_torque_jit = jit(_required_torque, latency_bound=True, static_argnames=("nodes",))


def required_torque(soil: Soil, rover: Rover, slope=None, *, s_max=1.0, nodes: int = DEFAULT_NODES):
    """Smallest motor torque limit for which climbing `slope` is not mobility-limited.

    It is max_i T_R,i at the steady operating point climbing straight up.
    With `slope=None` the target is the rover's trafficability limit: the
    returned torque is the smallest limit that makes `max_slope` binding on
    trafficability (or tip-over) instead of mobility.

    Args:
        soil, rover: Parameters (the rover's own torque limit is ignored).
        slope: Target slope, rad, or None for the trafficability limit.
        s_max: Largest admissible slip.
        nodes: Quadrature nodes per panel.

    Returns:
        (torque, status): N*m, and a `RESULTS` code (no_steady_state when
        the slope exceeds the trafficability limit, tipover beyond tip-over).
        Differentiable (implicit).
    """
    if slope is None:
        big = rover.replace(torque_limit=jnp.full_like(jnp.asarray(rover.torque_limit), 1e9))
        res = max_slope(soil, big, 0.0, s_max=s_max, nodes=nodes)
        slope = res.slope - 1e-9
    return _required_torque_jit(soil, rover, slope, s_max, nodes)


# --------------------------------------------------------------------------
# Design optimisation.


class DesignResult(NamedTuple):
    """Result of `optimise_design`.

    Attributes:
        params: Optimised design parameters (same pytree as `init`).
        slope: max_slope of the optimised design, rad.
        objective: Final objective (slope - penalty), rad.
        history: (steps,) objective per step (at the parameters before the step).
        limit_code: Criterion binding at the optimised design (index into `LIMITS`).
        params_history: (steps + 1,) list of the parameters, `init` first.
    """

    params: Any
    slope: jax.Array
    objective: jax.Array
    history: np.ndarray
    limit_code: jax.Array = None
    params_history: list = None

    @property
    def limit(self):
        """Binding criterion at the optimised design ("mobility", ...)."""
        return LIMITS[int(self.limit_code)]


def _design_slope(soil, rover, s_max, nodes):
    """Straight-climb slope and its limit code, without the operating point."""
    alpha_m, alpha_t, alpha_tip, _, _, alpha_s = straight_limits(soil, rover, s_max, nodes)
    return combine_limits(alpha_m, alpha_t, alpha_tip, alpha_s)


def _evaluate_eagerly(soil, make_rover, penalty, params, s_max, nodes):
    """Objective, slope and code at `params` by max_slope's compiled climbing search.

    The objective is defined as max_slope's straight-climb slope; its compiled
    search (one per rover pytree structure, dtypes and `nodes`) is shared with
    every `max_slope` call on such a rover, so `steps=0` compiles nothing new
    for any make_rover or penalty. The slope is NaN where max_slope's is (a
    soil that cannot carry the rover).
    """
    res = max_slope_climbing_jit(soil, make_rover(params), s_max, nodes)
    value = res.slope if penalty is None else res.slope - penalty(params)
    return value, res.slope, res.limit_code


def _optimise_loop(soil, params, *, make_rover, penalty, optimizer, steps, s_max, nodes):
    """`steps` optax updates and a final evaluation in one `lax.scan`.

    The scan runs steps + 1 passes, each evaluating the objective and its
    gradient once (one traced slope solver); the last pass only evaluates.
    """
    import optax

    def objective(p):
        slope, code = _design_slope(soil, make_rover(p), s_max, nodes)
        value = slope if penalty is None else slope - penalty(p)
        return value, (slope, code)

    value_and_grad = jax.value_and_grad(objective, has_aux=True)

    def body(carry, k):
        p, state = carry
        (value, (slope, code)), grad = value_and_grad(p)
        neg = jax.tree_util.tree_map(jnp.negative, grad)  # optax minimises
        updates, new_state = optimizer.update(neg, state, p)
        new_p = optax.apply_updates(p, updates)
        last = k == steps
        new_p = jax.tree_util.tree_map(lambda a, b: jnp.where(last, a, b), p, new_p)
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(last, a, b), state, new_state)
        return (new_p, new_state), (value, slope, code, new_p)

    state = optimizer.init(params)
    (final, _), (values, slopes, codes, trail) = jax.lax.scan(
        body, (params, state), jnp.arange(steps + 1)
    )
    return final, values, slopes[-1], codes[-1], trail


def _optimise(soil, params, learning_rate, s_max, *, make_rover, penalty, optimizer, steps, nodes):
    """`_optimise_loop` with the default optimiser (Adam, cosine decay) where none is given.

    The learning rate and s_max are traced, so that changing them compiles nothing new.
    """
    import optax

    if optimizer is None:
        schedule = optax.cosine_decay_schedule(learning_rate, max(steps, 1), 0.02)
        optimizer = optax.adam(schedule)
    return _optimise_loop(
        soil,
        params,
        make_rover=make_rover,
        penalty=penalty,
        optimizer=optimizer,
        steps=steps,
        s_max=s_max,
        nodes=nodes,
    )


#: One compilation per (make_rover, penalty, optimizer, steps, nodes) and parameter
#: structure: a second `optimise_design` call with the same functions (another
#: soil, init, learning rate or s_max) reuses it. The cache holds those functions.
_optimise_jit = jit(
    _optimise, static_argnames=("make_rover", "penalty", "optimizer", "steps", "nodes")
)


def optimise_design(
    soil: Soil,
    make_rover: Callable[[Any], Rover],
    init,
    *,
    penalty: Callable[[Any], Any] | None = None,
    steps: int = 60,
    learning_rate: float = 0.005,
    optimizer=None,
    s_max=1.0,
    nodes: int = DEFAULT_NODES,
) -> DesignResult:
    """Maximise the straight-climb slope over design parameters with optax.

    The objective is `max_slope(soil, make_rover(params)).slope -
    penalty(params)`, differentiated implicitly (see `max_slope`). The climb
    angle is a min over criteria and a max over wheels, so it has kinks
    (where two wheels bind at once, typically the optimum of a centre-of-mass
    shift): plain gradient ascent oscillates across such a kink; Adam with a
    decaying step (the default: cosine decay to 2 % of `learning_rate`)
    settles on it to within a fraction of the final step.

    The whole optimisation (`make_rover`, `penalty`, the slope, its
    gradient and the optax update) runs in one compiled `jax.lax.scan`, with
    no host round trip per step. It is compiled once per `make_rover`,
    `penalty`, `optimizer`, `steps`, `nodes` and parameter structure: call it
    again with the same functions (not new lambdas) and another soil, `init`,
    `learning_rate` or `s_max`, and the compiled loop is reused. `steps=0` just
    evaluates `init`, through max_slope's compiled climbing search (shared
    with `max_slope` calls per rover structure and `nodes`).

    Args:
        soil: `Soil`.
        make_rover: params -> `Rover`, traceable and differentiable (e.g.
            `lambda p: rover.shift_cg(p["dx"])`; `Rover(...)` and `.replace`
            work too, no validation of tracers happens).
        init: Initial params pytree (of float arrays).
        penalty: Optional params -> scalar (rad) subtracted from the slope
            (a mass or power penalty), traceable.
        steps: Optimiser steps.
        learning_rate: Peak step size of the default optimiser.
        optimizer: An `optax.GradientTransformation` (default Adam with a
            cosine decay).
        s_max, nodes: As for `max_slope`.

    Returns:
        `DesignResult` (`.params`, `.slope`, `.limit`, `.history`).
    """
    params = jax.tree_util.tree_map(jnp.asarray, init)
    if steps == 0:
        value, slope, code = _evaluate_eagerly(soil, make_rover, penalty, params, s_max, nodes)
        return DesignResult(
            params=params,
            slope=slope,
            objective=value,
            history=np.zeros((0,)),
            limit_code=code,
            params_history=[params],
        )
    kwargs = dict(make_rover=make_rover, penalty=penalty, optimizer=optimizer, steps=steps)
    try:
        hash(tuple(kwargs.values()))
        run = functools.partial(_optimise_jit, nodes=nodes, **kwargs)
    except TypeError:  # an unhashable optimizer or callable: compiled for this call only
        run = jit(lambda *a: _optimise(*a, nodes=nodes, **kwargs))
    final, values, slope, code, trail = run(soil, params, learning_rate, s_max)
    values = np.asarray(values)
    trail = [params] + [jax.tree_util.tree_map(lambda x, i=i: x[i], trail) for i in range(steps)]
    return DesignResult(
        params=final,
        slope=slope,
        objective=values[-1],
        history=values[:steps],
        limit_code=code,
        params_history=trail,
    )
