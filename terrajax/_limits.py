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
contains the steady-slip root. The two nested searches run as one loop with
one batched wheel-force evaluation per pass (the kernel is traced once: its
compile time dominates); the roots are then re-attached with
`jax.lax.custom_root`, so `jax.grad` of the returned slope with respect to
every soil and rover field is the implicit-function-theorem derivative.
Crossing a slope (heading != 0 or steering), the limit is found by bisection
on the operating-point classification; the mobility and tip-over angles are
then re-attached implicitly too, the trafficability angle is not.

A soil that cannot carry the rover is not a slope limit: when a wheel's
sinkage solve fails at the limit (`load_exceeds_capacity`, or any other
failure) the slope is NaN, the status says why, and the limit code is
trafficability (the terrain does not bear the vehicle).

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._contact import DEFAULT_NODES
from ._operating_point import (
    OperatingPoint,
    _is_straight,
    _rover_forces,
    _traction,
    compose_operating_point,
    kernel_status,
    placeholder_balance,
    placeholder_forces,
    solve_balance,
)
from ._params import Soil, check_finite_array
from ._results import RESULTS
from ._rover import SLIP_MIN, Rover, tipover_slope, wheel_loads
from ._solvers import (
    bracket_init,
    bracket_point,
    bracket_result,
    bracket_update,
    default_tolerance,
    implicit_root,
    worst_status,
)

__all__ = ["LIMITS", "MaxSlope", "max_slope", "torque_bound"]

#: Names of the limit codes (index = code); "none" means no limit below 90 deg.
LIMITS = ("mobility", "trafficability", "tipover", "none")
MOBILITY, TRAFFICABILITY, TIPOVER, NONE = range(4)
#: Internal code of a state whose wheel forces failed (reported as
#: TRAFFICABILITY with the failure's status).
_FAILED = 4

#: Evaluation budget of each bracketed search (Illinois converges in ~10-20).
_MAX_BRACKET_STEPS = 60

#: Margin below the tip-over angle at which the other limits are searched:
#: a wheel with N -> 0 has no steady contact to evaluate.
_TIP_MARGIN = 1e-4


class MaxSlope(NamedTuple):
    """Result of `max_slope`.

    Attributes:
        slope: Largest slope with no limit reached, rad; NaN where `status`
            is not successful.
        limit_code: Binding criterion as an int (index into `LIMITS`).
        mobility_slope, trafficability_slope, tipover_slope: The critical
            angle of each criterion, rad (pi/2 where it is not reached below
            the tip-over angle).
        operating_point: `OperatingPoint` at `slope` (no derivatives).
        status: `RESULTS` code, the worst of the parts at the limit: the
            searches (max_steps_reached) and the wheels' sinkage solves there
            (load_exceeds_capacity: the soil cannot carry the rover).
        torque_bound: asin(min(1, sum_i tau_i / r_i / (m g))), rad: the
            quasi-static upper bound of the climbing slope (the motors cannot
            push harder than their torque over the wheel radius).
    """

    slope: jax.Array
    limit_code: jax.Array
    mobility_slope: jax.Array
    trafficability_slope: jax.Array
    tipover_slope: jax.Array
    operating_point: OperatingPoint
    status: jax.Array
    torque_bound: jax.Array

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


def torque_bound(rover: Rover):
    """Quasi-static climbing bound asin(min(1, sum_i tau_i / r_i / (m g))), rad.

    On a slope alpha climbing needs sum F_x = m g sin(alpha), and a wheel's
    thrust cannot exceed its torque limit over its radius.
    """
    n = rover.num_wheels
    tau = jnp.broadcast_to(rover.torque_limit, (n,))
    radius = jnp.broadcast_to(rover.wheel.radius, (n,))
    ratio = jnp.sum(tau / radius) / (rover.mass * rover.gravity)
    return jnp.arcsin(jnp.minimum(1.0, ratio))


# --------------------------------------------------------------------------
# Climbing straight up: two implicit roots in alpha, each with the slip root inside.


def _straight_residual(z, params, consts, *, nodes):
    """Residuals of the straight-climb limits at z = (s_M, alpha_M, alpha_T).

    (pull balance at the mobility limit, torque at the mobility limit, pull
    balance at s_max at the trafficability limit), all dimensionless; one
    batched wheel-force evaluation.
    """
    soil, rover = params
    (s_max,) = consts
    dtype = z.dtype
    alpha = jnp.stack([z[1], z[2]])
    slip = jnp.stack([z[0], jnp.asarray(s_max, dtype)])
    loads = wheel_loads(rover, alpha, 0.0)
    forces = _rover_forces(soil, rover, loads, slip, 0.0, nodes)
    pull = jnp.sum(forces.drawbar_pull, -1) / (rover.mass * rover.gravity) - jnp.sin(alpha)
    torque = jnp.max(forces.torque / rover.torque_limit, -1) - 1.0
    return jnp.stack([pull[0], torque[0], pull[1]])


