"""Slope limits crossing a slope: bisection on the operating-point classification.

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

from ._operating_point import (
    compose_operating_point,
    kernel_status,
    placeholder_balance,
    rover_forces,
    solve_balance,
    traction,
)
from ._results import RESULTS
from ._rover import tipover_slope, wheel_loads
from ._slope_result import (
    FAILED,
    MOBILITY,
    NONE,
    TIPOVER,
    TRAFFICABILITY,
    MaxSlope,
    torque_bound,
)
from ._solvers import implicit_root, worst_status

__all__ = ["max_slope_crossing"]


def _classify(sol, rover):
    """(limit code, status, torque ratio) of a crossing balance solution.

    The status is the worst of the parts (tip-over, no steady state, the
    wheels' sinkage solves); a failed wheel solve gives the internal code
    `FAILED`.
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
                                         FAILED)))
    return code.astype(jnp.int32), status, ratio


def _crossing_mobility_residual(z, params, consts, *, nodes):
    """(force balance / weight, max_i T_R,i / tau_i - 1) at z = (slip, beta_v, alpha)."""
    soil, rover = params
    (heading,) = consts
    alpha = z[..., 2]
    loads = wheel_loads(rover, alpha, heading)
    forces = rover_forces(soil, rover, loads, z[..., 0], z[..., 1], nodes)
    need = jnp.sin(alpha)[..., None] * jnp.stack(
        jnp.broadcast_arrays(jnp.cos(heading), jnp.sin(heading)), -1)
    balance = traction(rover, forces, z[..., 1]) / (rover.mass * rover.gravity) - need
    torque = jnp.max(forces.torque / rover.torque_limit, -1) - 1.0
    return jnp.concatenate([balance, torque[..., None]], -1)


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
    failed = code == FAILED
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
