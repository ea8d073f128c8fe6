"""Wheel-soil contact: angles, stresses and wheel forces at a given sinkage.

Everything here is elementwise over broadcast state arrays; the quadrature
nodes live on two trailing axes (panel, node). SPEC.md §2-§5 fixes the model.

Quadrature. The integrands over [theta_r, theta_f] are piecewise smooth:
  * the normal stress has a kink at theta_m (front/rear laws meet there);
  * sigma ~ (cos theta - cos theta_f)^n has an algebraic endpoint singularity
    at theta_f (front) and, through the equivalent angle, at theta_r (rear);
  * when braking (s < 0), j_x can change sign inside the patch (at most
    twice); the Janosi factor sign(j)(1 - exp(-|j|/k)) is C^1 but not C^2
    there.
So the patch is cut at theta_m into four rear panels (at the j_x zero
crossings, or at thirds where there is none, and one more cut in the worst
of those three, `split_rear_panel`) and four front panels graded
towards theta_f, where the shear factor rises through a thin layer (one cut
moved onto a front j_x crossing); see docs/model.md. Each panel is
integrated with Gauss-Legendre after a change of variables theta = a +
(b - a) S(u) chosen per panel. The integrand is analytic inside every panel
and up to its inner cuts, so plain Gauss-Legendre (S(u) = u) converges
exponentially there; only the two outer panels end at the singularity
(theta_r's rear panel, theta_f's front panel). There one-sided integer
powers grade the nodes and leave the rest of the panel polynomial in u (a
non-integer power would not): S(u) = u^3 at theta_r (u^n becomes
u^(3n+2)), S(u) = 1 - (1 - u)^2 at theta_f, where the shear layer also lies
(u^n becomes u^(2n+1)). Crowded inner rear panels, steep fronts and skid
reversals take other rules chosen per state (`terrajax._rules`;
docs/model.md, "Quadrature", with the measured errors). The breakpoints are
found without gradient (`stop_gradient`): the integrand is continuous there,
so the integral's derivative with respect to a breakpoint is exactly zero.

References:
    Ishigami et al. (2006), eqs. (1)-(8); Wong & Reece (1967) for the stress
    distribution; Janosi & Hanamoto (1961) for the shear law. Extensions
    (issue 12, see `Soil`): Ding et al. (2010, 2015) slip- and skid-sinkage,
    Ding et al. (2011) grousers, Wong & Reece (1967, II) skid reversal,
    Hegedus (1960) / Bekker (1969) front bulldozing.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp

from ._angles import contact_angles, slip_kinematics
from ._breakpoints import (
    REFERENCE_ROOT_STEPS,
    front_cuts,
    jx_crossings,
    split_rear_panel,
    very_crowded_ratio,
)
from ._fastmath import fast_exp, sin_versine
from ._materialize import materialized
from ._laws import NO_STRESS, bulldozing_coefficients, safe_log, shear_factor, stress_exponent
from ._params import Soil, Wheel
from ._reversal import near_locked_reversal
from ._rule_choice import chosen_rules
from ._rules import CROWDED_RATIO, panel_rules

__all__ = [
    "contact_integrals",
    "stress_exponent",
    "DEFAULT_NODES",
    "REFERENCE_NODES",
]

#: Gauss-Legendre nodes per panel (eight panels per patch). Eight doubles are
#: one AVX-512 vector: 12 nodes cost nearly what 16 do (measured).
DEFAULT_NODES = 8
#: Nodes per panel of the reference-grade level (error <= 1e-10 of the load).
REFERENCE_NODES = 24
# Rear and front panels are integrated apart, each sum fused with its node work
# (front nodes evaluate one sine, rear nodes two: their own angle and the
# equivalent angle of the stress law), and the two sums added. Measured against
# session 13's one (state, panel, node) layout, in which front nodes evaluated
# their sine twice (4096 states, one `tj.jit` call, the same hour): one F_z
# 0.42 against 0.50-0.64 us/state, all four forces 0.80-0.84 against 0.88-0.91,
# `tj.wheel_forces` on 131 072 states 1.85-1.91 against 2.19-2.52. Tangents are
# faster with the two parts concatenated into one sum (`concatenate_panels=True`,
# a 20-log fit batch 0.69-0.84 against 0.93-0.94 s), which `wheel_forces`'
# derivative rule passes (`terrajax._root_forces`).

#: Shear boundary-layer panel width, in e-folding widths of the shear factor.
LAYER_WIDTHS = 6.0


def _contact_integrals(
    soil: Soil,
    wheel: Wheel,
    sinkage,
    slip,
    slip_angle,
    gravity,
    *,
    nodes: int = DEFAULT_NODES,
    normal_only: bool = False,
    concatenate_panels: bool = False,
    coarse: bool = False,
):
    """The force integrals of SPEC §5 at a sinkage (elementwise, no validation).

    The patch [theta_r, theta_f] is cut into four rear panels between
    theta_r and theta_m and four front panels between theta_m and theta_f
    (module docstring; `jx_crossings`, `split_rear_panel`); every panel gets `nodes`
    Gauss-Legendre points after the substitution of `panel_rules`. Rear
    panels evaluate the stress law at the equivalent angle, front panels at
    the angle itself.

    Args:
        soil, wheel: Parameters; fields broadcast with the states.
        sinkage: h, m, in (0, radius).
        slip: s in [-1, 1].
        slip_angle: beta, rad.
        gravity: m/s^2.
        nodes: Gauss-Legendre nodes per panel (static). Also picks the
            per-node polynomials (`terrajax._fastmath`): the reference grade's
            from `REFERENCE_NODES` on, else the default level's (they move
            the forces by up to ~2e-9 of the load), so more nodes below
            `REFERENCE_NODES` buy no accuracy beyond that.
        normal_only: compute F_z alone (the sinkage solve needs nothing else).
        concatenate_panels: sum the forces over the rear and front panels
            concatenated into one row of panels x nodes per state (static),
            not over each part apart. The same sums in another order (equal to
            rounding); their tangents are faster this way, so `wheel_forces`'
            derivative rule passes True.
        coarse: integrate on two panels, [theta_r, theta_m] and [theta_m,
            theta_f], with the graded rules of the singular ends and not the
            skid reversal's (static): the sinkage solve's first phase, whose
            four forces give the slopes the solve moves the fine forces along
            (`terrajax._moved_root`). At neither level's accuracy: F_z 8e-7
            relative on the benchmark's states, up to 1.3e-2 on the
            contract's envelope (near-locked wheels, thin shear layers).

    Returns:
        dict with normal_force, and unless `normal_only` also drawbar_pull,
        side_force, torque, theta_f, theta_r, theta_m.
    """
    r, b = wheel.radius, wheel.width
    # The per-node polynomials' accuracy follows the level (`terrajax._fastmath`).
    grade = nodes >= REFERENCE_NODES
    theta_f, theta_r, theta_m = contact_angles(soil, wheel, sinkage, slip)
    ratio = sinkage / r
    cos_f = 1.0 - ratio
    sin_f = jnp.sqrt(ratio * (2.0 - ratio))
    driving, q, locked, w = slip_kinematics(slip)
    # |beta| with derivative 0 at beta = 0 (jnp.abs has +1 there): every force
    # but F_y is even in beta, so its derivative at beta = 0 is exactly 0.
    nonzero = slip_angle != 0
    abs_beta = jnp.where(nonzero, jnp.abs(jnp.where(nonzero, slip_angle, 1.0)), 0.0)
    k_x = soil.kx0 + soil.kx1 * abs_beta
    k_y = soil.ky0 + soil.ky1 * abs_beta
    # XLA's tan, once per state: the polynomial cosine's absolute error made
    # sin/cos lose tan's relative accuracy as |beta| -> pi/2 (review, session 16).
    tan_beta = jnp.tan(slip_angle)
    kappa = jnp.where(driving, 1.0 - slip, w)
    # Grousers (Ding et al. 2011): soil is sheared at r_s = rho_s r, rho_s = 1 +
    # lam_s h_g / r; j_x = r (rho_s arc - kappa chord), shear acts on area r_s b.
    rho_s = 1.0 + soil.lam_s * wheel.grouser_height / r
    # Skid (Wong & Reece 1967, II): braking shear reverses at theta_t = theta_f -
    # c_t, c_t = skid_transition s^2 (theta_f - theta_m): none at s = 0, where
    # the wheel rolls freely (s^2 keeps the forces C^1 there), full when
    # locked. j_x of the rear zone is measured from theta_t.
    span = theta_f - theta_m
    c_t = jnp.where(driving, 0.0, soil.skid_transition * slip * slip) * span
    sin_t, vers_t = sin_versine(c_t, grade)
    chord_t = sin_f * vers_t + cos_f * sin_t  # sin(theta_f) - sin(theta_t)
    cos_t0 = cos_f + sin_f * sin_t - cos_f * vers_t  # cos(theta_t)
    # Front zone (theta > theta_t) of a reversal: Wong & Reece's j_x, zero at
    # theta_t and theta_f, slope chord_t / c_t (cos theta_f where c_t = 0).
    # Below c_t = 1e-3 its Taylor series (error ~c_t^4 / 120): the quotient's
    # derivative squares c_t, which underflows in float32 for the c_t ~ 1e-20 of
    # a slip ~ -1e-9 (an infinite dF/ds before; review, session 21).
    wide = c_t > 1e-3
    c_small = jnp.where(wide, 0.0, c_t)
    series = cos_f * (1.0 - c_small * c_small / 6.0) + sin_f * c_small * (
        0.5 - c_small * c_small / 24.0
    )
    zone_slope = jnp.where(wide, chord_t / jnp.where(wide, c_t, 1.0), series)
    dtype = jnp.result_type(theta_f)
    n_law = stress_exponent(soil, slip)  # slip- and skid-sinkage

    def col(x):  # a per-state value against the (panel, node) axes
        return jnp.asarray(x)[..., None, None]

    paper_rule = panel_rules(nodes, False)
    if coarse:  # one panel per region, graded at its singular end; no cuts
        start_r, width_r = col(theta_f - theta_r), col(theta_m - theta_r)
        eq_start, eq_width = jnp.zeros_like(start_r), col(span)
        start_f = width_f = col(span)
        u_r, w_r = (jnp.asarray(x[:1], dtype) for x in paper_rule[:2])
        u_f, w_f = (jnp.asarray(x[3:], dtype) for x in paper_rule[2:])
    else:
        # Near theta_t (theta_f without skid reversal), |j_x| ~ r (theta_t - theta)
        # |rho_s - kappa cos theta_t| and near theta_f |j_y| ~ r kappa (theta_f -
        # theta) |tan beta|: the shear factors saturate within a few of these
        # e-folding widths (very thin near a locked wheel).
        kappa_cos = jnp.where(driving, rho_s - (1.0 - slip) * cos_f, (rho_s * q - cos_t0) * w)
        rate = r * jnp.maximum(jnp.abs(kappa_cos), kappa * jnp.abs(tan_beta) * k_x / k_y)
        # sin(theta_t) = sin(theta_f) - chord_t, exactly.
        rear_cuts, front_root, has_front_root, has_rear_root, first_is_root = jx_crossings(
            theta_f - c_t,
            theta_r,
            theta_m,
            sin_f - chord_t,
            rho_s * q,
            driving,
            steps=REFERENCE_ROOT_STEPS if grade else 4,  # exact roots for the reference
        )
        # Front cuts as offsets from theta_f (and the rear cuts moved where a
        # reversal's layer reaches past theta_m); LAYER_WIDTHS e-folding widths
        # of the shear layer give its cut.
        layer = LAYER_WIDTHS * k_x / jnp.maximum(rate, 1e-30)
        cuts, ratio, reversal, rear_cuts = front_cuts(
            theta_f,
            theta_r,
            theta_m,
            c_t,
            layer,
            front_root,
            has_front_root,
            has_rear_root,
            rear_cuts,
        )
        # A fourth rear panel splits the worst of the three; the cut logic is
        # materialised once per state (`terrajax._materialize`).
        very_limit = very_crowded_ratio(n_law)
        # A skid reversal near a locked wheel lends the rear row to the zone below
        # theta_t, whose layers get panels of their own (`terrajax._reversal`).
        lend, lend_rear, lend_front, level = near_locked_reversal(
            theta_f,
            theta_r,
            theta_m,
            c_t,
            n_law,
            r * jnp.abs(kappa_cos) / k_x,
            (r * w * (cos_t0 - zone_slope) / k_x, r * w * (zone_slope - cos_f) / k_x),
            r * w * jnp.abs(tan_beta) / k_y,
            ~locked & ~has_rear_root & ~has_front_root,
        )
        split = split_rear_panel(theta_r, rear_cuts, theta_m, first_is_root, very_limit)
        inner = [jnp.where(lend, a, b) for a, b in zip(lend_rear, split)]
        # The lent front offsets too, once per state rather than in the node loops.
        *inner, level, lend = materialized(*inner, level, lend)
        lend_front = materialized(*lend_front)
        # theta_m keeps its gradient (the stress law's equivalent angle moves with it).
        edges = (*inner, jnp.where(lend, jax.lax.stop_gradient(lend_rear[3]), theta_m))

        # Per state: the reversal, graded-front or near-locked rules (`chosen_rules`);
        # a reversal's panel 1 ends c_t short of theta_f where it ends at theta_t.
        ends_at_t = reversal & (cuts[..., 1] == c_t)
        stretch = jnp.where(ends_at_t, cuts[..., 0] / jnp.where(ends_at_t, c_t, 1.0) - 1.0, 0.0)
        u_r, w_r, u_f, w_f, crowded = chosen_rules(
            nodes, dtype, reversal, ratio, stretch, lend, level
        )
        # Panels as arc = theta_f - theta = start - width * S(u), and (rear
        # only) the stress law's offset theta_f - theta_e = (theta - theta_r)
        # (theta_f - theta_m) / (theta_m - theta_r) = eq_start + eq_width S(u).
        # A lent rear panel above theta_m takes the front's law: offset = arc.
        rear = jnp.stack(jnp.broadcast_arrays(theta_r, *edges), axis=-1)
        rear = rear[..., None]
        start_r, width_r = col(theta_f) - rear[..., :-1, :], rear[..., 1:, :] - rear[..., :-1, :]
        ratio_eq = col((theta_f - theta_m) / (theta_m - theta_r))
        eq_start, eq_width = (rear[..., :-1, :] - col(theta_r)) * ratio_eq, width_r * ratio_eq
        above_m = col(lend) & (rear[..., :-1, :] >= col(theta_m))
        eq_start = jnp.where(above_m, start_r, eq_start)
        eq_width = jnp.where(above_m, -width_r, eq_width)
        # The front row's edges as offsets from theta_f, a lent state's chosen per
        # state before they are stacked: a select on the stacked (state, edge)
        # array ran per node, 1.2x `tj.wheel_forces` (session 24, AVX2).
        front = [span, *(cuts[..., i] for i in range(3))]
        front = [jnp.where(lend, jax.lax.stop_gradient(a), b) for a, b in zip(lend_front, front)]
        front = jnp.stack(jnp.broadcast_arrays(*front, jnp.zeros_like(span)), -1)[..., None]
        start_f, width_f = front[..., :-1, :], front[..., :-1, :] - front[..., 1:, :]

    sf, cf, rn = col(sin_f), col(cos_f), col(r)
    log_modulus = col(jnp.log(soil.kc / b + soil.kphi))
    n_exp = col(n_law)
    floor = jnp.finfo(dtype).tiny
    # The shear strength acts on the shearing surface r_s b: rho_s folds into it.
    tan_phi, cohesion = col(rho_s * jnp.tan(soil.phi)), col(rho_s * soil.c)
    drive, q_c, creep = col(driving), col(rho_s * q), col(1.0 - slip)
    rho_c, c_t_c, chord_t_c = col(rho_s), col(c_t), col(chord_t)
    slope_t = col(zone_slope)
    scale_x, locked_c = col(w / k_x), col(locked)
    rb = r * b
    rb_c = col(rb)
    if not normal_only:
        d1, d2 = bulldozing_coefficients(soil.phi)
        scale_y = col(w / k_y)
        shear_y = col(r * jnp.where(driving, 1.0 - slip, 1.0) * tan_beta)
        bull_c, bull_g = col(d1 * soil.c), col(0.5 * d1 * d2 * soil.rho * gravity)
        sign_beta = col(jnp.sign(slip_angle))

    # The per-node exponentials. F_z alone (the sinkage solve's evaluations):
    # the division-free polynomial `fast_exp` (XLA's exp divides): one F_z 391
    # -> 373 ns/state, `wheel_forces` 1645 -> 1570 (session 16, one core). The
    # four-force pass keeps XLA's: XLA:CPU writes an exp's result to memory once
    # for the four sums (`terrajax._laws.shear_factor`), where the cheap
    # polynomial had the stress law recomputed in each, and its inlined copies
    # made the report's compilations 3.5 s longer (cold 34.1 against 30.6 s)
    # for 2 % more speed.
    exp = (lambda v: fast_exp(v, grade)) if normal_only or coarse else jnp.exp

    def stress(sin_d, vers):
        """sigma where theta_f - theta_e has sine `sin_d` and versine `vers`."""
        positive, log_depth = safe_log(rn * (sf * sin_d - cf * vers), floor, grade)
        # exp last: it gives the 0 where the depth is not positive.
        return exp(log_modulus + jnp.where(positive, n_exp * log_depth, NO_STRESS))

    def panel_sums(arc, sin_d, vers, sigma, weight):
        """The integrands of SPEC §5 at one node of every panel, summed over panels."""
        cos_diff = sf * sin_d - cf * vers  # cos(theta) - cos(theta_f)
        chord = sf * vers + cf * sin_d  # sin(theta_f) - sin(theta)
        cos_t, sin_t = cf + cos_diff, sf - chord
        # Janosi-Hanamoto, odd in j: j_x = r (arc - kappa chord), written as
        # w r (q arc - chord) when braking so that the locked wheel is finite.
        braking = jnp.where(
            arc < c_t_c, arc * slope_t - chord, q_c * (arc - c_t_c) - (chord - chord_t_c)
        )
        a_x = rn * jnp.where(drive, rho_c * arc - creep * chord, braking)
        strength = cohesion + sigma * tan_phi
        tau_x = strength * shear_factor(a_x, scale_x, locked_c, exp, shared=not normal_only)
        out = {"normal_force": jnp.sum(weight * (tau_x * sin_t + sigma * cos_t), axis=(-2, -1))}
        if normal_only:
            return out
        out["drawbar_pull"] = jnp.sum(weight * (tau_x * cos_t - sigma * sin_t), axis=(-2, -1))
        out["torque"] = jnp.sum(weight * tau_x, axis=(-2, -1))
        tau_y = strength * shear_factor(shear_y * arc, scale_y, locked_c, exp)
        depth = rn * cos_diff  # geometric depth h(theta)
        bulldozing = depth * (bull_c + bull_g * depth)
        lateral = rb_c * tau_y + sign_beta * bulldozing * (rn - depth * cos_t)
        out["side_force"] = jnp.sum(weight * lateral, axis=(-2, -1))
        return out

    def rows(part, lead):
        """Arrays against (panel, node) as one row of panels x nodes per state."""
        trailing = jnp.broadcast_shapes(*(jnp.shape(x)[-2:] for x in part))
        flat = lead + (1, trailing[0] * trailing[1])
        return [jnp.broadcast_to(x, lead + trailing).reshape(flat) for x in part]

    def leading(part):
        return jnp.broadcast_shapes(*(jnp.shape(x)[:-2] for x in part))

    def node_sums():
        # Every panel's inputs as one row of panels x nodes per state, not (panel,
        # node): XLA:CPU compiles loops over 3 or 7 panels of 8 nodes to scalar code
        # in derivative passes, and vectorises rows of 24, 32 or 56 (session 18: a
        # sweep's gradient ~30 % faster on one core, `wheel_forces` ~10 %, fits not
        # slower; benchmarks/README.md).
        rear_in = (start_r, width_r, u_r, w_r, eq_start, eq_width)
        r_start, r_width, r_u, r_weight, r_eq0, r_eq1 = rows(rear_in, leading(rear_in))
        if not coarse:
            # An inner rear panel much wider than its distance to theta_r (the
            # equivalent offsets scale both alike) is graded towards its start
            # (`crowded_rear_rule`); a test per node on the row's own values is
            # the cheap form (a per-state flag had XLA rebuild the cuts in the
            # node loop, 14-30 % slower; session 19).
            for ratio_limit, rule in zip((CROWDED_RATIO, col(very_limit)), crowded):
                c_u, c_w = rows(rule, leading(rule))
                graded = r_eq1 > ratio_limit * r_eq0
                r_u, r_weight = jnp.where(graded, c_u, r_u), jnp.where(graded, c_w, r_weight)
        front_in = (start_f, width_f, u_f, w_f)
        f_start, f_width, f_u, f_weight = rows(front_in, leading(front_in))
        arc_r = r_start - r_width * r_u
        sin_r, vers_r = sin_versine(arc_r, grade)
        sigma_r = stress(*sin_versine(r_eq0 + r_eq1 * r_u, grade))
        arc_f = f_start - f_width * f_u
        sin_f_, vers_f = sin_versine(arc_f, grade)
        sigma_f = stress(sin_f_, vers_f)
        rear = (arc_r, sin_r, vers_r, sigma_r, r_width * r_weight)
        front = (arc_f, sin_f_, vers_f, sigma_f, f_width * f_weight)
        if concatenate_panels:
            lead = leading(rear + front)
            return panel_sums(
                *(
                    jnp.concatenate(pair, axis=-1)
                    for pair in zip(rows(rear, lead), rows(front, lead))
                )
            )
        sums_r, sums_f = panel_sums(*rear), panel_sums(*front)
        return {k: sums_r[k] + sums_f[k] for k in sums_r}

    shape = jnp.shape(theta_f * start_f[..., 0, 0] * tan_beta * w)
    sums = {
        k: jnp.broadcast_to(v, jnp.broadcast_shapes(shape, jnp.shape(v)))
        for k, v in node_sums().items()
    }
    normal_force = rb * sums["normal_force"]
    if normal_only:
        return {"normal_force": normal_force}
    # Front bulldozing (Hegedus 1960; Bekker 1969): the wheel's front face, width
    # b, pushes soil heaped to h_b = front_bulldozing h; closed form, no nodes.
    h_b = soil.front_bulldozing * sinkage
    front = b * d1 * h_b * (soil.c + 0.5 * d2 * soil.rho * gravity * h_b)
    drawbar_pull = rb * sums["drawbar_pull"] - front
    torque = rho_s * r * rb * sums["torque"]
    side_force = sums["side_force"]

    return {
        "drawbar_pull": drawbar_pull,
        "side_force": side_force,
        "normal_force": normal_force,
        "torque": torque,
        "theta_f": theta_f,
        "theta_r": theta_r,
        "theta_m": theta_m,
    }


#: Traced once per signature: the jaxpr (and JAX's cached transforms of it) is
#: reused by every solve, gradient and caller that evaluates the quadrature.
contact_integrals = jax.jit(
    _contact_integrals, static_argnames=("nodes", "normal_only", "concatenate_panels", "coarse")
)