class _Search(NamedTuple):
    """Loop state of `_straight_search` (rows: trafficability, mobility)."""

    outer: object       # Bracket in alpha, (2,)
    inner: object       # Bracket in slip, (2,) (the mobility row's steady slip)
    alpha: jax.Array    # alpha being evaluated, (2,)
    slip_m: jax.Array   # steady slip at the mobility row's last outer point
    kstat: jax.Array    # kernel status at each row's last outer point, (2,)
    phase: jax.Array    # 0 search, 1 slip at the final slope, 2 forces there, 3 done
    final_alpha: jax.Array
    final_slip: jax.Array
    forces: object      # WheelForces of the last pass, (2, N)
    passes: jax.Array


def _straight_search(soil, rover, s_max, nodes, alpha_hi, with_point: bool,
                     max_passes: int = 4000):
    """Both straight-climb limit searches in one loop, one kernel call per pass.

    Row 0 (trafficability) is an Illinois search in alpha of
    -(pull at s_max); row 1 (mobility) an Illinois search in alpha of the
    torque residual at the steady slip, itself an Illinois search in the slip
    run to convergence between two outer steps (the torque there is
    interpolated between the slip bracket's ends, no extra evaluation). Then,
    with `with_point`, the steady slip at the binding slope is solved and the
    forces there evaluated, still in the same loop.

    Returns:
        (search state, alpha roots (2,), bracketed (2,), outer status (2,)).
    """
    dtype = alpha_hi.dtype
    tol = default_tolerance(dtype)
    weight = rover.mass * rover.gravity
    is_t = jnp.array([True, False])
    s_hi = jnp.full((2,), s_max, dtype)
    fresh_inner = bracket_init(jnp.full((2,), SLIP_MIN, dtype), s_hi, jnp.zeros((2,), dtype))
    outer0 = bracket_init(jnp.zeros((2,), dtype), jnp.full((2,), alpha_hi, dtype))
    forces0 = placeholder_forces((2, rover.num_wheels), dtype)
    state0 = _Search(outer0, fresh_inner, bracket_point(outer0), jnp.zeros((2,), dtype),
                     jnp.zeros((2,), jnp.int32), jnp.zeros((), jnp.int32),
                     jnp.zeros((), dtype), jnp.zeros((), dtype), forces0,
                     jnp.zeros((), jnp.int32))

    def final_slope(outer):
        res = bracket_result(outer)
        alpha_m, alpha_t, _, _ = _limit_angles(res.root, res.bracketed, alpha_hi)
        slope, code = _combine(alpha_m, alpha_t, alpha_tip_hi)
        # At the trafficability limit the steady slip is s_max: a hair below.
        return slope - jnp.where(code == TRAFFICABILITY, 1e-9, 0.0)

    alpha_tip_hi = alpha_hi + _TIP_MARGIN

    def step(st: _Search):
        phase = st.phase
        searching = phase == 0
        slip_eval = jnp.where(is_t, s_hi, bracket_point(st.inner))
        slip_eval = jnp.where(phase == 2, st.final_slip, slip_eval)
        alpha_eval = jnp.where(searching, st.alpha, st.final_alpha)
        loads = wheel_loads(rover, alpha_eval, 0.0)
        forces = _rover_forces(soil, rover, loads, slip_eval, 0.0, nodes)
        pull = jnp.sum(forces.drawbar_pull, -1) / weight - jnp.sin(alpha_eval)
        torque = jnp.max(forces.torque / rover.torque_limit, -1) - 1.0
        kstat = kernel_status(forces)
        # Slip search (mobility row; in phase 1 at the final slope).
        inner = bracket_update(st.inner, slip_eval, pull, tol, aux=torque,
                               active=~is_t & (phase <= 1))
        inner_res = bracket_result(inner)
        # A slip search that has used its budget counts as finished (its
        # status says so through the bracket's own `done` flag).
        inner_done = (inner.done | (inner.k >= _MAX_BRACKET_STEPS)) & ~is_t
        # Outer step: the trafficability row every pass, the mobility row when
        # its slip search has finished.
        g = jnp.where(is_t, -pull, inner_res.aux)
        outer_step = searching & (is_t | inner_done)
        outer = bracket_update(st.outer, st.alpha, g, tol, active=outer_step)
        alpha = jnp.where(outer_step, bracket_point(outer), st.alpha)
        slip_m = jnp.where(outer_step & ~is_t, inner_res.root, st.slip_m)
        kstat_new = jnp.where(outer_step, kstat, st.kstat)
        all_done = jnp.all(outer.done | (outer.k >= _MAX_BRACKET_STEPS))
        restart = outer_step | (searching & all_done)
        inner = jax.tree_util.tree_map(lambda fresh, cur: jnp.where(restart, fresh, cur),
                                       fresh_inner, inner)
        # Phases: both searches done -> slip at the final slope -> forces there.
        new_phase = jnp.where(searching & all_done, 3 - 2 * with_point,
                              jnp.where((phase == 1) & inner_done[1], 2,
                                        jnp.where(phase == 2, 3, phase)))
        final_alpha = jnp.where(searching & all_done, final_slope(outer), st.final_alpha)
        final_slip = jnp.where((phase == 1) & inner_done[1], inner_res.root[1], st.final_slip)
        return _Search(outer, inner, alpha, slip_m, kstat_new, new_phase.astype(jnp.int32),
                       final_alpha, final_slip, forces, st.passes + 1)

    def cond(st):
        return (st.phase < 3) & (st.passes < max_passes)

    st = jax.lax.while_loop(cond, step, state0)
    res = bracket_result(st.outer)
    return st, res.root, res.bracketed, res.status


