"""Elementwise safeguarded Newton for monotone scalar equations (one per state).

Used by the sinkage solve: every state of a batch solves its own f(y) = 0
with f increasing through its first root, by a bracketed secant iteration
on values only.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["SecantState", "safeguarded_secant", "secant_start", "secant_step"]


class SecantState(NamedTuple):
    """Per-state carry of `safeguarded_secant` (arrays of one shape).

    Attributes:
        y: The next point to evaluate (after `done`: the result).
        y_prev, r_prev: The last evaluation (r_prev NaN before one).
        slope: The slope of the last step.
        lo, hi: The bracket; hi_known: whether f(hi) >= 0 was seen.
        k: Evaluations so far.
        done, pinned, measured: See `safeguarded_secant`.
    """

    y: jax.Array
    y_prev: jax.Array
    r_prev: jax.Array
    slope: jax.Array
    lo: jax.Array
    hi: jax.Array
    hi_known: jax.Array
    k: jax.Array
    done: jax.Array
    pinned: jax.Array
    measured: jax.Array


def secant_start(y0, slope0, y_lo, y_hi) -> SecantState:
    """The carry before the first evaluation of `safeguarded_secant`."""
    false = jnp.zeros(y0.shape, bool)
    return SecantState(
        y0,
        y0,
        jnp.full_like(y0, jnp.nan),
        jnp.broadcast_to(slope0, y0.shape),
        jnp.broadcast_to(y_lo, y0.shape),
        jnp.broadcast_to(y_hi, y0.shape),
        false,
        jnp.zeros(y0.shape, jnp.int32),
        false,
        false,
        false,
    )


def secant_step(state: SecantState, value, slope0, y_hi, trusted, first_trusted=0.0):
    """One step of `safeguarded_secant` from f(state.y) = value (frozen where done).

    For loops that evaluate f themselves (e.g. on gathered states); the
    arguments are `safeguarded_secant`'s.
    """
    y, y_prev, r_prev, slope, lo, hi, hi_known, k, done, pinned, measured = state
    trusted2 = trusted * trusted
    below = value < 0
    lo = jnp.where(below, jnp.maximum(lo, y), lo)
    hi_known = hi_known | ~below
    hi = jnp.where(below, hi, jnp.minimum(hi, y))
    secant = (value - r_prev) / jnp.where(y != y_prev, y - y_prev, 1.0)
    usable = (
        jnp.isfinite(r_prev)
        & jnp.isfinite(secant)
        & (secant > 0.3 * slope0)
        & (secant < 3.0 * slope0)
    )
    slope = jnp.where(usable & ~done, secant, slope)  # frozen once done
    newton = y - value / slope
    fallback = jnp.where(hi_known, 0.5 * (lo + hi), jnp.minimum(y + 1.0, hi))
    ok = (newton >= lo) & (newton <= hi) & jnp.isfinite(newton)
    y_new = jnp.where(ok, newton, fallback)
    now_pinned = below & (y >= y_hi)
    # Already well within tolerance (trusted^2 / 4, i.e. rtol / 2 for the
    # sinkage): stop here, keeping y where the step would leave the bracket
    # (a bisection fallback from a collapsed bracket would only move away).
    met = jnp.abs(value) <= 0.25 * trusted2
    first = k == 0
    small = met | (
        ok
        & jnp.where(first, jnp.abs(value) <= first_trusted, usable)
        & (first | (jnp.abs(value * r_prev) <= trusted2))
    )
    y_new = jnp.where(done | now_pinned | (met & ~ok), y, y_new)
    return SecantState(
        y_new,
        jnp.where(done, y_prev, y),
        jnp.where(done, r_prev, value),
        slope,
        lo,
        hi,
        hi_known,
        k + jnp.where(done, 0, 1),
        done | small | now_pinned,
        pinned | (now_pinned & ~done),
        jnp.where(done, measured, usable & ok),
    )


def safeguarded_secant(
    f,
    y0,
    slope0,
    y_lo,
    y_hi,
    trusted,
    max_steps,
    first_trusted=0.0,
    *,
    return_slope=False,
    aux_like=None,
):
    """Secant iteration on f(y) = 0 (values only), f increasing through its first root.

    The first step uses the model slope `slope0` (e.g. of a closed-form
    approximation of f); later steps use the secant through the last two
    evaluations, kept only while it is within [0.3, 3] x `slope0`. The
    bracket [lo, hi] keeps f(lo) < 0 <= f(hi) (hi = y_hi until an evaluation
    shows f >= 0); a step that leaves it is replaced by bisection (or by a
    step of +1 in y while hi is still the unverified upper end). A secant
    step from residuals r_prev, r leaves about C |r_prev r| (C = |f''/2f'|),
    so the loop stops once a secant step has been applied from
    |r_prev r| <= trusted^2 (the Newton rule |r| <= trusted is the case
    r_prev = r), or at a point with |r| <= trusted^2 / 4, which already meets it
    (the step is still taken where it stays in the bracket). The first step,
    on `slope0` alone, is trusted from |r| <= `first_trusted` (0: never): a
    step on a slope of relative error e leaves about e |r| + C r^2, so pass
    ~ C trusted^2 / e where `slope0` is known to e (e.g. from a solve of a
    nearby function), C the secant rule's constant (~0.02 for the sinkage):
    the step then leaves what a trusted secant step does.

    Values only: no derivative pass, so f is traced once and a step costs
    one evaluation (two value evaluations cost about what one with its JVP
    does, and compile in two thirds of the time, measured on the sinkage).

    Args:
        f: Elementwise function, increasing through its first root.
        y0: Start, any shape.
        slope0: Model slope df/dy (> 0) at y0, shape of y0.
        y_lo, y_hi: Bounds of y.
        trusted: Residual scale: a step leaving ~C |r_prev r| is trusted
            when |r_prev r| <= trusted^2.
        max_steps: Evaluation budget per state.
        first_trusted: Residual from which the first step is trusted.
        return_slope: also return the slope of the last step, and whether
            it was measured: a usable secant of that step's evaluations, the
            step applied (not a bisection). Both are frozen once a state is
            done (static).
        aux_like: None, or a pytree of arrays of y0's shape: then f returns
            (value, aux) with aux like it, and the result ends with
            (y_prev, aux_prev, y_last, aux_last): the last two evaluations of
            each state (frozen once done; before a second evaluation y_prev
            is y0 and aux_prev is `aux_like`).

    Returns:
        (y, converged, pinned, steps), and (slope, measured) if
        `return_slope`: pinned means y reached y_hi with f < 0; steps counts
        evaluations of f per state.
    """

    def step(carry):
        state, aux = carry
        if aux_like is None:
            value = f(state.y)
        else:
            value, new_aux = f(state.y)
            _, _, y_b, aux_b = aux
            aux = jax.tree_util.tree_map(
                lambda old, new: jnp.where(state.done, old, new),
                aux,
                (y_b, aux_b, state.y, new_aux),
            )
        return secant_step(state, value, slope0, y_hi, trusted, first_trusted), aux

    def keep_going(carry):
        state = carry[0]
        return jnp.any(~state.done) & (jnp.max(state.k) < max_steps)

    init = secant_start(y0, slope0, y_lo, y_hi)
    aux0 = () if aux_like is None else (y0, aux_like, y0, aux_like)
    state, aux = jax.lax.while_loop(keep_going, step, (init, aux0))
    y, k, done, pinned = state.y, state.k, state.done, state.pinned
    slope, measured = state.slope, state.measured
    out = (y, done & ~pinned, pinned, k) + ((slope, measured) if return_slope else ())
    return out + (tuple(aux) if aux_like is not None else ())
