"""Sinkage from load: solve F_z(h) = W, differentiated implicitly.

The solve is Newton's method on y = log h with residual log F_z(e^y) - log W,
which is close to linear in y (F_z grows like h^(n + 1/2)), started from
Bekker's closed form for a rigid wheel (front region only). It runs as a
`jax.lax.custom_root`, so derivatives with respect to the load, slip, slip
angle, soil and wheel come from the implicit function theorem at the root,
dh/dp = -(dF_z/dp)/(dF_z/dh), not from unrolling the iterations.

Failure is reported, never hidden: a load above what the wheel carries at
h -> r gives `RESULTS.load_exceeds_capacity` (the values then belong to the
deepest sinkage tried), a Newton budget exhausted gives
`RESULTS.max_steps_reached`.

References:
    M. G. Bekker, "Introduction to Terrain-Vehicle Systems", 1969 (rigid
    wheel sinkage); Ishigami et al. (2006).
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from ._contact import (DEFAULT_NODES, WheelForces, _check_domain, contact_integrals,
                       state_is_valid, validate_state)
from ._params import Soil, Wheel, is_concrete
from ._results import RESULTS

__all__ = ["wheel_forces", "solve_sinkage"]

#: Deepest sinkage the solve may use, as a fraction of the radius.
MAX_SINKAGE_RATIO = 1.0 - 1e-6
MAX_STEPS = 40


def _bekker_start(soil, wheel, load):
    """Bekker's rigid-wheel sinkage, W = (3-n) K b sqrt(2r) h^(n+1/2) / 3."""
    n = soil.n
    modulus = soil.kc / wheel.width + soil.kphi
    coeff = jnp.maximum(3.0 - n, 0.3) * modulus * wheel.width * jnp.sqrt(2.0 * wheel.radius) / 3.0
    h0 = (load / coeff) ** (1.0 / (n + 0.5))
    return jnp.clip(h0, 1e-9 * wheel.radius, 0.9 * wheel.radius)


def _newton(f, y0, y_max, tol):
    """Damped Newton on f(y) = 0 with y <= y_max; returns (y, status, steps).

    Newton converges quadratically here (log F_z is nearly linear in log h),
    so a step of size d leaves an error of order d^2: the loop stops after
    applying a step below sqrt(tol) instead of spending one more evaluation
    to confirm it.
    """
    stop = jnp.sqrt(tol)

    def step(carry):
        y, k, done, _ = carry
        value, slope = jax.jvp(f, (y,), (jnp.ones_like(y),))
        slope_safe = jnp.where(slope > 0, slope, 1.0)
        dy = jnp.clip(-value / slope_safe, -1.0, 1.0)
        y_new = jnp.where(done, y, jnp.minimum(y + dy, y_max))
        # A state pinned at y_max with F_z still below the load cannot converge.
        pinned = (y >= y_max) & (value < 0)
        now_done = (jnp.abs(dy) < stop * jnp.maximum(1.0, jnp.abs(y))) | pinned
        return y_new, k + jnp.where(done, 0, 1), done | now_done, jnp.where(done, _, pinned)

    def keep_going(carry):
        _, k, done, _ = carry
        return jnp.any(~done) & (jnp.max(k) < MAX_STEPS)

    init = (y0, jnp.zeros(y0.shape, jnp.int32), jnp.zeros(y0.shape, bool),
            jnp.zeros(y0.shape, bool))
    y, k, done, pinned = jax.lax.while_loop(keep_going, step, init)
    status = jnp.where(pinned, RESULTS.load_exceeds_capacity,
                       jnp.where(done, RESULTS.successful, RESULTS.max_steps_reached))
    return y, status.astype(jnp.int32), k