def _limit_angles(alpha, bracketed, alpha_hi):
    """(mobility, trafficability) angles from the roots; pi/2 where not reached.

    Returns:
        (alpha_m, alpha_t, m_found, t_found): the flags mark real roots.
    """
    a_t, a_m = alpha[0], alpha[1]
    t_found = bracketed[0]
    m_flat = ~bracketed[1] & (a_m == 0)
    # Mobility binds only below the trafficability angle (with a steady slip).
    m_found = bracketed[1] & (a_m < jnp.where(t_found, a_t, alpha_hi))
    half = jnp.asarray(0.5 * math.pi, alpha.dtype)
    return (jnp.where(m_found, a_m, jnp.where(m_flat, 0.0, half)),
            jnp.where(t_found, a_t, half), m_found, t_found)


def _straight_limits(soil, rover, s_max, nodes, with_point: bool = False):
    """Mobility and trafficability angles climbing straight up, with derivatives.

    The roots are found without derivatives (`_straight_search`), then the
    3-vector z = (s_M, alpha_M, alpha_T) is re-attached as one `custom_root`
    of `_straight_residual`: one level of implicit differentiation instead
    of nested ones.

    Returns:
        (alpha_m, alpha_t, alpha_tip, search state, outer status).
    """
    dtype = jnp.result_type(rover.mass, soil.c, rover.wheel_positions)
    sg = jax.lax.stop_gradient
    alpha_tip = tipover_slope(rover, 0.0)
    alpha_hi = sg(jnp.minimum(alpha_tip, 0.5 * math.pi) - _TIP_MARGIN).astype(dtype)
    st, alpha, bracketed, outer_status = _straight_search(sg(soil), sg(rover), s_max, nodes,
                                                          alpha_hi, with_point)
    alpha_m0, alpha_t0, m_found, t_found = _limit_angles(alpha, bracketed, alpha_hi)
    # Masked rows get a harmless point to linearise at (double-where).
    z = jnp.stack([jnp.where(m_found, st.slip_m[1], 0.5 * s_max),
                   jnp.where(m_found, alpha[1], 0.5 * alpha_hi),
                   jnp.where(t_found, alpha[0], 0.5 * alpha_hi)])

    z = implicit_root(functools.partial(_straight_residual, nodes=nodes), z, (soil, rover),
                      (jnp.asarray(s_max, dtype),))
    alpha_m = jnp.where(m_found, z[1], alpha_m0)
    alpha_t = jnp.where(t_found, z[2], alpha_t0)
    return alpha_m, alpha_t, alpha_tip, st, outer_status


def _combine(alpha_m, alpha_t, alpha_tip):
    """Binding limit = the smallest critical angle (ties: mobility first)."""
    candidates = jnp.stack(jnp.broadcast_arrays(alpha_m, alpha_t, alpha_tip), -1)
    code = jnp.argmin(candidates, -1)
    slope = jnp.min(candidates, -1)
    code = jnp.where(slope >= 0.5 * math.pi, NONE, code)
    return slope, code.astype(jnp.int32)


