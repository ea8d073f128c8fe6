"""Slope limits crossing a slope: bisection on the operating-point classification.

Each bisection point is classified by `classify_limit` (tip-over, no steady
state, mobility, soil failure, traversable). Mobility and soil failure are
state criteria of the steady operating point: at the limit they are
re-attached as one joint implicit root z = (slip, beta_v, eta, alpha) of
(force and yaw balance, max(torque ratio, soil-failure ratio) - 1).

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from ._bearing import soil_failure_ratio
from ._force_balance import balance_of, kernel_status, rover_forces
from ._balance_newton import default_guess, placeholder_balance, solve_balance
from ._operating_point import compose_operating_point
from ._results import RESULTS
from ._rover import tipover_slope, wheel_loads
from ._slope_result import (
    FAILED,
    MOBILITY,
    NONE,
    SOIL_FAILURE,
    TIPOVER,
    TRAFFICABILITY,
    MaxSlope,
    classify_limit,
    torque_bound,
)
from ._solvers import implicit_root, worst_status

__all__ = ["max_slope_crossing"]


def _classify(sol, soil, rover, slope, heading):
    """(limit code, status) of a crossing balance solution.

    The status is the worst of the parts (tip-over, no steady state, the
    wheels' sinkage solves); a failed wheel solve gives the internal code
    `FAILED`.
    """
    ratio = jnp.max(sol.forces.torque / rover.torque_limit, -1)
    soil_ratio = soil_failure_ratio(soil, rover, sol.forces, sol.loads, slope, heading)
    tipped = jnp.min(sol.loads, -1) <= 0
    status = worst_status(
        jnp.where(tipped, RESULTS.tipover, RESULTS.successful),
        jnp.where(sol.converged & sol.within, RESULTS.successful, RESULTS.no_steady_state),
        kernel_status(sol.forces, sol.loads),
    )
    return classify_limit(status, ratio, soil_ratio), status


def _crossing_mobility_residual(z, params, consts, *, nodes):
    """(`balance_of`, state criterion - 1) at z = (slip, beta_v, eta, alpha).

    The state criterion is max(max_i T_R,i / tau_i, soil-failure ratio): at
    the limit the binding one is the larger.
    """
    soil, rover = params
    (heading,) = consts
    alpha = z[..., 3]
    loads = wheel_loads(rover, alpha, heading)
    forces = rover_forces(soil, rover, loads, z[..., 0], z[..., 1], nodes, z[..., 2])
    balance = balance_of(rover, forces, alpha, heading)
    torque = jnp.max(forces.torque / rover.torque_limit, -1)
    soil_ratio = soil_failure_ratio(soil, rover, forces, loads, alpha, heading)
    state = jnp.maximum(torque, soil_ratio) - 1.0
    return jnp.concatenate([balance, state[..., None]], -1)


def max_slope_crossing(soil, rover, heading, s_max, nodes, steps: int = 32):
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
        code, status = _classify(sol, soil0, rover0, mid, heading)
        ok = code == NONE
        keep = lambda new, old: jnp.where(
            ok.reshape(ok.shape + (1,) * (jnp.ndim(new) - ok.ndim)), new, old
        )
        return (
            jnp.where(ok, mid, lo),
            jnp.where(ok, hi, mid),
            jnp.where(ok, code_hi, code),
            jnp.where(ok, status_hi, status),
            jax.tree_util.tree_map(keep, sol, lo_sol),
        )

    # The feasible end's solution starts as a placeholder (NaN forces), so that
    # the balance is traced once, inside the loop.
    guess0 = default_guess(shape, dtype)
    lo_sol0 = placeholder_balance(guess0, wheel_loads(rover0, jnp.zeros(shape, dtype), heading))
    lo, hi, code_hi, status_hi, lo_sol = jax.lax.fori_loop(
        0,
        steps,
        body,
        (
            jnp.zeros(shape, dtype),
            sg(alpha_tip),
            jnp.full(shape, TIPOVER, jnp.int32),
            jnp.full(shape, RESULTS.tipover, jnp.int32),
            lo_sol0,
        ),
    )
    code = code_hi.astype(jnp.int32)
    alpha_b = sg(0.5 * (lo + hi))

    # Mobility and soil failure: re-attach d(alpha)/d(params) through the
    # joint root z = (slip, beta_v, eta, alpha) of (balance, state criterion
    # - 1): one level of implicit differentiation, not one nested inside another.
    z = jnp.concatenate([lo_sol.x, alpha_b[..., None]], -1)
    is_m = (code == MOBILITY) | (code == SOIL_FAILURE)
    z_safe = jnp.where(is_m[..., None], z, jnp.asarray([0.1, 0.0, 0.0, 0.1], dtype))
    held = jnp.concatenate([lo_sol.held, jnp.zeros(shape + (1,), bool)], -1)
    z = implicit_root(
        functools.partial(_crossing_mobility_residual, nodes=nodes),
        z_safe,
        (soil, rover),
        (heading,),
        held=held & is_m[..., None],
    )
    alpha_m = z[..., 3]
    # Trafficability when crossing: value from the bisection only (no derivative;
    # see max_slope's docstring).
    slope = jnp.where(is_m, alpha_m, jnp.where(code == TIPOVER, alpha_tip, alpha_b))
    failed = code == FAILED
    nan = jnp.full(shape, jnp.nan, dtype)
    half = jnp.full(shape, 0.5 * math.pi, dtype)
    # The operating point of the last feasible bisection point (within
    # 2^-32 of the tip-over angle below `slope`), without derivatives.
    op = compose_operating_point(
        rover0,
        lo,
        heading,
        lo_sol.x[..., 0],
        lo_sol.x[..., 1],
        lo_sol.loads,
        lo_sol.forces,
        lo_sol.converged & lo_sol.within,
        lo_sol.x[..., 2],
    )
    status = jnp.where(failed, status_hi, RESULTS.successful)
    return MaxSlope(
        slope=jnp.where(failed, nan, slope),
        limit_code=jnp.where(failed, TRAFFICABILITY, code).astype(jnp.int32),
        mobility_slope=jnp.where(code == MOBILITY, slope, half),
        trafficability_slope=jnp.where(code == TRAFFICABILITY, slope, half),
        tipover_slope=alpha_tip,
        operating_point=op,
        status=status.astype(jnp.int32),
        torque_bound=torque_bound(rover),
        soil_failure_slope=jnp.where(code == SOIL_FAILURE, slope, half),
    )
