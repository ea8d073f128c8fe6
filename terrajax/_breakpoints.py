"""Breakpoints of the contact integrands: j_x zero crossings, and ordered cuts.

Found without gradient (`stop_gradient`): the integrands are continuous at
these points, so an integral's derivative with respect to a breakpoint is
zero (the one exception, the skid transition of a locked wheel, keeps its
gradient in `terrajax._contact`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._fastmath import acos_one_minus, fast_exp, fast_log, sin_cos_bounded
from ._rules import CROWDED_RATIO, SHARP_N, VERY_CROWDED_RATIO, VERY_CROWDED_RATIO_BLUNT

__all__ = [
    "REFERENCE_ROOT_STEPS",
    "front_cuts",
    "jx_crossings",
    "split_rear_panel",
    "sorted_descending",
    "very_crowded_ratio",
]

#: Newton steps of `jx_crossings` at the reference grade (the default level: 4).
REFERENCE_ROOT_STEPS = 12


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

    The reference grade takes `REFERENCE_ROOT_STEPS`: at deep sinkage the
    cubic starts far off (h/r = 0.57: its discriminant says near-double where
    the roots are 0.48 rad apart), and four steps left two rear roots 0.013
    and 0.023 rad off, the reference grade 3.7e-8 of the load off (a review,
    session 22). The default level keeps four: its rear rules were measured
    with those roots, and with exact ones 16 of 200 000 `envelope_scan.py
    --roots` states went beyond its 1e-7 (roots right at theta_r; docs/model.md,
    "The review of session 22").

    Returns (rear_cuts, front_root, has_front_root, has_rear_root,
    first_is_root): `rear_cuts`, ascending in [theta_r, theta_m], are the
    rear-region roots, or the region's thirds where there are none (with one
    root, the third farther from it);
    `front_root` is the root in [theta_m, theta_f] where `has_front_root`;
    `first_is_root` says whether the lower rear cut is a root.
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
    # Without two roots the region's thirds fill in; one root takes the third
    # farther from it as the other cut, not a fixed one, which left a panel
    # ending just below the root: up to 9.5e-7 of the load (session 22).
    third, two_thirds = theta_r + span / 3.0, theta_r + span * (2.0 / 3.0)

    def farther_third(root):
        return jnp.where(jnp.abs(root - third) > jnp.abs(root - two_thirds), third, two_thirds)

    cut_b = jnp.where(has_b, root_b, jnp.where(rear_a, farther_third(root_a), third))
    cut_a = jnp.where(rear_a, root_a, jnp.where(has_b, farther_third(root_b), two_thirds))
    rear_cuts = (jnp.minimum(cut_a, cut_b), jnp.maximum(cut_a, cut_b))
    first_is_root = jnp.where(cut_a < cut_b, rear_a, has_b)
    return jax.lax.stop_gradient(
        (rear_cuts, root_a, has_a & ~rear_a, has_b | rear_a, first_is_root)
    )


def split_rear_panel(theta_r, cuts, theta_m, first_is_root, very_crowded):
    """The rear region's three inner edges: `cuts` and a cut in its worst panel.

    The panels [theta_r, c1], [c1, c2], [c2, theta_m] (`cuts` = (c1, c2) from
    `jx_crossings`) get a fourth by splitting the one that Gauss-Legendre
    integrates worst:
      * panel 0 (graded u^3 at theta_r, so coarsest at its far end) at its
        midpoint; its width counts twice where it ends at a j_x root, else
        1.5 times (so that the region's thirds, where there is no root, are
        split there by a margin, not by rounding);
      * an inner panel [a, b] at the geometric mean of its distances to
        theta_r, theta_r + sqrt((a - theta_r)(b - theta_r)), or at a quarter
        of b's distance, whichever is higher; its width counts times R / 4
        where that exceeds 1, R = width / (a - theta_r) under the rule the
        panel gets (`_crowding`: `terrajax._rules.crowded_rear_rule` grades
        crowded panels, R^(1/2) or R^(1/3)), since the stress law's branch
        point at theta_r lies that close before it (a j_x root just above
        theta_r). Counted plainly (width / (4 (a - theta_r)), session 20), two
        roots next to theta_r sent the split into the narrow panel between
        them, which u^3 integrates well, and left the wide last panel from
        the upper root to theta_m crowded (up to 8e-6 of the load). The
        quarter keeps the upper part at most 3x wider than its
        distance to theta_r, so that it needs no graded rule: it often ends
        at the other j_x root, whose shear layer a rule graded towards its
        start would leave coarse (2e-6 of the load before, on slips that put
        the first root within 1e-3 of the region above theta_r).
    Measured on 5 x 20 000 states of the contract's envelope against the
    reference grade (`scripts/envelope_scan.py`): 20 beyond 1e-7 of the load
    with three rear panels (worst 4.3e-6), none in the rear region with four
    and the crowded rule (docs/model.md).

    `very_crowded`: per state, the ratio R beyond which the panel gets u^3
    (`very_crowded_ratio`).

    Returns the three inner edges, ascending (no gradient).
    """
    theta_r, theta_m, first_is_root = jax.lax.stop_gradient((theta_r, theta_m, first_is_root))
    c1, c2 = jax.lax.stop_gradient(cuts)
    d1, d2, d3 = c1 - theta_r, c2 - theta_r, theta_m - theta_r
    w0, w1, w2 = d1, c2 - c1, theta_m - c2
    tiny = jnp.finfo(jnp.result_type(d1)).tiny
    bad0 = jnp.where(first_is_root, 2.0, 1.5) * w0
    very_crowded = jax.lax.stop_gradient(very_crowded)
    bad1 = w1 * _crowding(w1 / jnp.maximum(d1, tiny), very_crowded)
    bad2 = w2 * _crowding(w2 / jnp.maximum(d2, tiny), very_crowded)
    split = jnp.where(
        (bad0 >= bad1) & (bad0 >= bad2),
        theta_r + 0.5 * w0,
        theta_r + jnp.where(bad1 >= bad2, _inner_split(d1, d2), _inner_split(d2, d3)),
    )
    return sorted_descending(*jnp.broadcast_arrays(c1, c2, split))[::-1]


def _crowding(ratio, very_crowded):
    """How much harder than plain an inner panel `ratio` times wider than its
    distance to theta_r is, under the rule it gets (`crowded_rear_rule`): u^p
    moves the branch point at theta_r from 1/ratio to (1/ratio)^(1/p) of the
    width, so the effective ratio is ratio^(1/p); at least 1. `very_crowded`:
    where p = 3 starts (`very_crowded_ratio`)."""
    # One polynomial log and exp per panel (XLA's log, and exp for each branch,
    # made `wheel_forces` ~4 % slower); the split needs no accuracy.
    exponent = jnp.where(
        ratio > very_crowded, 1.0 / 3.0, jnp.where(ratio > CROWDED_RATIO, 0.5, 1.0)
    )
    effective = fast_exp(exponent * fast_log(jnp.maximum(ratio, 1.0), False), False)
    return jnp.maximum(1.0, 0.25 * effective)


def _inner_split(da, db):
    """Distance from theta_r of the cut splitting an inner panel whose ends lie
    da < db above theta_r (`split_rear_panel`)."""
    return jnp.maximum(jnp.sqrt(da * db), 0.25 * db)


def sorted_descending(a, b, c):
    """Three arrays sorted elementwise, largest first (a sorting network)."""
    hi, lo = jnp.maximum(a, b), jnp.minimum(a, b)
    top, mid = jnp.maximum(hi, c), jnp.minimum(hi, c)
    return top, jnp.maximum(lo, mid), jnp.minimum(lo, mid)


def very_crowded_ratio(n):
    """The width ratio beyond which an inner rear panel is graded u^3, not u^2
    (`terrajax._rules.crowded_rear_rule`), for the stress law's exponent n (-).

    u^3 moves the branch point at theta_r farther off than u^2 but leaves the
    panel's far end 1.5x coarser; a milder branch point (larger n) pays for
    that only at larger ratios. Measured on the `envelope_scan.py --roots`
    states and the review's slips at theta_r (docs/model.md, "A root next to
    theta_r"): the ratio 30 for every n (session 21) left up to 1.2e-5 of the
    load at n = 1.48 and a ratio of 110, where u^2 gives 2e-7.
    """
    n = jax.lax.stop_gradient(n)
    return jnp.where(n < SHARP_N, VERY_CROWDED_RATIO, VERY_CROWDED_RATIO_BLUNT)


def front_cuts(
    theta_f, theta_r, theta_m, c_t, layer, front_root, has_front_root, has_rear_root, rear_cuts
):
    """The front region's three inner cuts, as offsets from theta_f (rad).

    One cut lies at the shear layer's edge, `layer` (a few e-folding widths of
    the shear factor, clipped to [1e-3, 0.25] of the region theta_f -
    theta_m), and two grow geometrically from it towards theta_m, so that
    panel widths grow by a bounded ratio. A j_x root (`front_root`, where
    `has_front_root`) replaces the geometric cut nearer it in log distance, or
    the layer's cut where it lies inside it. With a skid reversal (`c_t` =
    theta_f - theta_t > 0) the cuts are theta_t (the kink of j_x), the rear
    zone's layer below it or its j_x root, and a thin layer at theta_f (j_y);
    a layer that reaches past theta_m is cut in the rear region instead:
    `rear_cuts` (from `jx_crossings`) move there unless `has_rear_root`.

    Returns (cuts, ratio, reversal, rear_cuts): the three cuts stacked on a
    trailing axis, descending; the front's geometric ratio
    (`terrajax._rules.graded_front_rules` grades the states where it exceeds
    3); where a reversal is cut; the rear region's two cuts. No gradient
    flows through a cut but theta_t of a reversal: a locked wheel's shear
    factor jumps from -1 to +1 there, so the moving panel edge carries the
    jump's share of the derivative.
    """
    span = theta_f - theta_m
    layer_cut = jnp.clip(layer, 1e-3 * span, 0.25 * span)
    root_cut = theta_f - front_root
    # A root inside the layer's cut replaces it, so that the next panel is not
    # many times wider than its distance to theta_f, where the stress is
    # singular (docs/model.md: 24x, 1.6e-7 of the load, before); floored where
    # it is closer than 1e-6 of the region, which leaves a negligible panel.
    deep = has_front_root & (root_cut < layer_cut) & (c_t <= 0)
    layer_cut = jnp.where(deep, jnp.maximum(root_cut, 1e-6 * span), layer_cut)
    # The cube root as exp(log / 3), both vectorised by XLA:CPU; its cbrt is a
    # scalar call (~10 ns), evaluated once per stacked cut (measured: one F_z
    # 425 -> 391 ns/state; the polynomial log here was slower, 470).
    ratio = jnp.exp(jnp.log(span / layer_cut) / 3.0)
    g1, g2 = layer_cut * ratio, layer_cut * ratio * ratio
    # Else the geometric cut nearest the root (in log distance) becomes the
    # root: g1 is the nearer where root_cut^2 < g1 g2 = layer_cut span.
    use1 = has_front_root & ~deep & (root_cut * root_cut < layer_cut * span)
    use2 = has_front_root & ~deep & ~use1
    g1 = jnp.where(use1, root_cut, g1)
    g2 = jnp.where(use2, root_cut, g2)
    reversal = c_t > 0
    below_t = c_t + layer_cut
    overflow = reversal & (below_t > span) & ~has_front_root
    g2 = jnp.where(
        reversal,
        jnp.where(
            has_front_root, root_cut, jnp.where(overflow, jnp.sqrt(layer_cut * c_t), below_t)
        ),
        g2,
    )
    layer_cut = jnp.where(reversal, jnp.minimum(layer_cut, 0.5 * c_t), layer_cut)
    # Graded like the front: the layer's cut, then geometrically towards theta_r.
    rear_span = theta_m - theta_r
    excess = jnp.clip(below_t - span, 1e-3 * rear_span, 0.25 * rear_span)
    move = overflow & ~has_rear_root
    rear_cuts = jax.lax.stop_gradient(
        (
            jnp.where(move, theta_m - jnp.sqrt(excess * rear_span), rear_cuts[0]),
            jnp.where(move, theta_m - excess, rear_cuts[1]),
        )
    )
    g1 = jnp.where(reversal, c_t, jax.lax.stop_gradient(g1))
    layer_cut, g2 = jax.lax.stop_gradient((layer_cut, g2))
    cuts = jnp.stack(sorted_descending(*jnp.broadcast_arrays(layer_cut, g1, g2)), -1)
    return cuts, ratio, reversal, rear_cuts