def _max_slope_straight(soil, rover, s_max, nodes):
    alpha_m, alpha_t, alpha_tip, st, outer_status = _straight_limits(soil, rover, s_max,
                                                                     nodes, True)
    slope, code = _combine(alpha_m, alpha_t, alpha_tip)
    rover0 = jax.lax.stop_gradient(rover)
    # The operating point at the limit, from the search loop's last pass
    # (row 1: the steady slip at the binding slope); no derivatives.
    pick = lambda x: x[1]
    forces = jax.tree_util.tree_map(pick, st.forces)
    at = st.final_alpha
    loads = wheel_loads(rover0, at, 0.0)
    inner = bracket_result(st.inner)
    op = compose_operating_point(rover0, at, jnp.zeros_like(at), st.final_slip,
                                 jnp.zeros_like(at), loads, forces, inner.bracketed[1])
    # Status: the search of the binding row and the wheels at the limit
    # (mobility is row 1, trafficability row 0).
    row = jnp.where(code == MOBILITY, 1, 0)
    binding_search = jnp.where(code <= TRAFFICABILITY, outer_status[row], RESULTS.successful)
    binding_kernel = jnp.where(code <= TRAFFICABILITY, st.kstat[row], RESULTS.successful)
    status = worst_status(binding_search, binding_kernel, kernel_status(forces, loads),
                          jnp.where(jnp.isfinite(slope) & (st.phase == 3), RESULTS.successful,
                                    RESULTS.max_steps_reached))
    failed = status != RESULTS.successful
    nan = jnp.full_like(slope, jnp.nan)
    return MaxSlope(slope=jnp.where(failed, nan, slope),
                    limit_code=jnp.where(failed, TRAFFICABILITY, code).astype(jnp.int32),
                    mobility_slope=alpha_m, trafficability_slope=alpha_t,
                    tipover_slope=alpha_tip, operating_point=op,
                    status=status.astype(jnp.int32), torque_bound=torque_bound(rover))


# --------------------------------------------------------------------------
# Crossing: bisection on the classification, then implicit re-attachment.


def _classify(sol, rover):
    """(limit code, status, torque ratio) of a crossing balance solution.

    The status is the worst of the parts (tip-over, no steady state, the
    wheels' sinkage solves); a failed wheel solve gives the internal code
    `_FAILED`.
    """
    ratio = jnp.max(sol.forces.torque / rover.torque_limit, -1)
    tipped = jnp.min(sol.loads, -1) <= 0
    status = worst_status(jnp.where(tipped, RESULTS.tipover, RESULTS.successful),
                          jnp.where(sol.converged & sol.within, RESULTS.successful,
                                    RESULTS.no_steady_state),
                          kernel_status(sol.forces, sol.loads))
    code = jnp.where(status == RESULTS.successful, jnp.where(ratio >= 1.0, MOBILITY, NONE),
                     jnp.where(status == RESULTS.tipover, TIPOVER,
                               jnp.where(status == RESULTS.no_steady_state, TRAFFICABILITY,
                                         _FAILED)))
    return code.astype(jnp.int32), status, ratio


def _crossing_mobility_residual(z, params, consts, *, nodes):
    """(force balance / weight, max_i T_R,i / tau_i - 1) at z = (slip, beta_v, alpha)."""
    soil, rover = params
    (heading,) = consts
    alpha = z[..., 2]
    loads = wheel_loads(rover, alpha, heading)
    forces = _rover_forces(soil, rover, loads, z[..., 0], z[..., 1], nodes)
    need = jnp.sin(alpha)[..., None] * jnp.stack(
        jnp.broadcast_arrays(jnp.cos(heading), jnp.sin(heading)), -1)
    balance = _traction(rover, forces, z[..., 1]) / (rover.mass * rover.gravity) - need
    torque = jnp.max(forces.torque / rover.torque_limit, -1) - 1.0
    return jnp.concatenate([balance, torque[..., None]], -1)