def solve_sinkage(soil: Soil, wheel: Wheel, load, slip, slip_angle, gravity=9.80665,
                  *, nodes: int = DEFAULT_NODES):
    """Sinkage h (m) carrying `load`, with status; elementwise, no validation.

    Returns:
        (sinkage, status, num_steps): arrays of the broadcast state shape.
    """
    dtype = jnp.result_type(load, slip, slip_angle, wheel.radius, soil.n)
    tol = 1e-13 if dtype == jnp.float64 else 2e-6
    log_load = jnp.log(load)
    y_max = jnp.log(MAX_SINKAGE_RATIO * wheel.radius)

    def make_residual(params):
        soil_, wheel_, log_load_, slip_, slip_angle_, gravity_ = params

        def residual(y):
            fz = contact_integrals(soil_, wheel_, jnp.exp(y), slip_, slip_angle_, gravity_,
                                   nodes=nodes, normal_only=True)["normal_force"]
            return jnp.log(jnp.maximum(fz, jnp.finfo(dtype).tiny)) - log_load_

        return residual

    params = (soil, wheel, log_load, slip, slip_angle, gravity)
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in jax.tree_util.tree_leaves(params)))
    y0 = jnp.broadcast_to(jnp.log(_bekker_start(soil, wheel, load)), shape).astype(dtype)
    # The iterations see no tangents (stop_gradient); custom_root below attaches
    # the implicit derivative at the root.
    fixed = jax.lax.stop_gradient(params)
    y0 = jax.lax.stop_gradient(y0)
    y_star, status, steps = _newton(make_residual(fixed), y0, y_max, tol)

    def tangent_solve(g, rhs):  # the Jacobian is diagonal: one state, one sinkage
        return rhs / g(jnp.ones_like(rhs))

    y = jax.lax.custom_root(make_residual(params), y_star, lambda f, guess: guess,
                            tangent_solve)
    return jnp.exp(y), status, steps


def unchecked_wheel_forces(soil, wheel, load, slip, slip_angle, gravity=9.80665,
                           nodes=DEFAULT_NODES):
    """`wheel_forces` without host-side validation (traceable, never raises)."""
    valid = state_is_valid(soil, wheel, slip, slip_angle, gravity) & (load > 0) & jnp.isfinite(load)
    safe_load = jnp.where(valid, load, 1.0)
    h, status, steps = solve_sinkage(soil, wheel, safe_load, slip, slip_angle, gravity,
                                     nodes=nodes)
    out = contact_integrals(soil, wheel, h, slip, slip_angle, gravity, nodes=nodes)
    out = {k: jnp.where(valid, v, jnp.nan) for k, v in out.items()}
    status = jnp.where(valid, status, RESULTS.invalid_input).astype(jnp.int32)
    return WheelForces(sinkage=jnp.where(valid, h, jnp.nan), status=status, num_steps=steps,
                       **out)


_wheel_forces_jit = jax.jit(unchecked_wheel_forces, static_argnames="nodes")


def wheel_forces(soil: Soil, wheel: Wheel, load, slip, slip_angle, gravity=9.80665,
                 *, nodes: int = DEFAULT_NODES, throw: bool = True) -> WheelForces:
    """Wheel forces at the sinkage that carries a normal load (SPEC §5).

    Solves F_z(h) = load for the sinkage h, then integrates the stresses.
    Inputs broadcast against each other and against array-valued soil and
    wheel fields; the function works under `jit`, `vmap`, `grad` and
    `jacfwd` (the sinkage is differentiated implicitly).

    Args:
        soil: `Soil` parameters.
        wheel: `Wheel` geometry.
        load: Normal load W, N (> 0).
        slip: Slip ratio s in [-1, 1]; s = -1 is the locked wheel.
        slip_angle: beta, rad, |beta| < pi/2.
        gravity: m/s^2 (bulldozing term only).
        nodes: Gauss-Legendre nodes per panel (4 panels); static.
        throw: when the result is concrete (not traced), raise if any state's
            solve failed. Traced results never raise: read `status`.

    Returns:
        `WheelForces`, with `status` per state (`RESULTS`).

    Raises:
        ValueError: a concrete input is out of its domain (the message names it).
        RuntimeError: `throw` and some state's sinkage solve failed.

    References:
        Ishigami et al. (2006), §2; SPEC.md §5.
    """
    validate_state(soil, wheel, slip, slip_angle, gravity)
    _check_domain("load", load, lambda v: v > 0, "> 0 N")
    out = _wheel_forces_jit(soil, wheel, load, slip, slip_angle, gravity, nodes)
    if throw and is_concrete(out.status):
        status = np.asarray(out.status)
        bad = status != RESULTS.successful
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0]) if status.ndim else ()
            code = RESULTS(int(status[idx]))
            pick = lambda x: np.broadcast_to(np.asarray(x), status.shape)[idx]  # noqa: E731
            raise RuntimeError(
                f"sinkage solve failed ({code.name}) for load={pick(load)!r} N, "
                f"slip={pick(slip)!r}, slip_angle={pick(slip_angle)!r} rad"
                + (f" at index {idx}" if idx else "")
                + f"; {int(bad.sum())} of {status.size} states failed. "
                "Pass throw=False to get the status array instead.")
    return out
