"""The panels of a skid reversal near a locked wheel (no gradient).

Braking with a skid reversal (`Soil.skid_transition`), j_x is zero at
theta_t and, in the front zone (theta_t, theta_f), at theta_f too. Near a
locked wheel (slip s -> -1, kappa = 1/(1 + s) -> inf) the shear factor
saturates at -1 below theta_t and +1 above it, except in boundary layers
whose widths scale with 1 + s: below theta_t, above it, and at theta_f (the
front zone's j_x, and j_y). Gauss-Legendre that steps over a layer of width
d misses ~d times the shear strength, up to 1e-3 of the load with the
default level's four front panels. Such a state lends the rear row to the
zone below theta_t: the rear row covers [theta_r, theta_t], with theta_m
as a cut and the layer below theta_t as its last panel, and the front row
covers the front zone [theta_t, theta_f] with a panel per layer and one
inside, each layer panel `REVERSAL_LAYER_WIDTHS` e-folding widths wide
(`terrajax._rules.reversal_layer_rules`; docs/model.md, "Skid reversal
near a locked wheel").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._rules import (
    REVERSAL_FRONT_LAYER_WIDTHS,
    REVERSAL_LAYER_WIDTHS,
    REVERSAL_MU_LADDER,
    REVERSAL_Y_LAYER_WIDTHS,
)

__all__ = ["near_locked_reversal"]


def near_locked_reversal(theta_f, theta_r, theta_m, c_t, n, rate, front_rate, rate_y, lend_allowed):
    """Where a reversal lends the rear row to the front zone, and its cuts.

    Args:
        theta_f, theta_r, theta_m: contact angles, rad.
        c_t: theta_f - theta_t, rad (> 0 where a reversal is cut).
        n: the stress law's exponent (-).
        rate: |d(j_x/k_x)/d theta| just below theta_t (1/rad).
        front_rate: (at theta_t, at theta_f) the same in the front zone.
        rate_y: |d(j_y/k_y)/d theta| (1/rad).
        lend_allowed: states without j_x roots and not locked.

    Returns (lend, rear_edges, front_offsets, level):
    `rear_edges`, the rear row's four upper edges, ascending (its lower edge
    is theta_r, its upper theta_t); `front_offsets`, the front row's four
    upper edges as offsets from theta_f, descending (the first c_t); `level`,
    which front rule of `terrajax._rules.reversal_layer_rules` (0: plain
    Gauss-Legendre inside, k: `REVERSAL_MU_LADDER[k - 1]`).
    """
    theta_f, theta_r, theta_m, c_t, n, rate, rate_y = jax.lax.stop_gradient(
        (theta_f, theta_r, theta_m, c_t, n, rate, rate_y)
    )
    rate_t, rate_f = jax.lax.stop_gradient(front_rate)
    tiny = jnp.finfo(jnp.result_type(theta_f)).tiny
    theta_t = theta_f - c_t
    rear_span = theta_t - theta_r
    width = REVERSAL_LAYER_WIDTHS / jnp.maximum(rate, tiny)
    lend = lend_allowed & (c_t > 0) & (width < rear_span)
    # The layer below theta_t; theta_m stays a cut (the stress law changes there).
    below = theta_t - jnp.minimum(width, 0.5 * rear_span)
    low, high = jnp.minimum(below, theta_m), jnp.maximum(below, theta_m)
    rear_edges = (theta_r + 0.5 * (low - theta_r), low, high, theta_t)
    # The front zone: the layers at theta_t, at theta_f (j_x) and inside it (j_y).
    at_t = jnp.minimum(REVERSAL_LAYER_WIDTHS / jnp.maximum(rate_t, tiny), 0.25 * c_t)
    at_f = jnp.minimum(REVERSAL_FRONT_LAYER_WIDTHS / jnp.maximum(rate_f, tiny), 0.25 * c_t)
    at_y = jnp.minimum(REVERSAL_Y_LAYER_WIDTHS / jnp.maximum(rate_y, tiny), at_f / 3.0)
    front_offsets = (c_t, c_t - at_t, at_f, at_y)
    # The inner panel's strength towards theta_f: the branch point at theta_f
    # against the panel's far end; a blunter law (larger n) wants milder grading.
    inner = (c_t - at_t - at_f) / jnp.maximum(at_f, tiny)
    mu_inner = jnp.minimum(0.75 * jnp.arcsinh(inner), 2.0 + 2.0 / n)
    ratio = REVERSAL_MU_LADDER[1] / REVERSAL_MU_LADDER[0]
    k = jnp.round(jnp.log(mu_inner / REVERSAL_MU_LADDER[0]) / jnp.log(ratio))
    # Plain up to a ratio of 2.5: both caps give exactly 2, where rounding must not flip it.
    level = jnp.where(inner > 2.5, jnp.clip(k, 0, len(REVERSAL_MU_LADDER) - 1) + 1, 0)
    return lend, rear_edges, front_offsets, level