def _max_slope_crossing(soil, rover, heading, s_max, nodes, steps: int = 32):
    dtype = jnp.result_type(rover.mass, soil.c, heading)
    heading = jnp.asarray(heading, dtype)
    alpha_tip = tipover_slope(rover, heading)
    sg = jax.lax.stop_gradient
    soil0, rover0 = sg(soil), sg(rover)
    shape = jnp.shape(heading)

    def body(_, carry):
        lo, hi, code_hi, status_hi, lo_sol = carry
        mid = 0.5 * (lo + hi)
        sol = solve_balance(soil0, rover0, mid, heading, s_max, nodes, lo_sol.x)
        code, status, _ = _classify(sol, rover0)
        ok = code == NONE
        keep = lambda new, old: jnp.where(
            ok.reshape(ok.shape + (1,) * (jnp.ndim(new) - ok.ndim)), new, old)
        return (jnp.where(ok, mid, lo), jnp.where(ok, hi, mid), jnp.where(ok, code_hi, code),
                jnp.where(ok, status_hi, status), jax.tree_util.tree_map(keep, sol, lo_sol))

    # The feasible end's solution starts as a placeholder (NaN forces), so that
    # the balance is traced once, inside the loop.
    guess0 = jnp.stack([jnp.full(shape, 0.1, dtype), jnp.zeros(shape, dtype)], -1)
    lo_sol0 = placeholder_balance(guess0, wheel_loads(rover0, jnp.zeros(shape, dtype), heading))
    lo, hi, code_hi, status_hi, lo_sol = jax.lax.fori_loop(
        0, steps, body, (jnp.zeros(shape, dtype), sg(alpha_tip),
                         jnp.full(shape, TIPOVER, jnp.int32),
                         jnp.full(shape, RESULTS.tipover, jnp.int32), lo_sol0))
    code = code_hi.astype(jnp.int32)
    alpha_b = sg(0.5 * (lo + hi))

    # Mobility: re-attach d(alpha)/d(params) through the joint root
    # z = (slip, beta_v, alpha) of (force balance, max T/tau - 1): one level
    # of implicit differentiation, not one nested inside another.
    z = jnp.concatenate([lo_sol.x, alpha_b[..., None]], -1)
    is_m = code == MOBILITY
    z_safe = jnp.where(is_m[..., None], z, jnp.asarray([0.1, 0.0, 0.1], dtype))
    held = jnp.concatenate([lo_sol.held, jnp.zeros(shape + (1,), bool)], -1)
    z = implicit_root(functools.partial(_crossing_mobility_residual, nodes=nodes), z_safe,
                      (soil, rover), (heading,), held=held & is_m[..., None])
    alpha_m = z[..., 2]
    # Trafficability when crossing: value from the bisection only (no derivative;
    # see max_slope's docstring).
    slope = jnp.where(code == MOBILITY, alpha_m,
                      jnp.where(code == TIPOVER, alpha_tip, alpha_b))
    failed = code == _FAILED
    nan = jnp.full(shape, jnp.nan, dtype)
    half = jnp.full(shape, 0.5 * math.pi, dtype)
    # The operating point of the last feasible bisection point (within
    # 2^-32 of the tip-over angle below `slope`), without derivatives.
    op = compose_operating_point(rover0, lo, heading, lo_sol.x[..., 0], lo_sol.x[..., 1],
                                 lo_sol.loads, lo_sol.forces, lo_sol.converged & lo_sol.within)
    status = jnp.where(failed, status_hi, RESULTS.successful)
    return MaxSlope(slope=jnp.where(failed, nan, slope),
                    limit_code=jnp.where(failed, TRAFFICABILITY, code).astype(jnp.int32),
                    mobility_slope=jnp.where(code == MOBILITY, slope, half),
                    trafficability_slope=jnp.where(code == TRAFFICABILITY, slope, half),
                    tipover_slope=alpha_tip, operating_point=op,
                    status=status.astype(jnp.int32), torque_bound=torque_bound(rover))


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

    Status is the worst of the parts at the limit. Where a wheel's sinkage
    solve fails there (typically `load_exceeds_capacity`: the soil cannot
    carry the rover) the slope is NaN, the limit is "trafficability" and
    `status` names the failure; the slope is never a number the model
    cannot support.

    Args:
        soil: `Soil`.
        rover: `Rover`.
        heading: psi, rad, from the uphill direction (scalar).
        s_max: Largest admissible slip (default 1.0).
        nodes: Quadrature nodes per panel (static).

    Returns:
        `MaxSlope`; `.slope` (rad), `.limit` ("mobility", "trafficability",
        "tipover"), `.status`, `.operating_point` there, `.torque_bound`.

    References:
        Ishigami et al. (2006), §4, Table 2; SPEC.md §6.
    """
    check_finite_array("heading", heading)
    if _is_straight(rover, heading):
        return _max_slope_straight_jit(soil, rover, s_max, nodes)
    return _max_slope_crossing_jit(soil, rover, heading, s_max, nodes)
