"""Slope limits of a rover (paper §4): mobility, trafficability, tip-over.

`max_slope` finds, for one heading, the three critical slope angles and
returns the smallest with the criterion that binds:

* tip-over: the smallest alpha with min_i N_i(alpha) = 0, in closed form;
* trafficability: climbing straight up, the alpha with
  sum_i F_x,i(s_max, N_i(alpha)) = m g sin(alpha) (drawbar pull grows with
  slip in this model, so the largest traction is at s_max);
* mobility: the alpha with max_i T_R,i(s*(alpha), N_i(alpha)) / tau_i = 1,
  s*(alpha) the steady slip.

Climbing straight up each is a scalar bracketed root in alpha whose residual
contains the steady-slip root; both roots are re-attached with
`jax.lax.custom_root`, so `jax.grad` of the returned slope with respect to
every soil and rover field is the implicit-function-theorem derivative.
Crossing a slope (heading != 0 or steering), the limit is found by bisection
on the operating-point classification (see `operating_point`); the mobility
and tip-over angles are then re-attached implicitly too, the trafficability
angle is not (see `max_slope`).

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._contact import DEFAULT_NODES
from ._params import Soil, Wheel, check_finite_array
from ._results import RESULTS
from ._rover import (SLIP_MIN, OperatingPoint, Rover, _is_straight, _newton_balance,
                     _operating_point, _rover_forces, _tol,
                     bracketed_root, implicit_scalar_root, tipover_slope, wheel_loads)
from ._sinkage import _wheel_forces_jit

__all__ = ["LIMITS", "MaxSlope", "max_slope", "TractionEfficiency", "traction_efficiency",
           "required_torque", "TraversabilityMap", "traversability_map", "DesignResult",
           "optimise_design"]

#: Names of the limit codes (index = code); "none" means no limit below 90 deg.
LIMITS = ("mobility", "trafficability", "tipover", "none")
MOBILITY, TRAFFICABILITY, TIPOVER, NONE = range(4)

#: Margin below the tip-over angle at which the other limits are searched:
#: a wheel with N -> 0 has no steady contact to evaluate.
_TIP_MARGIN = 1e-4


class MaxSlope(NamedTuple):
    """Result of `max_slope`.

    Attributes:
        slope: Largest slope with no limit reached, rad.
        limit_code: Binding criterion as an int (index into `LIMITS`).
        mobility_slope, trafficability_slope, tipover_slope: The critical
            angle of each criterion, rad (pi/2 where it is not reached below
            the tip-over angle).
        operating_point: `OperatingPoint` at `slope`.
        status: `RESULTS` code of the search (successful, max_steps_reached).
    """

    slope: jax.Array
    limit_code: jax.Array
    mobility_slope: jax.Array
    trafficability_slope: jax.Array
    tipover_slope: jax.Array
    operating_point: OperatingPoint
    status: jax.Array

    @property
    def limit(self):
        """Binding criterion: "mobility", "trafficability", "tipover" (or "none")."""
        code = np.asarray(self.limit_code)
        if code.ndim == 0:
            return LIMITS[int(code)]
        return np.array(LIMITS, dtype=object)[code]

    @property
    def slope_deg(self):
        return np.degrees(np.asarray(self.slope))


# --------------------------------------------------------------------------
# Climbing straight up: two implicit roots in alpha, each with the slip root inside.


def _straight_residual(soil, rover, z, s_max, nodes):
    """Residuals of the straight-climb limits at z = (s_M, alpha_M, alpha_T).

    (pull balance at the mobility limit, torque at the mobility limit, pull
    balance at s_max at the trafficability limit), all dimensionless; one
    batched wheel-force evaluation (the kernel is slow to compile).
    """
    dtype = z.dtype
    alpha = jnp.stack([z[1], z[2]])
    slip = jnp.stack([z[0], jnp.asarray(s_max, dtype)])
    loads = wheel_loads(rover, alpha, 0.0)
    forces = _rover_forces(soil, rover, loads, slip, 0.0, nodes)
    pull = jnp.sum(forces.drawbar_pull, -1) / (rover.mass * rover.gravity) - jnp.sin(alpha)
    torque = jnp.max(forces.torque / rover.torque_limit, -1) - 1.0
    return jnp.stack([pull[0], torque[0], pull[1]])


def _straight_limits(soil, rover, s_max, nodes):
    """Mobility and trafficability angles climbing straight up, with derivatives.

    The roots are found without derivatives (an outer bracketed root in alpha,
    batched over the two criteria, around an inner bracketed root in the
    slip), then the 3-vector z = (s_M, alpha_M, alpha_T) is re-attached as
    one `custom_root` of `_straight_residual`: one level of implicit
    differentiation instead of nested ones (much faster to trace).
    """
    dtype = jnp.result_type(rover.mass, soil.c, rover.wheel_positions)
    tol = _tol(dtype)
    sg = jax.lax.stop_gradient
    soil0, rover0 = sg(soil), sg(rover)
    alpha_tip = tipover_slope(rover, 0.0)
    alpha_hi = sg(jnp.minimum(alpha_tip, 0.5 * math.pi) - _TIP_MARGIN).astype(dtype)
    is_t = jnp.array([True, False])  # rows: (trafficability, mobility)
    weight = rover0.mass * rover0.gravity

    def steady_slip(alpha):
        loads = wheel_loads(rover0, alpha, 0.0)

        def pull(s):
            forces = _rover_forces(soil0, rover0, loads, s, 0.0, nodes)
            return jnp.sum(forces.drawbar_pull, -1) / weight - jnp.sin(alpha)
        lo = jnp.full(jnp.shape(alpha), SLIP_MIN, dtype)
        hi = jnp.full(jnp.shape(alpha), s_max, dtype)
        # Beyond the trafficability angle no root: the end point s_max (the
        # wheels spin), a continuous extension of the torque residual.
        return bracketed_root(pull, lo, hi, tol=tol)[0]

    def f(alpha):
        slip = jnp.where(is_t, jnp.asarray(s_max, dtype), steady_slip(alpha))
        loads = wheel_loads(rover0, alpha, 0.0)
        forces = _rover_forces(soil0, rover0, loads, slip, 0.0, nodes)
        pull = jnp.sum(forces.drawbar_pull, -1) / weight - jnp.sin(alpha)
        torque = jnp.max(forces.torque / rover0.torque_limit, -1) - 1.0
        # Both increase with alpha past their limit.
        return jnp.where(is_t, -pull, torque), slip

    alpha, bracketed = bracketed_root(lambda a: f(a)[0], jnp.zeros((2,), dtype),
                                      jnp.full((2,), alpha_hi), tol=tol)
    s_m = steady_slip(alpha[1])
    a_t, a_m = alpha[0], alpha[1]
    t_found = bracketed[0]
    m_flat = ~bracketed[1] & (a_m == 0)
    # Mobility binds only below the trafficability angle (with a steady slip).
    m_found = bracketed[1] & (a_m < jnp.where(t_found, a_t, alpha_hi))
    # Masked rows get a harmless point to linearise at (double-where).
    z = jnp.stack([jnp.where(m_found, s_m, 0.5 * s_max),
                   jnp.where(m_found, a_m, 0.5 * alpha_hi),
                   jnp.where(t_found, a_t, 0.5 * alpha_hi)])

    def tangent_solve(g, rhs):
        jac = jax.vmap(g)(jnp.eye(3, dtype=dtype)).T  # columns = g(e_k)
        ok = jnp.abs(jnp.linalg.det(jac)) > 0
        sol = jnp.linalg.solve(jnp.where(ok, jac, jnp.eye(3, dtype=dtype)), rhs)
        return jnp.where(ok, sol, 0.0)

    z = jax.lax.custom_root(lambda z_: _straight_residual(soil, rover, z_, s_max, nodes),
                            sg(z), lambda _, z0: z0, tangent_solve)
    half = jnp.asarray(0.5 * math.pi, dtype)
    alpha_m = jnp.where(m_found, z[1], jnp.where(m_flat, 0.0, half))
    alpha_t = jnp.where(t_found, z[2], half)
    return alpha_m, alpha_t, alpha_tip, z[0]


def _combine(alpha_m, alpha_t, alpha_tip):
    """Binding limit = the smallest critical angle (ties: mobility first)."""
    candidates = jnp.stack(jnp.broadcast_arrays(alpha_m, alpha_t, alpha_tip), -1)
    code = jnp.argmin(candidates, -1)
    slope = jnp.min(candidates, -1)
    code = jnp.where(slope >= 0.5 * math.pi, NONE, code)
    return slope, code.astype(jnp.int32)


def _max_slope_straight(soil, rover, s_max, nodes):
    alpha_m, alpha_t, alpha_tip, _ = _straight_limits(soil, rover, s_max, nodes)
    slope, code = _combine(alpha_m, alpha_t, alpha_tip)
    # The operating point at the limit, without derivatives (tracing its own
    # implicit solve again would double the compile time). At the
    # trafficability limit the steady slip is s_max: evaluate a hair below.
    sg = jax.lax.stop_gradient
    at = sg(slope) - jnp.where(code == TRAFFICABILITY, 1e-9, 0.0)
    op = _operating_point(sg(soil), sg(rover), at, 0.0, s_max, nodes, True)
    status = jnp.where(jnp.isfinite(slope), RESULTS.successful, RESULTS.max_steps_reached)
    return MaxSlope(slope=slope, limit_code=code, mobility_slope=alpha_m,
                    trafficability_slope=alpha_t, tipover_slope=alpha_tip,
                    operating_point=op, status=status.astype(jnp.int32))


# --------------------------------------------------------------------------
# Crossing: bisection on the classification, then implicit re-attachment.


def _classify(op: OperatingPoint):
    """Per-state limit code at an operating point (NONE: all limits clear).

    Priority when several are violated: tip-over, trafficability (no steady
    state), mobility (a motor at its torque limit).
    """
    code = jnp.where(op.status == RESULTS.tipover, TIPOVER,
                     jnp.where(op.status == RESULTS.no_steady_state, TRAFFICABILITY,
                               jnp.where(op.torque_ratio >= 1.0, MOBILITY, NONE)))
    return code.astype(jnp.int32)


def _max_slope_crossing(soil, rover, heading, s_max, nodes, steps: int = 32):
    dtype = jnp.result_type(rover.mass, soil.c, heading)
    heading = jnp.asarray(heading, dtype)
    alpha_tip = tipover_slope(rover, heading)
    sg = jax.lax.stop_gradient
    soil0, rover0 = sg(soil), sg(rover)

    def probe(alpha, guess):
        s, b, conv, within = _newton_balance(soil0, rover0, alpha, heading, s_max, nodes,
                                             guess)
        loads = wheel_loads(rover0, alpha, heading)
        forces = _rover_forces(soil0, rover0, loads, s, b, nodes)
        ratio = jnp.max(forces.torque / rover0.torque_limit, -1)
        code = jnp.where(jnp.min(loads, -1) <= 0, TIPOVER,
                         jnp.where(~(conv & within), TRAFFICABILITY,
                                   jnp.where(ratio >= 1.0, MOBILITY, NONE)))
        return code, jnp.stack([s, b], -1)

    def body(_, carry):
        lo, hi, code_hi, guess = carry
        mid = 0.5 * (lo + hi)
        code, x = probe(mid, guess)
        ok = code == NONE
        return (jnp.where(ok, mid, lo), jnp.where(ok, hi, mid),
                jnp.where(ok, code_hi, code), jnp.where(ok[..., None], x, guess))

    shape = jnp.shape(heading)
    guess0 = jnp.stack([jnp.full(shape, 0.1, dtype), jnp.zeros(shape, dtype)], -1)
    code_top, _ = probe(sg(alpha_tip) * (1 - 1e-9), guess0)
    hi0 = sg(alpha_tip)
    lo, hi, code_hi, guess = jax.lax.fori_loop(
        0, steps, body, (jnp.zeros(shape, dtype), hi0, jnp.full(shape, TIPOVER), guess0))
    code = code_hi.astype(jnp.int32)
    alpha_b = sg(0.5 * (lo + hi))

    # Mobility: re-attach d(alpha)/d(params) through max T/tau = 1 at the
    # Newton operating point (itself implicit).
    def make_m(params):
        soil_, rover_ = params

        def m(alpha):
            s, b, _, _ = _newton_balance(soil_, rover_, alpha, heading, s_max, nodes,
                                         sg(guess))
            loads = wheel_loads(rover_, alpha, heading)
            forces = _rover_forces(soil_, rover_, loads, s, b, nodes)
            return jnp.max(forces.torque / rover_.torque_limit, -1) - 1.0
        return m

    alpha_m = implicit_scalar_root(make_m, (soil, rover), alpha_b)
    # Trafficability when crossing: value from the bisection only (no derivative;
    # see max_slope's docstring).
    slope = jnp.where(code == MOBILITY, alpha_m,
                      jnp.where(code == TIPOVER, alpha_tip, alpha_b))
    half = jnp.full(shape, 0.5 * math.pi, dtype)
    op = _operating_point(soil, rover, slope, heading, s_max, nodes, False)
    return MaxSlope(slope=slope, limit_code=code,
                    mobility_slope=jnp.where(code == MOBILITY, slope, half),
                    trafficability_slope=jnp.where(code == TRAFFICABILITY, slope, half),
                    tipover_slope=alpha_tip, operating_point=op,
                    status=jnp.zeros(shape, jnp.int32))


_max_slope_straight_jit = jax.jit(_max_slope_straight, static_argnames=("nodes",))
_max_slope_crossing_jit = jax.jit(_max_slope_crossing, static_argnames=("nodes", "steps"))


def max_slope(soil: Soil, rover: Rover, heading=0.0, *, s_max=1.0,
              nodes: int = DEFAULT_NODES) -> MaxSlope:
    """Largest slope a rover can hold a steady motion on, and what limits it.

    The three criteria of the paper's §4 (SPEC §6): mobility (some wheel's
    resistance torque reaches its motor's limit), trafficability (no steady
    state with slip <= s_max) and tip-over (some wheel load reaches zero).

    Climbing straight up (heading 0 and no steering, known at trace time) the
    mobility and trafficability angles are implicit roots in alpha (bracketed
    false position, re-attached with `jax.lax.custom_root`, including the
    steady-slip root inside the mobility residual), the tip-over angle is in
    closed form, so `jax.grad(lambda ...: max_slope(...).slope)` is exact
    with respect to every soil and rover field. Crossing, the limit is
    bracketed by bisection (32 halvings of [0, tip-over angle]) on the
    operating point's classification, warm-starting the Newton iteration
    from the last feasible point; its mobility and tip-over angles carry the
    implicit derivative, the trafficability angle carries none (its
    derivative needs the fold of the force balance; it is returned as a
    constant). Simplification: the yaw moment is not balanced.

    Args:
        soil: `Soil`.
        rover: `Rover`.
        heading: psi, rad, from the uphill direction (scalar).
        s_max: Largest admissible slip (default 1.0).
        nodes: Quadrature nodes per panel (static).

    Returns:
        `MaxSlope`; `.slope` (rad), `.limit` ("mobility", "trafficability",
        "tipover"), `.operating_point` there.

    References:
        Ishigami et al. (2006), §4, Table 2; SPEC.md §6.
    """
    check_finite_array("heading", heading)
    if _is_straight(rover, heading):
        return _max_slope_straight_jit(soil, rover, s_max, nodes)
    return _max_slope_crossing_jit(soil, rover, heading, s_max, nodes)


# --------------------------------------------------------------------------
# Traction efficiency.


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


def traction_efficiency(soil: Soil, wheel: Wheel, load, slip_angle=0.0, *,
                        slips=None, gravity=9.80665,
                        nodes: int = DEFAULT_NODES) -> TractionEfficiency:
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
    load_b, slip_b, beta_b = jnp.broadcast_arrays(jnp.asarray(load, slips.dtype), slips,
                                                  jnp.asarray(slip_angle, slips.dtype))
    # The compiled kernel (cached per shape: shared with `wheel_forces` calls on
    # the same shapes), then a small compiled post-processing; it used to run
    # the kernel op by op (~4 s a call).
    f = _wheel_forces_jit(soil, wheel, load_b, slip_b, beta_b, gravity, nodes)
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
    return TractionEfficiency(slip=slips, drawbar_pull=f.drawbar_pull, torque=f.torque,
                              effectiveness=eff, power_efficiency=power, best_slip=best,
                              best_effectiveness=best_eff)


_traction_efficiency_jit = jax.jit(_traction_efficiency)


# --------------------------------------------------------------------------
# Motor sizing.


def _required_torque(soil, rover, slope, s_max, nodes):
    op = _operating_point(soil, rover, slope, 0.0, s_max, nodes, True)
    return jnp.max(op.torques, -1), op.status


_required_torque_jit = jax.jit(_required_torque, static_argnames=("nodes",))


def required_torque(soil: Soil, rover: Rover, slope=None, *, s_max=1.0,
                    nodes: int = DEFAULT_NODES):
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
# Traversability map over slope x heading.


class TraversabilityMap(NamedTuple):
    """Result of `traversability_map` (arrays of shape (n_slopes, n_headings)).

    Attributes:
        slopes, headings: Grid axes, rad.
        limit_code: Per cell, `LIMITS` index of the violated criterion
            ("none" = traversable); priority tip-over > trafficability > mobility.
        slip, slip_angle: Operating point (body slip, body slip angle, rad).
        torque_ratio: max_i T_R,i / tau_i.
        min_load: Smallest wheel load, N.
        status: Operating point `RESULTS` code.
    """

    slopes: np.ndarray
    headings: np.ndarray
    limit_code: jax.Array
    slip: jax.Array
    slip_angle: jax.Array
    torque_ratio: jax.Array
    min_load: jax.Array
    status: jax.Array

    def max_slope_per_heading(self) -> np.ndarray:
        """Largest grid slope before the first non-traversable cell, per heading, rad."""
        ok = np.asarray(self.limit_code) == NONE
        first_bad = np.where(ok.all(0), len(self.slopes), np.argmin(ok, axis=0))
        slopes = np.asarray(self.slopes)
        return np.where(first_bad > 0, slopes[np.maximum(first_bad - 1, 0)], np.nan)

    def limit_per_heading(self) -> np.ndarray:
        """Code of the first violated criterion along increasing slope, per heading."""
        code = np.asarray(self.limit_code)
        ok = code == NONE
        first_bad = np.argmin(ok, axis=0)
        return np.where(ok.all(0), NONE, code[first_bad, np.arange(code.shape[1])])


#: Cold starts (slip, body slip angle in rad) tried, in order, where the
#: warm-started Newton iteration of a map cell fails.
_FALLBACK_GUESSES = ((0.1, 0.0), (0.3, 0.1), (0.3, -0.1))


def _map_cells(soil, rover, slopes, headings, s_max, nodes):
    """Scan over increasing slope, all headings at once, warm-started.

    Each row's Newton iteration starts from the previous row's solution
    (continuation in alpha: 2-4 steps a row), and cells where that fails are
    retried from a few cold starts. A heading that has lost its
    steady state (trafficability) or tipped stays so at steeper slopes
    (assumed monotone): those cells are not iterated again.
    """
    sg = jax.lax.stop_gradient
    soil, rover = sg(soil), sg(rover)
    dtype = jnp.result_type(slopes, headings, rover.mass)
    n_h = headings.shape[0]
    guess0 = jnp.stack([jnp.full((n_h,), 0.1, dtype), jnp.zeros((n_h,), dtype)], -1)

    def row(carry, alpha):
        guess, alive = carry
        a = jnp.full((n_h,), alpha, dtype)
        s, b, conv, within = _newton_balance(soil, rover, a, headings, s_max, nodes, guess,
                                             active=alive)
        # The warm start can fail where the low-slip branch changes character
        # (the side force jumps at beta = 0): retry those cells from the cold
        # start before declaring them unsteady.
        for fallback in _FALLBACK_GUESSES:
            retry = alive & ~conv
            start = jnp.broadcast_to(jnp.asarray(fallback, dtype), (n_h, 2))
            s2, b2, conv2, within2 = _newton_balance(soil, rover, a, headings, s_max, nodes,
                                                     start, active=retry)
            use2 = retry & conv2
            s, b = jnp.where(use2, s2, s), jnp.where(use2, b2, b)
            conv, within = conv | use2, jnp.where(use2, within2, within)
        loads = wheel_loads(rover, a, headings)
        forces = _rover_forces(soil, rover, loads, s, b, nodes)
        ratio = jnp.max(forces.torque / rover.torque_limit, -1)
        tipped = jnp.min(loads, -1) <= 0
        steady = alive & conv & within & ~tipped
        code = jnp.where(tipped, TIPOVER, jnp.where(~steady, TRAFFICABILITY,
                                                    jnp.where(ratio >= 1.0, MOBILITY, NONE)))
        status = jnp.where(tipped, RESULTS.tipover,
                           jnp.where(steady, RESULTS.successful, RESULTS.no_steady_state))
        nan = jnp.nan
        out = (code.astype(jnp.int32), jnp.where(steady, s, nan), jnp.where(steady, b, nan),
               jnp.where(steady, ratio, nan), jnp.min(loads, -1), status.astype(jnp.int32))
        new_guess = jnp.where(steady[:, None], jnp.stack([s, b], -1), guess)
        return (new_guess, steady), out

    _, out = jax.lax.scan(row, (guess0, jnp.ones((n_h,), bool)), slopes.astype(dtype))
    return out


_map_cells_jit = jax.jit(_map_cells, static_argnames=("nodes",))


def traversability_map(soil: Soil, rover: Rover, slopes, headings, *, s_max=1.0,
                       nodes: int = DEFAULT_NODES) -> TraversabilityMap:
    """Operating point and violated criterion on a slope x heading grid.

    One compiled call: a scan over increasing slope, all headings batched,
    each row's crossing Newton iteration warm-started from the row below;
    every cell is classified as traversable, mobility-, trafficability- or
    tip-over-limited. Assumes that a heading which loses its steady state
    (or tips) at some slope stays so at steeper ones. `slopes` should
    increase from a gentle slope (0 is fine).

    Args:
        soil, rover: Parameters.
        slopes: alpha grid, rad (1-D).
        headings: psi grid, rad (1-D), from the uphill direction.
        s_max: Largest admissible slip.
        nodes: Quadrature nodes per panel.

    Returns:
        `TraversabilityMap`.
    """
    slopes = np.asarray(slopes, float)
    headings = np.asarray(headings, float)
    out = _map_cells_jit(soil, rover, jnp.asarray(slopes), jnp.asarray(headings), s_max,
                         nodes)
    return TraversabilityMap(slopes, headings, *out)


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
    alpha_m, alpha_t, alpha_tip, _ = _straight_limits(soil, rover, s_max, nodes)
    return _combine(alpha_m, alpha_t, alpha_tip)


# Compiled once per (rover pytree structure, dtypes, nodes): every
# `optimise_design` call (any make_rover, any penalty) reuses it.
_design_value_and_grad = jax.jit(jax.value_and_grad(_design_slope, argnums=1, has_aux=True),
                                 static_argnames=("nodes",))


def optimise_design(soil: Soil, make_rover: Callable[[Any], Rover], init, *,
                    penalty: Callable[[Any], Any] | None = None, steps: int = 60,
                    learning_rate: float = 0.005, optimizer=None, s_max=1.0,
                    nodes: int = DEFAULT_NODES) -> DesignResult:
    """Maximise the straight-climb slope over design parameters with optax.

    The objective is `max_slope(soil, make_rover(params)).slope -
    penalty(params)`, differentiated implicitly (see `max_slope`). The climb
    angle is a min over criteria and a max over wheels, so it has kinks
    (where two wheels bind at once, typically the optimum of a centre-of-mass
    shift): plain gradient ascent oscillates across such a kink; Adam with a
    decaying step (the default: cosine decay to 2 % of `learning_rate`)
    settles on it to within a fraction of the final step.

    The slope and its gradient with respect to the rover are one compiled
    function shared by all calls (compiled once per rover structure and
    `nodes`); `make_rover` and `penalty` run eagerly each step (with
    `jax.vjp`), so they should be cheap. `steps=0` just evaluates `init`.

    Args:
        soil: `Soil`.
        make_rover: params -> `Rover`, differentiable (e.g. `lambda p:
            rover.shift_cg(p["dx"])`; `Rover(...)` and `.replace` work too, no
            validation of tracers happens).
        init: Initial params pytree (of float arrays).
        penalty: Optional params -> scalar (rad) subtracted from the slope
            (a mass or power penalty).
        steps: Optimiser steps.
        learning_rate: Peak step size of the default optimiser.
        optimizer: An `optax.GradientTransformation` (default Adam with a
            cosine decay).
        s_max, nodes: As for `max_slope`.

    Returns:
        `DesignResult` (`.params`, `.slope`, `.limit`, `.history`).
    """
    import optax

    if optimizer is None:
        optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, max(steps, 1), 0.02))
    params = jax.tree_util.tree_map(jnp.asarray, init)

    def evaluate(p):
        rover, pullback = jax.vjp(make_rover, p)
        (slope, code), g_rover = _design_value_and_grad(soil, rover, s_max, nodes)
        (grad,) = pullback(g_rover)
        value = slope
        if penalty is not None:
            pen, g_pen = jax.value_and_grad(penalty)(p)
            value = slope - pen
            grad = jax.tree_util.tree_map(jnp.subtract, grad, g_pen)
        return value, slope, code, grad

    state = optimizer.init(params)
    history, trail = [], [params]
    for _ in range(steps):
        value, _, _, grad = evaluate(params)
        history.append(float(value))
        neg = jax.tree_util.tree_map(jnp.negative, grad)   # optax minimises
        updates, state = optimizer.update(neg, state, params)
        params = optax.apply_updates(params, updates)
        trail.append(params)
    value, slope, code, _ = evaluate(params)
    return DesignResult(params=params, slope=slope, objective=value,
                        history=np.asarray(history), limit_code=code, params_history=trail)
