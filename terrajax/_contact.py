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
So the patch is cut into four panels at theta_m and at the j_x zero
crossings (or at region midpoints where there is none), and each panel is
integrated with Gauss-Legendre after the smoothing change of variables
theta = a + (b - a) S(u), S the quintic smoothstep, whose derivative vanishes
to second order at both ends. That turns the endpoint singularity u^n into
u^(3n+2), so the rule converges fast for every n > 0. The breakpoints are
found without gradient (`stop_gradient`): the integrand is continuous there,
so the integral's derivative with respect to a breakpoint is exactly zero.

References:
    Ishigami et al. (2006), eqs. (1)-(8); Wong & Reece (1967) for the stress
    distribution; Janosi & Hanamoto (1961) for the shear law.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._params import Soil, Wheel, check_finite_array, is_concrete
from ._results import RESULTS

__all__ = ["WheelForces", "forces_at_sinkage", "contact_angles", "DEFAULT_NODES"]

#: Gauss-Legendre nodes per panel (four panels per patch).
DEFAULT_NODES = 24
#: Shear boundary-layer panel width, in e-folding widths of the shear factor.
LAYER_WIDTHS = 25.0


class WheelForces(NamedTuple):
    """Forces on one wheel in its terrain-aligned frame (SPEC §5).

    Attributes:
        drawbar_pull: F_x, N (positive forward).
        side_force: F_y, N (lateral resistance, positive for positive beta).
        normal_force: F_z, N (equals the load after a sinkage solve).
        torque: Resistance torque T_R, N*m.
        sinkage: h, m.
        theta_f: Entry angle, rad.
        theta_r: Exit angle, rad (<= 0).
        theta_m: Angle of maximum normal stress, rad.
        status: int32 `RESULTS` code per state.
        num_steps: Newton iterations of the sinkage solve (0 when given h).
    """

    drawbar_pull: jax.Array
    side_force: jax.Array
    normal_force: jax.Array
    torque: jax.Array
    sinkage: jax.Array
    theta_f: jax.Array
    theta_r: jax.Array
    theta_m: jax.Array
    status: jax.Array
    num_steps: jax.Array


# --------------------------------------------------------------------------
# Quadrature rule on [0, 1] with endpoint smoothing.


