"""Breakpoints of the contact integrands: j_x zero crossings, and ordered cuts.

Found without gradient (`stop_gradient`): the integrands are continuous at
these points, so an integral's derivative with respect to a breakpoint is
zero (the one exception, the skid transition of a locked wheel, keeps its
gradient in `terrajax._contact`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._fastmath import acos_one_minus, sin_cos_bounded

__all__ = ["jx_crossings", "sorted_descending"]


def jx_crossings(theta_f, theta_r, theta_m, sin_f, q, driving, steps: int = 4):
    """Inner breakpoints of the rear and front regions (no gradient).

    With g(theta) = q (theta_f - theta) - (sin theta_f - sin theta) (j_x up to
    a positive factor when braking), g' = cos theta - q vanishes at
    +-theta*, theta* = acos(q). g is monotone on [theta_r, -theta*],
    [-theta*, theta*] and [theta*, theta_f], and positive on the last; so
    there is at most one root in each of the first two, found by safeguarded
    Newton (polynomial sin/cos: every angle is inside (-pi/2, pi/2)) from
    the roots of the small-angle cubic, sin t ~ t - t^3/6:
    g ~ (theta_f - t) (q - 1 + (theta_f^2 + theta_f t + t^2)/6), so
    t = (-theta_f +- sqrt(24 (1 - q) - 3 theta_f^2)) / 2, or the bracket's
    midpoint where that discriminant is <= 0 (there the four steps can leave
    a root off by ~0.02 rad, next to a double root where j_x barely changes
    sign, so the forces do not notice). Four steps from there move the
    forces by at most 5e-12 of the load at the default level and 1e-13 at
    the reference grade, against 40 steps (measured on 4000 braking-heavy
    states of the contract's envelope, and with grousers and skid reversal);
    from the midpoint alone ten steps were needed.

    Returns (rear_cuts, front_root, has_front_root, has_rear_root): `rear_cuts` in [theta_r,
    theta_m] is the rear-region root if there is one, else the region's
    midpoint; `front_root` the root in [theta_m, theta_f] where
    `has_front_root`. When both roots fall in the rear region the one nearer
    theta_m is left to its panel's rule.
    """
    # No gradient flows through breakpoints (the integrand is continuous there).
    theta_f, theta_r, theta_m, sin_f, q, driving = jax.lax.stop_gradient(
        jnp.broadcast_arrays(theta_f, theta_r, theta_m, sin_f, q, driving)
    )

    def g_and_slope(t):
        sin_t, cos_t = sin_cos_bounded(t)
        return q * (theta_f - t) - (sin_f - sin_t), cos_t - q

    theta_star = acos_one_minus(1.0 - jnp.clip(q, -1.0, 1.0))

    def bracketed_root(lo, hi, sign, x0):
        # sign * g is increasing on [lo, hi], with sign * g(lo) < 0 < sign * g(hi).
        def body(_, carry):
            lo, hi, x = carry
            fx, dfx = g_and_slope(x)
            fx, dfx = sign * fx, sign * dfx
            lo = jnp.where(fx < 0, x, lo)
            hi = jnp.where(fx < 0, hi, x)
            newton = x - fx / jnp.where(dfx > 0, dfx, 1.0)
            inside = (dfx > 0) & (newton >= lo) & (newton <= hi)
            return lo, hi, jnp.where(inside, newton, 0.5 * (lo + hi))

        return jax.lax.fori_loop(0, steps, body, (lo, hi, x0))[2]

    braking = ~driving
    # Root a in [-theta*, theta*], where g increases (exists only if theta_f >
    # theta*); root b in [theta_r, -theta*], where g decreases. Both searches
    # (and the sign checks) run stacked: one traced copy of g each.
    lo_a = jnp.maximum(-theta_star, theta_r)
    hi_a = jnp.minimum(theta_star, theta_f)
    hi_b = -theta_star
    g_lo_a, g_r, g_hi_b = g_and_slope(jnp.stack([lo_a, theta_r, hi_b]))[0]
    has_a = braking & (theta_f > theta_star) & (g_lo_a < 0)
    has_b = braking & (theta_r < hi_b) & (g_r > 0) & (g_hi_b < 0)
    sign = jnp.array([1.0, -1.0], theta_f.dtype).reshape((2,) + (1,) * theta_f.ndim)
    lo, hi = jnp.stack([lo_a, theta_r]), jnp.stack([hi_a, hi_b])
    disc = 24.0 * (1.0 - q) - 3.0 * theta_f * theta_f
    # The cubic's roots: + for root a (sign +1), - for root b (sign -1).
    cubic = 0.5 * (sign * jnp.sqrt(jnp.maximum(disc, 0.0)) - theta_f)
    x0 = jnp.where(disc > 0, jnp.clip(cubic, lo, hi), 0.5 * (lo + hi))
    root_a, root_b = bracketed_root(lo, hi, sign, x0)
    # theta_m > 0 > -theta* >= root_b: root_b is always a rear-region root.
    rear_a = has_a & (root_a < theta_m)
    span = theta_m - theta_r
    cut_b = jnp.where(has_b, root_b, theta_r + span / 3.0)
    cut_a = jnp.where(rear_a, root_a, theta_r + span * (2.0 / 3.0))
    rear_cuts = (jnp.minimum(cut_a, cut_b), jnp.maximum(cut_a, cut_b))
    return jax.lax.stop_gradient((rear_cuts, root_a, has_a & ~rear_a, has_b | rear_a))


def sorted_descending(a, b, c):
    """Three arrays sorted elementwise, largest first (a sorting network)."""
    hi, lo = jnp.maximum(a, b), jnp.minimum(a, b)
    top, mid = jnp.maximum(hi, c), jnp.minimum(hi, c)
    return top, jnp.maximum(lo, mid), jnp.minimum(lo, mid)
