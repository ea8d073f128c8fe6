"""Slope limits climbing straight up: mobility and trafficability angles in one loop.

The trafficability angle is a bracketed root in alpha of the pull at s_max;
the mobility angle a bracketed root in alpha of the torque at the steady
slip, itself a bracketed root in the slip. The soil-failure criterion is a
state function of the steady slip too: the same row searches the first slope
where max(torque ratio, soil-failure ratio) reaches 1, and the state there
says which of the two it is (climbing straight up the side force is zero, so
soil failure would need the plain bearing capacity exceeded). Both searches, and the slip
search inside, are stepped in one `while_loop` with one batched wheel-force
evaluation per pass (the kernel is traced once); the roots are re-attached as
one 3-vector implicit root.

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

from ._bearing import soil_failure_ratio
from ._force_balance import kernel_status, placeholder_forces, rover_forces
from ._operating_point import compose_operating_point
from ._results import RESULTS
from ._rover import SLIP_MIN, tipover_slope, wheel_loads
from ._slope_result import (
    MAX_BRACKET_STEPS,
    MOBILITY,
    SOIL_FAILURE,
    TIP_MARGIN,
    TRAFFICABILITY,
    MaxSlope,
    combine_limits,
    torque_bound,
)
from ._solvers import (
    bracket_init,
    bracket_point,
    bracket_result,
    bracket_update,
    default_tolerance,
    implicit_root,
    worst_status,
)

__all__ = ["max_slope_climbing", "straight_limits"]


def _straight_residual(z, params, consts, *, nodes):
    """Residuals of the straight-climb limits at z = (s_M, alpha_M, alpha_T).

    (pull balance at the mobility limit, torque (or soil-failure) ratio - 1
    at the mobility limit, pull balance at s_max at the trafficability
    limit), all dimensionless; one batched wheel-force evaluation.
    """
    soil, rover = params
    (s_max,) = consts
    dtype = z.dtype
    alpha = jnp.stack([z[1], z[2]])
    slip = jnp.stack([z[0], jnp.asarray(s_max, dtype)])
    loads = wheel_loads(rover, alpha, 0.0)
    forces = rover_forces(soil, rover, loads, slip, 0.0, nodes)
    pull = jnp.sum(forces.drawbar_pull, -1) / (rover.mass * rover.gravity) - jnp.sin(alpha)
    torque = _state_criterion(soil, rover, forces, loads, alpha)
    return jnp.stack([pull[0], torque[0], pull[1]])


def _state_criterion(soil, rover, forces, loads, alpha, with_which: bool = False):
    """max(torque ratio, soil-failure ratio) - 1 of straight-climb states, (...).

    With `with_which`, also soil-failure ratio - torque ratio (> 0: soil binds).
    """
    torque = jnp.max(forces.torque / rover.torque_limit, -1)
    soil_ratio = soil_failure_ratio(soil, rover, forces, loads, alpha, 0.0)
    crit = jnp.maximum(torque, soil_ratio) - 1.0
    return (crit, soil_ratio - torque) if with_which else crit


class _Search(NamedTuple):
    """Loop state of `_straight_search` (rows: trafficability, mobility)."""

    outer: object  # Bracket in alpha, (2,)
    inner: object  # Bracket in slip, (2,) (the mobility row's steady slip)
    alpha: jax.Array  # alpha being evaluated, (2,)
    slip_m: jax.Array  # steady slip at the mobility row's last outer point
    soil_m: jax.Array  # soil-failure minus torque ratio there (> 0: soil binds)
    kstat: jax.Array  # kernel status at each row's last outer point, (2,)
    phase: jax.Array  # 0 search, 1 slip at the final slope, 2 forces there, 3 done
    final_alpha: jax.Array
    final_slip: jax.Array
    forces: object  # WheelForces of the last pass, (2, N)
    passes: jax.Array


def _straight_search(soil, rover, s_max, nodes, alpha_hi, with_point: bool, max_passes: int = 4000):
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
    fresh_inner = bracket_init(
        jnp.full((2,), SLIP_MIN, dtype), s_hi, (jnp.zeros((2,), dtype), jnp.zeros((2,), dtype))
    )
    outer0 = bracket_init(jnp.zeros((2,), dtype), jnp.full((2,), alpha_hi, dtype))
    forces0 = placeholder_forces((2, rover.num_wheels), dtype)
    state0 = _Search(
        outer0,
        fresh_inner,
        bracket_point(outer0),
        jnp.zeros((2,), dtype),
        jnp.zeros((2,), dtype),
        jnp.zeros((2,), jnp.int32),
        jnp.zeros((), jnp.int32),
        jnp.zeros((), dtype),
        jnp.zeros((), dtype),
        forces0,
        jnp.zeros((), jnp.int32),
    )

    def final_slope(outer):
        res = bracket_result(outer)
        alpha_m, alpha_t, _, _ = _limit_angles(res.root, res.bracketed, alpha_hi)
        slope, code = combine_limits(alpha_m, alpha_t, alpha_tip_hi)  # the state row as one
        # At the trafficability limit the steady slip is s_max: a hair below.
        return slope - jnp.where(code == TRAFFICABILITY, 1e-9, 0.0)

    alpha_tip_hi = alpha_hi + TIP_MARGIN

    def step(st: _Search):
        phase = st.phase
        searching = phase == 0
        slip_eval = jnp.where(is_t, s_hi, bracket_point(st.inner))
        slip_eval = jnp.where(phase == 2, st.final_slip, slip_eval)
        alpha_eval = jnp.where(searching, st.alpha, st.final_alpha)
        loads = wheel_loads(rover, alpha_eval, 0.0)
        forces = rover_forces(soil, rover, loads, slip_eval, 0.0, nodes)
        pull = jnp.sum(forces.drawbar_pull, -1) / weight - jnp.sin(alpha_eval)
        torque, which = _state_criterion(soil, rover, forces, loads, alpha_eval, True)
        kstat = kernel_status(forces)
        # Slip search (mobility row; in phase 1 at the final slope).
        inner = bracket_update(
            st.inner, slip_eval, pull, tol, aux=(torque, which), active=~is_t & (phase <= 1)
        )
        inner_res = bracket_result(inner)
        # A slip search that has used its budget counts as finished (its
        # status says so through the bracket's own `done` flag).
        inner_done = (inner.done | (inner.k >= MAX_BRACKET_STEPS)) & ~is_t
        # Outer step: the trafficability row every pass, the mobility row when
        # its slip search has finished.
        g = jnp.where(is_t, -pull, inner_res.aux[0])
        outer_step = searching & (is_t | inner_done)
        outer = bracket_update(st.outer, st.alpha, g, tol, active=outer_step)
        alpha = jnp.where(outer_step, bracket_point(outer), st.alpha)
        slip_m = jnp.where(outer_step & ~is_t, inner_res.root, st.slip_m)
        soil_m = jnp.where(outer_step & ~is_t, inner_res.aux[1], st.soil_m)
        kstat_new = jnp.where(outer_step, kstat, st.kstat)
        all_done = jnp.all(outer.done | (outer.k >= MAX_BRACKET_STEPS))
        restart = outer_step | (searching & all_done)
        inner = jax.tree_util.tree_map(
            lambda fresh, cur: jnp.where(restart, fresh, cur), fresh_inner, inner
        )
        # Phases: both searches done -> slip at the final slope -> forces there.
        new_phase = jnp.where(
            searching & all_done,
            3 - 2 * with_point,
            jnp.where((phase == 1) & inner_done[1], 2, jnp.where(phase == 2, 3, phase)),
        )
        final_alpha = jnp.where(searching & all_done, final_slope(outer), st.final_alpha)
        final_slip = jnp.where((phase == 1) & inner_done[1], inner_res.root[1], st.final_slip)
        return _Search(
            outer,
            inner,
            alpha,
            slip_m,
            soil_m,
            kstat_new,
            new_phase.astype(jnp.int32),
            final_alpha,
            final_slip,
            forces,
            st.passes + 1,
        )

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
    return (
        jnp.where(m_found, a_m, jnp.where(m_flat, 0.0, half)),
        jnp.where(t_found, a_t, half),
        m_found,
        t_found,
    )


def straight_limits(soil, rover, s_max, nodes, with_point: bool = False):
    """Mobility and trafficability angles climbing straight up, with derivatives.

    The roots are found without derivatives (`_straight_search`), then the
    3-vector z = (s_M, alpha_M, alpha_T) is re-attached as one `implicit_root`
    of `_straight_residual`: one level of implicit differentiation instead
    of nested ones.

    The steady-state row finds the first slope where max(torque ratio,
    soil-failure ratio) reaches 1; the larger of the two there names it.

    Returns:
        (alpha_m, alpha_t, alpha_tip, search state, outer status, alpha_s):
        the mobility, trafficability, tip-over and soil-failure angles, rad
        (pi/2 where not reached; of mobility and soil failure only the first
        one is searched).
    """
    dtype = jnp.result_type(rover.mass, soil.c, rover.wheel_positions)
    sg = jax.lax.stop_gradient
    alpha_tip = tipover_slope(rover, 0.0)
    alpha_hi = sg(jnp.minimum(alpha_tip, 0.5 * math.pi) - TIP_MARGIN).astype(dtype)
    st, alpha, bracketed, outer_status = _straight_search(
        sg(soil), sg(rover), s_max, nodes, alpha_hi, with_point
    )
    alpha_m0, alpha_t0, m_found, t_found = _limit_angles(alpha, bracketed, alpha_hi)
    # Masked rows get a harmless point to linearise at (double-where).
    z = jnp.stack(
        [
            jnp.where(m_found, st.slip_m[1], 0.5 * s_max),
            jnp.where(m_found, alpha[1], 0.5 * alpha_hi),
            jnp.where(t_found, alpha[0], 0.5 * alpha_hi),
        ]
    )

    z = implicit_root(
        functools.partial(_straight_residual, nodes=nodes),
        z,
        (soil, rover),
        (jnp.asarray(s_max, dtype),),
    )
    alpha_state = jnp.where(m_found, z[1], alpha_m0)
    alpha_t = jnp.where(t_found, z[2], alpha_t0)
    soil_binds = st.soil_m[1] > 0
    half = jnp.asarray(0.5 * math.pi, dtype)
    alpha_m = jnp.where(soil_binds, half, alpha_state)
    alpha_s = jnp.where(soil_binds, alpha_state, half)
    return alpha_m, alpha_t, alpha_tip, st, outer_status, alpha_s


def max_slope_climbing(soil, rover, s_max, nodes):
    alpha_m, alpha_t, alpha_tip, st, outer_status, alpha_s = straight_limits(
        soil, rover, s_max, nodes, True
    )
    slope, code = combine_limits(alpha_m, alpha_t, alpha_tip, alpha_s)
    rover0 = jax.lax.stop_gradient(rover)
    # The operating point at the limit, from the search loop's last pass
    # (row 1: the steady slip at the binding slope); no derivatives.
    pick = lambda x: x[1]
    forces = jax.tree_util.tree_map(pick, st.forces)
    at = st.final_alpha
    loads = wheel_loads(rover0, at, 0.0)
    inner = bracket_result(st.inner)
    op = compose_operating_point(
        rover0,
        at,
        jnp.zeros_like(at),
        st.final_slip,
        jnp.zeros_like(at),
        loads,
        forces,
        inner.bracketed[1],
    )
    # Status: the search of the binding row and the wheels at the limit
    # (mobility is row 1, trafficability row 0).
    row = jnp.where((code == MOBILITY) | (code == SOIL_FAILURE), 1, 0)
    searched = (code <= TRAFFICABILITY) | (code == SOIL_FAILURE)
    binding_search = jnp.where(searched, outer_status[row], RESULTS.successful)
    binding_kernel = jnp.where(searched, st.kstat[row], RESULTS.successful)
    status = worst_status(
        binding_search,
        binding_kernel,
        kernel_status(forces, loads),
        jnp.where(
            jnp.isfinite(slope) & (st.phase == 3), RESULTS.successful, RESULTS.max_steps_reached
        ),
    )
    failed = status != RESULTS.successful
    nan = jnp.full_like(slope, jnp.nan)
    return MaxSlope(
        slope=jnp.where(failed, nan, slope),
        limit_code=jnp.where(failed, TRAFFICABILITY, code).astype(jnp.int32),
        mobility_slope=alpha_m,
        trafficability_slope=alpha_t,
        tipover_slope=alpha_tip,
        operating_point=op,
        status=status.astype(jnp.int32),
        torque_bound=torque_bound(rover),
        soil_failure_slope=alpha_s,
    )