def _smoothstep_rule(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes S(u_i) and weights w_i S'(u_i) on [0, 1] (float64 NumPy)."""
    u, w = np.polynomial.legendre.leggauss(nodes)
    u = 0.5 * (u + 1.0)
    w = 0.5 * w
    # Quintic smoothstep: S(u) = 10u^3 - 15u^4 + 6u^5, S' = 30u^2(1-u)^2.
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    return s, w * ds


# --------------------------------------------------------------------------
# Angles (SPEC §3).


def _safe_half_angle(x):
    """acos(1 - x) = 2 asin(sqrt(x/2)) for x in [0, 2], with a finite gradient at x = 0.

    d/dx acos(1 - x) is infinite at x = 0; the double `where` returns the
    value 0 there with zero gradient instead of NaN.
    """
    positive = x > 0
    x_safe = jnp.where(positive, x, 1.0)
    return jnp.where(positive, 2.0 * jnp.arcsin(jnp.sqrt(0.5 * x_safe)), 0.0)


def contact_angles(soil: Soil, wheel: Wheel, sinkage, slip):
    """Entry, exit and maximum-stress angles (SPEC §3).

    Args:
        soil: Soil parameters (uses a0, a1, lam).
        wheel: Wheel geometry (uses radius, m).
        sinkage: h, m, in (0, radius).
        slip: Slip ratio in [-1, 1].

    Returns:
        (theta_f, theta_r, theta_m), rad.
    """
    ratio = sinkage / wheel.radius
    theta_f = _safe_half_angle(ratio)
    # At lam = 0 the true d(theta_r)/d(lam) is infinite (theta_r ~ -sqrt(2 lam h/r));
    # the safe form returns the derivative of the lam = 0 branch, which is 0.
    theta_r = -_safe_half_angle(soil.lam * ratio)
    theta_m = (soil.a0 + soil.a1 * slip) * theta_f
    return theta_f, theta_r, theta_m


# --------------------------------------------------------------------------
# Kinematics (SPEC §2, §4).


def _kinematics(slip):
    """Split the velocity ratio kappa into finite pieces.

    Returns (driving, q, locked, w): for driving (s >= 0) kappa = 1 - s enters
    j directly and w = 1; for braking kappa = 1/(1+s) = w is factored out of
    j = A * w with q = 1 + s, so that the locked wheel (q = 0, kappa = inf)
    is the finite limit sign(A) of the shear factor.
    """
    driving = slip >= 0
    q = jnp.where(driving, 1.0, 1.0 + slip)
    locked = q <= 0
    w = 1.0 / jnp.where(locked, 1.0, q)
    return driving, q, locked, w


def _shear_factor(a, w, k, locked):
    """sign(j) * (1 - exp(-|j|/k)) for j = a * w, smooth at j = 0.

    Written as (j/k) * (1 - exp(-x))/x with x = |j|/k, using a series for
    small x, so the derivative at j = 0 is the true 1/k (the sign/abs form
    gives 0 there, which would zero dF_y/dbeta at beta = 0). For a locked
    wheel (w infinite) the limit sign(a) is returned.
    """
    x = jnp.abs(a) * w / k
    small = x < 1e-3
    x_safe = jnp.where(small, 1.0, x)
    ratio = jnp.where(small, 1.0 - 0.5 * x * (1.0 - x / 3.0 * (1.0 - 0.25 * x)),
                      -jnp.expm1(-x_safe) / x_safe)
    return jnp.where(locked, jnp.sign(a), a * w / k * ratio)


def _jx_crossings(theta_f, theta_r, theta_m, q, driving, layer=None, steps: int = 10):
    """Two extra breakpoints: the zero crossings of j_x when braking.

    With g(theta) = q (theta_f - theta) - (sin theta_f - sin theta) (j_x up to
    a positive factor), g' = cos theta - q vanishes at +-theta*, theta* =
    acos(q). g is monotone on [theta_r, -theta*], [-theta*, theta*] and
    [theta*, theta_f], and positive on the last; so there is at most one root
    in each of the first two, found here by safeguarded Newton. Where a root
    is absent, the midpoint of the rear (first) or front (second) region is
    returned instead, which is harmless; `layer` (rad), when given, moves the
    front one to theta_f - layer if that is closer to theta_f, so that a thin
    shear boundary layer gets a panel of its own.
    """
    theta_f, theta_r, theta_m, q, driving = jnp.broadcast_arrays(
        theta_f, theta_r, theta_m, q, driving)
    sin_f = jnp.sin(theta_f)

    def g(t):
        return q * (theta_f - t) - (sin_f - jnp.sin(t))

    theta_star = jnp.arccos(jnp.clip(q, -1.0, 1.0))

    def bracketed_root(lo, hi):
        # g(lo) < 0 < g(hi) on the interval [-theta*, theta*] (increasing g), or
        # g(lo) > 0 > g(hi) on [theta_r, -theta*] (decreasing g): normalise.
        sign = jnp.where(g(hi) > g(lo), 1.0, -1.0)
        x = 0.5 * (lo + hi)

        def body(_, carry):
            lo, hi, x = carry
            fx = sign * g(x)
            lo = jnp.where(fx < 0, x, lo)
            hi = jnp.where(fx < 0, hi, x)
            dfx = sign * (jnp.cos(x) - q)
            newton = x - fx / jnp.where(dfx > 0, dfx, 1.0)
            inside = (dfx > 0) & (newton >= lo) & (newton <= hi)
            return lo, hi, jnp.where(inside, newton, 0.5 * (lo + hi))

        return jax.lax.fori_loop(0, steps, body, (lo, hi, x))[2]

    braking = ~driving
    # Root in [-theta*, theta*] (exists only if theta_f > theta*).
    lo_a = jnp.maximum(-theta_star, theta_r)
    hi_a = jnp.minimum(theta_star, theta_f)
    has_a = braking & (theta_f > theta_star) & (g(lo_a) < 0)
    root_a = bracketed_root(lo_a, hi_a)
    # Root in [theta_r, -theta*].
    hi_b = -theta_star
    has_b = braking & (theta_r < hi_b) & (g(theta_r) > 0) & (g(hi_b) < 0)
    root_b = bracketed_root(theta_r, hi_b)
    first = jnp.where(has_b, root_b, 0.5 * (theta_r + theta_m))
    front_fill = 0.5 * (theta_m + theta_f)
    if layer is not None:
        # Shear boundary layer at theta_f (thin when braking hard): cut it off.
        front_fill = jnp.maximum(front_fill, theta_f - layer)
    second = jnp.where(has_a, root_a, front_fill)
    return jax.lax.stop_gradient(first), jax.lax.stop_gradient(second)


# --------------------------------------------------------------------------
# Integrals (SPEC §4-§5).


def _bulldozing_coefficients(phi):
    x_c = math.pi / 4.0 - 0.5 * phi
    cot = 1.0 / jnp.tan(x_c)
    d1 = cot + jnp.tan(x_c + phi)
    d2 = cot + cot**2 * jnp.tan(phi)
    return d1, d2


def contact_integrals(soil: Soil, wheel: Wheel, sinkage, slip, slip_angle, gravity,
                      *, nodes: int = DEFAULT_NODES, normal_only: bool = False):
    """The force integrals of SPEC §5 at a sinkage (elementwise, no validation).

    Args:
        soil, wheel: Parameters; fields broadcast with the states.
        sinkage: h, m.
        slip: s in [-1, 1].
        slip_angle: beta, rad.
        gravity: m/s^2.
        nodes: Gauss-Legendre nodes per panel (static).
        normal_only: compute F_z alone (the sinkage solve needs nothing else).

    Returns:
        dict with normal_force, and unless `normal_only` also drawbar_pull,
        side_force, torque, theta_f, theta_r, theta_m.
    """
    r, b = wheel.radius, wheel.width
    theta_f, theta_r, theta_m = contact_angles(soil, wheel, sinkage, slip)
    driving, q, locked, w = _kinematics(slip)
    # |beta| with derivative 0 at beta = 0 (jnp.abs has +1 there): every force
    # but F_y is even in beta, so its derivative at beta = 0 is exactly 0.
    nonzero = slip_angle != 0
    abs_beta = jnp.where(nonzero, jnp.abs(jnp.where(nonzero, slip_angle, 1.0)), 0.0)
    k_x = soil.kx0 + soil.kx1 * abs_beta
    k_y = soil.ky0 + soil.ky1 * abs_beta
    # Near theta_f, |j_x| ~ r (theta_f - theta) |1 - kappa cos theta_f| and
    # |j_y| ~ r kappa (theta_f - theta) |tan beta|: the shear factors saturate
    # within a few of these e-folding widths (very thin near a locked wheel).
    kappa_cos = jnp.where(driving, 1.0 - (1.0 - slip) * jnp.cos(theta_f),
                          (q - jnp.cos(theta_f)) * w)
    rate = r * jnp.maximum(jnp.abs(kappa_cos),
                           jnp.where(driving, 1.0 - slip, w) * jnp.abs(jnp.tan(slip_angle))
                           * k_x / k_y)
    layer = LAYER_WIDTHS * k_x / jnp.maximum(rate, 1e-30)
    first, second = _jx_crossings(theta_f, theta_r, theta_m, q, driving, layer)

    dtype = jnp.result_type(theta_f)
    s_nodes, s_weights = (jnp.asarray(a, dtype) for a in _smoothstep_rule(nodes))
    breaks = jnp.sort(jnp.stack(jnp.broadcast_arrays(theta_r, first, theta_m, second,
                                                     theta_f), axis=-1), axis=-1)
    lo = breaks[..., :-1, None]
    hi = breaks[..., 1:, None]
    width = hi - lo
    theta = lo + width * s_nodes                      # (..., 4, nodes)
    weight = width * s_weights

    def node(x):  # a per-state value against the node axes
        return jnp.asarray(x)[..., None, None]

    tf, tr, tm = node(theta_f), node(theta_r), node(theta_m)
    cos_f, sin_f = jnp.cos(tf), jnp.sin(tf)
    # Angles are handled as offsets from theta_f, computed without cancellation
    # (the last panel ends exactly at theta_f), and the trigonometric
    # differences as cos(tf - d) - cos(tf) = sin(tf) sin(d) - 2 cos(tf) sin^2(d/2):
    # at small sinkage, cos(theta) - cos(theta_f) is tiny and the plain
    # difference loses most digits in float32.
    arc = (tf - hi) + width * (1.0 - s_nodes)          # theta_f - theta >= 0

    def rotated(d):  # cos(tf - d) - cos(tf), sin(tf) - sin(tf - d) for d >= 0
        sin_d = jnp.sin(d)
        half = jnp.sin(0.5 * d)
        versine = 2.0 * half * half                    # 1 - cos d
        return sin_f * sin_d - cos_f * versine, sin_f * versine + cos_f * sin_d

    cos_diff, chord = rotated(arc)
    cos_t, sin_t = cos_f + cos_diff, sin_f - chord

    # Normal stress: the front law, at the equivalent angle in the rear region,
    # theta_f - theta_eq = (theta - theta_r) (theta_f - theta_m)/(theta_m - theta_r).
    rear = theta < tm
    from_exit = (lo - tr) + width * s_nodes            # theta - theta_r >= 0
    arc_eq = jnp.where(rear, from_exit * (tf - tm) / (tm - tr), arc)
    depth_eq = node(r) * rotated(arc_eq)[0]
    positive = depth_eq > 0
    depth_safe = jnp.where(positive, depth_eq, 1.0)
    modulus = node(soil.kc / b + soil.kphi)
    sigma = jnp.where(positive, modulus * jnp.exp(node(soil.n) * jnp.log(depth_safe)), 0.0)

    # Shear stress (Janosi-Hanamoto, odd in j).
    k_x = node(k_x)
    s_n = node(slip)
    a_x = node(r) * jnp.where(node(driving), arc - (1.0 - s_n) * chord, node(q) * arc - chord)
    shear_strength = node(soil.c) + sigma * node(jnp.tan(soil.phi))
    tau_x = shear_strength * _shear_factor(a_x, node(w), k_x, node(locked))

    rb = r * b
    normal_force = rb * jnp.sum(weight * (tau_x * sin_t + sigma * cos_t), axis=(-2, -1))
    if normal_only:
        return {"normal_force": normal_force}

    drawbar_pull = rb * jnp.sum(weight * (tau_x * cos_t - sigma * sin_t), axis=(-2, -1))
    torque = r * rb * jnp.sum(weight * tau_x, axis=(-2, -1))

    k_y = node(k_y)
    a_y = node(r) * jnp.where(node(driving), 1.0 - s_n, 1.0) * arc * node(jnp.tan(slip_angle))
    tau_y = shear_strength * _shear_factor(a_y, node(w), k_y, node(locked))
    d1, d2 = _bulldozing_coefficients(soil.phi)
    depth = node(r) * cos_diff                        # geometric depth h(theta)
    bulldozing = node(d1) * (node(soil.c) * depth
                             + 0.5 * node(d2 * soil.rho * gravity) * depth**2)
    lateral = node(rb) * tau_y + node(jnp.sign(slip_angle)) * bulldozing * (node(r) - depth * cos_t)
    side_force = jnp.sum(weight * lateral, axis=(-2, -1))

    return {"drawbar_pull": drawbar_pull, "side_force": side_force,
            "normal_force": normal_force, "torque": torque,
            "theta_f": theta_f, "theta_r": theta_r, "theta_m": theta_m}


# --------------------------------------------------------------------------
# Validation shared by the public entry points.


def _check_domain(name: str, value, ok, rule: str) -> None:
    arr = check_finite_array(name, value)
    if arr is None:
        return
    bad = ~ok(arr)
    if np.any(bad):
        idx = np.argwhere(bad)[0] if arr.ndim else ()
        where = f" at index {tuple(int(i) for i in idx)}" if arr.ndim else ""
        raise ValueError(f"{name} must be {rule}, got {float(arr[tuple(idx)])!r}{where}")


def validate_state(soil: Soil, wheel: Wheel, slip, slip_angle, gravity) -> None:
    """Raise a clear ValueError for concrete out-of-domain inputs."""
    _check_domain("slip", slip, lambda v: (v >= -1) & (v <= 1), "in [-1, 1]")
    _check_domain("slip_angle", slip_angle, lambda v: np.abs(v) < math.pi / 2,
                  "in (-pi/2, pi/2) rad")
    _check_domain("gravity", gravity, lambda v: v > 0, "> 0 m/s^2")
    if is_concrete((soil.kc, soil.kphi, wheel.width)):
        modulus = np.asarray(soil.kc, float) / np.asarray(wheel.width, float) + np.asarray(
            soil.kphi, float)
        if np.any(modulus <= 0):
            raise ValueError(
                f"Soil.kc/Wheel.width + Soil.kphi must be > 0 (a positive pressure-sinkage "
                f"modulus), got kc={soil.kc!r}, kphi={soil.kphi!r}, width={wheel.width!r}")


def state_is_valid(soil: Soil, wheel: Wheel, slip, slip_angle, gravity):
    """Traced counterpart of `validate_state`: a boolean array."""
    return ((slip >= -1) & (slip <= 1) & (jnp.abs(slip_angle) < math.pi / 2)
            & (gravity > 0) & (soil.kc / wheel.width + soil.kphi > 0)
            & jnp.isfinite(slip) & jnp.isfinite(slip_angle))


def unchecked_forces_at_sinkage(soil, wheel, sinkage, slip, slip_angle, gravity=9.80665,
                                nodes=DEFAULT_NODES):
    """`forces_at_sinkage` without host-side validation (traceable)."""
    valid = (state_is_valid(soil, wheel, slip, slip_angle, gravity)
             & (sinkage > 0) & (sinkage < wheel.radius))
    # Evaluate at a harmless sinkage where invalid, then blank the outputs.
    safe_h = jnp.where(valid, sinkage, 0.1 * wheel.radius)
    out = contact_integrals(soil, wheel, safe_h, slip, slip_angle, gravity, nodes=nodes)
    shape = jnp.shape(out["drawbar_pull"])
    out = {k: jnp.where(valid, v, jnp.nan) for k, v in out.items()}
    status = jnp.where(valid, RESULTS.successful, RESULTS.invalid_input).astype(jnp.int32)
    return WheelForces(sinkage=jnp.broadcast_to(jnp.where(valid, sinkage, jnp.nan), shape),
                       status=jnp.broadcast_to(status, shape),
                       num_steps=jnp.zeros(shape, jnp.int32), **out)


_forces_at_sinkage_jit = jax.jit(unchecked_forces_at_sinkage, static_argnames="nodes")


def forces_at_sinkage(soil: Soil, wheel: Wheel, sinkage, slip, slip_angle,
                      gravity=9.80665, *, nodes: int = DEFAULT_NODES) -> WheelForces:
    """Wheel forces at a prescribed sinkage (SPEC §5).

    Inputs broadcast against each other and against array-valued soil or
    wheel fields. Concrete inputs are validated here; traced inputs cannot
    be, and out-of-domain traced states come back as NaN with
    `status == RESULTS.invalid_input`.

    Args:
        soil: `Soil` parameters.
        wheel: `Wheel` geometry.
        sinkage: h, m, in (0, wheel.radius).
        slip: Slip ratio s in [-1, 1] (driving > 0, braking < 0).
        slip_angle: beta, rad, |beta| < pi/2.
        gravity: m/s^2 (bulldozing term only).
        nodes: Gauss-Legendre nodes per panel (4 panels).

    Returns:
        `WheelForces`.

    Raises:
        ValueError: a concrete input is outside its domain (the message names it).

    References:
        Ishigami et al. (2006), eqs. (3)-(8); SPEC.md §4-§5.
    """
    validate_state(soil, wheel, slip, slip_angle, gravity)
    h = check_finite_array("sinkage", sinkage)
    if h is not None:
        radius = np.asarray(wheel.radius, float) if is_concrete(wheel.radius) else None
        _check_domain("sinkage", h, lambda v: v > 0, "> 0 m")
        if radius is not None and np.any(np.broadcast_arrays(h, radius)[0]
                                         >= np.broadcast_arrays(h, radius)[1]):
            raise ValueError(f"sinkage must be < wheel radius {wheel.radius!r} m, got "
                             f"{np.max(h)!r}")
    return _forces_at_sinkage_jit(soil, wheel, sinkage, slip, slip_angle, gravity, nodes)
