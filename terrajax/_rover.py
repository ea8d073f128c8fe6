"""Rover statics on a slope: the `Rover` pytree, wheel loads, operating point.

The rover is a rigid body on N >= 3 wheels standing on a uniform slope of
angle alpha, heading psi from the uphill direction (SPEC §6). Wheel loads come
in closed form from the three static equations closed by the equal-stiffness
(minimum-norm) assumption; they do not depend on the tangential wheel forces,
which act at ground level and so add no pitch or roll moment.

The steady operating point is the common wheel slip (and, when crossing, the
body slip angle) at which the wheel forces balance the slope-parallel part of
gravity. Climbing straight up (psi = 0, no steering) it is a scalar bracketed
root in the slip; otherwise a damped Newton iteration on (slip, body slip
angle). Both are re-attached with `jax.lax.custom_root`, so derivatives with
respect to the soil, the rover and the slope come from the implicit function
theorem at the solution, not from unrolling iterations.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._contact import DEFAULT_NODES, WheelForces
from ._params import Soil, Wheel, _pytree_dataclass, check_finite_array, is_concrete
from ._results import RESULTS
from ._sinkage import unchecked_wheel_forces as _wheel_forces

__all__ = ["EARTH", "MOON", "MARS", "Rover", "OperatingPoint", "wheel_loads",
           "operating_point", "flat_load_shares", "gravity_from_name"]

#: Standard gravity, m/s^2.
EARTH = 9.80665
#: Lunar surface gravity, m/s^2.
MOON = 1.62
#: Martian surface gravity, m/s^2.
MARS = 3.71

_GRAVITY_NAMES = {"earth": EARTH, "moon": MOON, "mars": MARS}

#: Slip bounds of the operating-point search (the steady slip may be slightly
#: negative on gentle slopes, where the free-rolling wheel already pushes).
SLIP_MIN = -0.5


def gravity_from_name(value) -> float:
    """`"earth" | "moon" | "mars"` or a number (m/s^2) -> gravity in m/s^2."""
    if isinstance(value, str):
        try:
            return _GRAVITY_NAMES[value.lower()]
        except KeyError:
            try:
                return float(value)
            except ValueError:
                raise ValueError(f"unknown gravity {value!r}; use earth, moon, mars or "
                                 "a number in m/s^2") from None
    return float(value)


# --------------------------------------------------------------------------
# The Rover pytree.


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull vertices (Andrew's monotone chain)."""
    pts = sorted(map(tuple, points))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _check_shape(name: str, value, n: int) -> None:
    shape = np.shape(value)
    if shape not in ((), (n,)):
        raise ValueError(f"{name} must be a scalar or have one value per wheel ({n}), "
                         f"got shape {shape}")


@_pytree_dataclass
class Rover:
    """A rigid N-wheel rover (SPEC §6). All fields are pytree leaves.

    Attributes:
        mass: Total mass m, kg (> 0).
        wheel: One `Wheel` shared by all wheels, or a sequence of `Wheel` (one
            per wheel, stacked into a `Wheel` with (N,) fields).
        wheel_positions: (N, 2) contact points (x forward, y left), m, relative
            to the ground projection of the centre of mass; N >= 3. The centre
            of mass must project strictly inside their convex hull.
        cg_height: Centre-of-mass height H above the contact plane, m (>= 0).
        torque_limit: Motor torque limit tau_limit, N*m (> 0), scalar or (N,).
        steering: Steering angles delta_i, rad, (N,), |delta| < pi/2; None (the
            default) means no steering, known statically (so that climbing
            straight up uses the exact scalar solvers even under `grad`).
        gravity: m/s^2 (> 0); `EARTH`, `MOON`, `MARS` are presets.

    Validation runs on concrete values only (traced fields pass through).

    Raises:
        ValueError: fewer than 3 wheels, a bad shape, a non-positive mass,
            torque limit or gravity, a negative height, or a centre of mass
            outside the support polygon (or one that leaves some wheel unloaded
            on flat ground).
    """

    mass: Any
    wheel: Any
    wheel_positions: Any
    cg_height: Any
    torque_limit: Any
    steering: Any = None
    gravity: Any = EARTH

    def __post_init__(self):
        wheel = self.wheel
        if isinstance(wheel, (list, tuple)):
            if not all(isinstance(w, Wheel) for w in wheel):
                raise ValueError("Rover.wheel must be a Wheel or a sequence of Wheel")
            wheel = Wheel(radius=jnp.stack([jnp.asarray(w.radius) for w in wheel]),
                          width=jnp.stack([jnp.asarray(w.width) for w in wheel]))
        elif not isinstance(wheel, Wheel):
            raise ValueError(f"Rover.wheel must be a Wheel, got {type(wheel).__name__}")
        pos = jnp.asarray(self.wheel_positions)
        if pos.ndim != 2 or pos.shape[-1] != 2:
            raise ValueError(f"Rover.wheel_positions must have shape (N, 2), got {pos.shape}")
        n = pos.shape[0]
        if n < 3:
            raise ValueError(f"Rover needs at least 3 wheels, got {n}")
        # None (no steering) is kept: it is static pytree structure, so the
        # straight-climbing solver can be chosen at trace time even under grad.
        steering = None if self.steering is None else jnp.asarray(self.steering)
        object.__setattr__(self, "wheel", wheel)
        object.__setattr__(self, "wheel_positions", pos)
        object.__setattr__(self, "steering", steering)
        for name in ("mass", "cg_height", "torque_limit", "gravity"):
            object.__setattr__(self, name, jnp.asarray(getattr(self, name)))
        self._validate()

    def _validate(self) -> None:
        n = self.num_wheels
        for name, rule, ok in (("mass", "> 0 kg", lambda v: v > 0),
                               ("cg_height", ">= 0 m", lambda v: v >= 0),
                               ("torque_limit", "> 0 N*m", lambda v: v > 0),
                               ("gravity", "> 0 m/s^2", lambda v: v > 0)):
            arr = check_finite_array(f"Rover.{name}", getattr(self, name))
            if arr is not None and np.any(~ok(arr)):
                raise ValueError(f"Rover.{name} must be {rule}, got {arr!r}")
        for name in ("mass", "cg_height", "gravity"):
            if np.shape(getattr(self, name)) != ():
                raise ValueError(f"Rover.{name} must be a scalar")
        _check_shape("Rover.torque_limit", self.torque_limit, n)
        if self.steering is not None:
            _check_shape("Rover.steering", self.steering, n)
        _check_shape("Rover.wheel.radius", self.wheel.radius, n)
        _check_shape("Rover.wheel.width", self.wheel.width, n)
        steer = None if self.steering is None else check_finite_array("Rover.steering", self.steering)
        if steer is not None and np.any(np.abs(steer) >= math.pi / 2):
            raise ValueError(f"Rover.steering must be in (-pi/2, pi/2) rad, got {steer!r}")
        pos = check_finite_array("Rover.wheel_positions", self.wheel_positions)
        if pos is None:
            return
        hull = _convex_hull(pos)
        if len(hull) < 3:
            raise ValueError("Rover.wheel_positions are collinear: no support polygon")
        edges = np.roll(hull, -1, axis=0) - hull
        # Origin strictly left of every counter-clockwise edge <=> strictly inside.
        side = edges[:, 0] * (0.0 - hull[:, 1]) - edges[:, 1] * (0.0 - hull[:, 0])
        if np.any(side <= 1e-12 * np.max(np.abs(pos)) ** 2):
            raise ValueError(
                "the centre of mass (origin of Rover.wheel_positions) is not strictly "
                f"inside the support polygon of the wheels {pos.tolist()} m")
        shares = np.asarray(flat_load_shares(self.wheel_positions))
        if np.any(shares <= 0):
            raise ValueError(
                "with equal-stiffness load sharing some wheel carries no load on flat "
                f"ground (load shares {shares.round(4).tolist()}); move the centre of mass")

    @property
    def steering_angles(self):
        """Steering angles, rad, (N,) (zeros when `steering` is None)."""
        if self.steering is None:
            return jnp.zeros(self.num_wheels, jnp.result_type(self.wheel_positions))
        return jnp.broadcast_to(self.steering, (self.num_wheels,))

    @property
    def num_wheels(self) -> int:
        return int(np.shape(self.wheel_positions)[0])

    def replace(self, **changes) -> "Rover":
        """Returns a copy with the given fields replaced (validated)."""
        return dataclasses.replace(self, **changes)

    def shift_cg(self, dx=0.0, dy=0.0) -> "Rover":
        """The same rover with its centre of mass moved by (dx, dy), m (forward, left).

        Traceable: works with `dx`, `dy` as tracers (no validation then).
        """
        pos = self.wheel_positions - jnp.stack([jnp.asarray(dx), jnp.asarray(dy)]).astype(
            jnp.result_type(self.wheel_positions, dx, dy))
        return _unchecked_replace(self, wheel_positions=pos)

    def __repr__(self) -> str:
        def short(v):
            v = np.asarray(v) if is_concrete(v) else v
            return repr(v.tolist()) if isinstance(v, np.ndarray) else type(v).__name__
        return (f"Rover(mass={short(self.mass)}, wheel={self.wheel!r}, "
                f"wheel_positions={short(self.wheel_positions)}, "
                f"cg_height={short(self.cg_height)}, torque_limit={short(self.torque_limit)}, "
                f"steering={short(self.steering)}, gravity={short(self.gravity)})")


def _unchecked_replace(obj, **changes):
    """`dataclasses.replace` without `__post_init__` (for traced values)."""
    leaves = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    leaves.update(changes)
    new = object.__new__(type(obj))
    for k, v in leaves.items():
        object.__setattr__(new, k, v)
    return new


# --------------------------------------------------------------------------
# Wheel loads (SPEC §6).


def _load_coefficients(positions):
    """Per-wheel coefficients (u, vx, vy): N_i = u_i Fz + vx_i Mx + vy_i My.

    The minimum-norm solution N_i = l0 + l1 x_i + l2 y_i of
    sum N = Fz, sum x N = Mx, sum y N = My, in centred coordinates so that the
    3x3 system splits into 1 + 2x2 (closed form).
    """
    x, y = positions[..., 0], positions[..., 1]
    n = x.shape[-1]
    xm, ym = jnp.mean(x, -1, keepdims=True), jnp.mean(y, -1, keepdims=True)
    dx, dy = x - xm, y - ym
    sxx = jnp.sum(dx * dx, -1, keepdims=True)
    syy = jnp.sum(dy * dy, -1, keepdims=True)
    sxy = jnp.sum(dx * dy, -1, keepdims=True)
    det = sxx * syy - sxy**2  # > 0 unless the wheels are collinear (validated)
    # mu1 = (syy rx - sxy ry)/det, mu2 = (sxx ry - sxy rx)/det, rx = Mx - xm Fz, ry = My - ym Fz.
    ax = (syy * dx - sxy * dy) / det   # coefficient of rx in N_i
    ay = (sxx * dy - sxy * dx) / det   # coefficient of ry in N_i
    u = 1.0 / n - xm * ax - ym * ay
    return u, ax, ay


def flat_load_shares(positions):
    """Fraction of the weight on each wheel on flat ground, (N,)."""
    return _load_coefficients(jnp.asarray(positions))[0]


def wheel_loads(rover: Rover, slope, heading=0.0):
    """Normal load of every wheel on a slope (SPEC §6), N.

    N_i = l0 + l1 x_i + l2 y_i (equal-stiffness suspension, the minimum-norm
    solution) with sum N_i = m g cos(alpha), sum x_i N_i = -H m g sin(alpha) cos(psi),
    sum y_i N_i = -H m g sin(alpha) sin(psi). A load <= 0 means tip-over.

    Args:
        rover: `Rover`.
        slope: alpha, rad (array or scalar).
        heading: psi, rad, from the uphill direction (+pi/2: uphill on the left).

    Returns:
        Array of shape broadcast(slope, heading) + (N,).
    """
    slope, heading = jnp.asarray(slope), jnp.asarray(heading)
    u, ax, ay = _load_coefficients(rover.wheel_positions)
    weight = rover.mass * rover.gravity
    fz = (weight * jnp.cos(slope))[..., None]
    lever = (rover.cg_height * weight * jnp.sin(slope))[..., None]
    mx = -lever * jnp.cos(heading)[..., None]
    my = -lever * jnp.sin(heading)[..., None]
    return u * fz + ax * mx + ay * my


def tipover_slope(rover: Rover, heading=0.0):
    """Smallest slope at which some wheel load reaches zero, rad (closed form).

    N_i(alpha) = W (A_i cos alpha - B_i sin alpha): wheel i unloads at
    atan2(A_i, B_i) when B_i > 0; pi/2 when no wheel ever unloads (H = 0).
    """
    heading = jnp.asarray(heading)
    u, ax, ay = _load_coefficients(rover.wheel_positions)
    b = rover.cg_height * (ax * jnp.cos(heading)[..., None] + ay * jnp.sin(heading)[..., None])
    unloads = b > 0
    # Double where: atan2 at B = 0 is fine, but keep the masked branch harmless.
    angle = jnp.where(unloads, jnp.arctan2(u, jnp.where(unloads, b, 1.0)), 0.5 * math.pi)
    return jnp.min(angle, axis=-1)


# --------------------------------------------------------------------------
# Kinematics and the force balance.


def wheel_kinematics(rover: Rover, slip, slip_angle):
    """Per-wheel slip ratio and slip angle from the body slip and slip angle.

    The body slip s is defined by SPEC §2 with the body speed v as v_x (so
    that straight motion gives s_i = s); the wheels share the angular speed
    omega; wheel i moves at v cos(beta_i) along its own axis with
    beta_i = beta_v - delta_i.

    Returns:
        (wheel_slip, wheel_slip_angle), each (..., N).
    """
    slip = jnp.asarray(slip)[..., None]
    steering = rover.steering_angles
    beta = jnp.asarray(slip_angle)[..., None] - steering
    radius = jnp.broadcast_to(rover.wheel.radius, steering.shape)
    # kappa = v_x / (r omega): body ratio, then per wheel.
    driving = slip >= 0
    kappa_body = jnp.where(driving, 1.0 - slip, 1.0 / jnp.where(driving, 1.0, 1.0 + slip))
    kappa = kappa_body * jnp.cos(beta) * jnp.mean(radius) / radius
    rolls_slow = kappa <= 1.0
    wheel_slip = jnp.where(rolls_slow, 1.0 - kappa,
                           1.0 / jnp.where(rolls_slow, 1.0, kappa) - 1.0)
    return jnp.clip(wheel_slip, -1.0, 1.0), beta


def _rover_forces(soil, rover, loads, slip, slip_angle, nodes):
    """Wheel forces of every wheel at body (slip, slip_angle) and given loads."""
    wslip, wbeta = wheel_kinematics(rover, slip, slip_angle)
    # Keep the kernel in its domain where a wheel is unloaded (tip-over cells,
    # masked by the caller): the double-where keeps NaN out of the gradients.
    floor = 1e-6 * rover.mass * rover.gravity
    safe = jnp.where(loads > floor, loads, floor)
    # Broadcast explicitly: the kernel wants states of one shape.
    safe, wslip, wbeta = jnp.broadcast_arrays(safe, wslip, wbeta)
    return _wheel_forces(soil, rover.wheel, safe, wslip, wbeta, rover.gravity, nodes)


def _traction(rover, forces, slip_angle):
    """Sum over wheels of R(delta_i) (F_x, -F_y), body frame, N: (..., 2)."""
    c, s = jnp.cos(rover.steering_angles), jnp.sin(rover.steering_angles)
    fx, fy = forces.drawbar_pull, -forces.side_force
    return jnp.stack([jnp.sum(c * fx - s * fy, -1), jnp.sum(s * fx + c * fy, -1)], -1)


def balance_residual(soil, rover, slope, heading, slip, slip_angle, nodes=DEFAULT_NODES):
    """Force balance in the slope plane divided by the weight, (..., 2), no unit.

    sum_i R(delta_i) (F_x,i, -F_y,i) / (m g) - sin(alpha) (cos psi, sin psi).
    """
    loads = wheel_loads(rover, slope, heading)
    forces = _rover_forces(soil, rover, loads, slip, slip_angle, nodes)
    weight = rover.mass * rover.gravity
    need = jnp.sin(slope)[..., None] * jnp.stack(
        jnp.broadcast_arrays(jnp.cos(heading), jnp.sin(heading)), -1)
    return _traction(rover, forces, slip_angle) / weight[..., None] - need


# --------------------------------------------------------------------------
# Scalar bracketed root (Illinois false position) with implicit derivative.


def bracketed_root(f, lo, hi, *, tol, max_steps: int = 60):
    """Root of a scalar f on [lo, hi] with f(lo) < 0 < f(hi) (elementwise).

    Illinois false position with a bisection safeguard. The first two passes
    of the loop evaluate the end points, so f is traced once (one call site:
    the wheel-force kernel is slow to compile). Not differentiated: callers
    re-attach the derivative with `jax.lax.custom_root`.

    Returns:
        (x, bracketed): x is the root; where [lo, hi] holds no sign change
        (bracketed False) x is the end point with the smaller |f|.
    """
    shape = jnp.broadcast_shapes(jnp.shape(lo), jnp.shape(hi))
    lo, hi = jnp.broadcast_to(lo, shape), jnp.broadcast_to(hi, shape)
    dtype = lo.dtype

    def step(carry):
        a, b, fa, fb, k, done, side = carry
        x_fp = b - fb * (b - a) / jnp.where(fb != fa, fb - fa, 1.0)
        inside = (x_fp > jnp.minimum(a, b)) & (x_fp < jnp.maximum(a, b)) & (fb != fa)
        # Bisect every fourth step: guards against slow one-sided convergence.
        x = jnp.where(inside & (k % 4 != 1), x_fp, 0.5 * (a + b))
        x = jnp.where(k == 0, lo, jnp.where(k == 1, hi, x))
        fx = f(x)
        neg = fx < 0
        # Illinois: halve the retained end's value when the same end moves twice.
        a_new = jnp.where(neg, x, a)
        b_new = jnp.where(neg, b, x)
        fa_new = jnp.where(neg, fx, jnp.where(side == 1, 0.5 * fa, fa))
        fb_new = jnp.where(neg, jnp.where(side == -1, 0.5 * fb, fb), fx)
        side_new = jnp.where(neg, -1, 1)
        # The first two passes only record f(lo), f(hi).
        a_new = jnp.where(k == 0, lo, jnp.where(k == 1, a, a_new))
        b_new = jnp.where(k == 0, hi, jnp.where(k == 1, hi, b_new))
        fa_new = jnp.where(k == 0, fx, jnp.where(k == 1, fa, fa_new))
        fb_new = jnp.where(k == 0, fx, jnp.where(k == 1, fx, fb_new))
        side_new = jnp.where(k <= 1, 0, side_new)
        # Not bracketed after both end points: stop (the caller reads it).
        unbracketed = (k == 1) & ~((fa_new <= 0) & (fb_new >= 0))
        converged = (k >= 2) & ((jnp.abs(b_new - a_new) <= tol * (1.0 + jnp.abs(b_new)))
                                | (fx == 0))
        keep = done
        out = (jnp.where(keep, a, a_new), jnp.where(keep, b, b_new),
               jnp.where(keep, fa, fa_new), jnp.where(keep, fb, fb_new), k + 1,
               done | converged | unbracketed, jnp.where(keep, side, side_new))
        return out

    def cond(carry):
        return jnp.any(~carry[5]) & (carry[4] < max_steps)

    zeros = jnp.zeros(shape, dtype)
    init = (lo, hi, zeros, zeros, 0, jnp.zeros(shape, bool), jnp.zeros(shape, jnp.int32))
    a, b, fa, fb, _, _, _ = jax.lax.while_loop(cond, step, init)
    bracketed = (fa <= 0) & (fb >= 0)
    # Final false-position estimate inside the tight bracket.
    x = jnp.where(fb != fa, b - fb * (b - a) / jnp.where(fb != fa, fb - fa, 1.0), b)
    x = jnp.clip(x, jnp.minimum(a, b), jnp.maximum(a, b))
    endpoint = jnp.where(jnp.abs(fa) < jnp.abs(fb), lo, hi)
    return jnp.where(bracketed, x, endpoint), bracketed


def scalar_tangent_solve(g, rhs):
    """Tangent solve of a scalar custom_root, safe where dg/dx = 0 (masked roots)."""
    d = g(jnp.ones_like(rhs))
    ok = d != 0
    return jnp.where(ok, rhs / jnp.where(ok, d, 1.0), 0.0)


def implicit_scalar_root(make_f, params, guess):
    """Re-attach d(root)/d(params) at `guess` (a root of make_f(params))."""
    return jax.lax.custom_root(make_f(params), guess, lambda f, x0: x0,
                               scalar_tangent_solve)


def _tol(dtype) -> float:
    return 1e-12 if dtype == jnp.float64 else 2e-6


# --------------------------------------------------------------------------
# Operating point.


class OperatingPoint(NamedTuple):
    """Steady motion of a rover on a slope.

    Attributes:
        slip: Body slip ratio s (common wheel command), -.
        slip_angle: Body slip angle beta_v, rad.
        wheel_slip: Per-wheel slip ratio, (..., N).
        wheel_slip_angle: Per-wheel slip angle beta_v - delta_i, rad, (..., N).
        loads: Normal loads N_i, N, (..., N).
        forces: `WheelForces` of every wheel, (..., N) fields.
        torque_ratio: max_i T_R,i / tau_limit,i, - (>= 1: mobility limit reached).
        residual: Force balance / weight at the solution, (..., 2).
        status: `RESULTS` code: successful, no_steady_state (no slip <= s_max
            balances gravity), tipover (some N_i <= 0), max_steps_reached.
    """

    slip: jax.Array
    slip_angle: jax.Array
    wheel_slip: jax.Array
    wheel_slip_angle: jax.Array
    loads: jax.Array
    forces: WheelForces
    torque_ratio: jax.Array
    residual: jax.Array
    status: jax.Array

    @property
    def torques(self):
        """Resistance torque of every wheel, N*m."""
        return self.forces.torque

    @property
    def sinkages(self):
        """Sinkage of every wheel, m."""
        return self.forces.sinkage

    @property
    def stalled(self):
        """True where some motor's torque limit is reached (mobility limit)."""
        return self.torque_ratio >= 1.0


def _straight_slip(soil, rover, slope, s_max, nodes):
    """Climbing straight up: the slip with sum F_x(s, N_i) = m g sin(alpha).

    Returns (slip, found); found is False when even s_max is not enough.
    """
    dtype = jnp.result_type(slope, rover.mass, soil.c)

    def make_f(params):
        soil_, rover_, slope_ = params

        def f(s):
            loads = wheel_loads(rover_, slope_, 0.0)
            forces = _rover_forces(soil_, rover_, loads, s, 0.0, nodes)
            return (jnp.sum(forces.drawbar_pull, -1) / (rover_.mass * rover_.gravity)
                    - jnp.sin(slope_))
        return f

    params = (soil, rover, slope)
    f0 = make_f(jax.lax.stop_gradient(params))
    lo = jnp.full(jnp.shape(slope), SLIP_MIN, dtype)
    hi = jnp.broadcast_to(jnp.asarray(s_max, dtype), jnp.shape(slope))
    s, found = bracketed_root(f0, lo, hi, tol=_tol(dtype))
    s = jax.lax.stop_gradient(s)
    # Double where: the implicit derivative only where a root was found.
    s_safe = jnp.where(found, s, 0.5 * (lo + hi))
    s_imp = implicit_scalar_root(make_f, params, s_safe)
    return jnp.where(found, s_imp, s), found


#: Largest body slip angle of a steady state, rad (30 deg, the range of the
#: paper's side-force data); beyond it the rover is skidding down the slope.
BETA_MAX = math.radians(30.0)


def _newton_balance(soil, rover, slope, heading, s_max, nodes, guess=None,
                    max_steps: int = 30, active=None):
    """Damped Newton on (slip, body slip angle) for the 2-vector force balance.

    The side force jumps at beta = 0 (the bulldozing term is sign(beta) R_b),
    so a small lateral demand is met at beta = 0 exactly, like static
    friction: the iterate snaps to beta = 0 when it would cross zero, and a
    lateral residual within the bulldozing band sum R_b(0+) counts as balanced.
    """
    dtype = jnp.result_type(slope, heading, rover.mass, soil.c)
    tol = 1e-10 if dtype == jnp.float64 else 1e-5

    def make_f(params):
        soil_, rover_, slope_, heading_ = params

        def f(x):
            return balance_residual(soil_, rover_, slope_, heading_, x[..., 0], x[..., 1],
                                    nodes)
        return f

    params = (soil, rover, slope, heading)
    f0 = make_f(jax.lax.stop_gradient(params))
    shape = jnp.broadcast_shapes(jnp.shape(slope), jnp.shape(heading))
    if guess is None:
        guess = jnp.stack([jnp.full(shape, 0.1, dtype), jnp.zeros(shape, dtype)], -1)
    guess = jax.lax.stop_gradient(jnp.broadcast_to(guess, shape + (2,))).astype(dtype)
    active = jnp.ones(shape, bool) if active is None else active
    s_hi = jnp.asarray(1.0, dtype)
    beta_hi = 1.3  # rad; iterate bound (the steady-state bound is BETA_MAX)
    eye = jnp.eye(2, dtype=dtype)
    # Bulldozing band: lateral force at beta = 0+ minus that at 0 (= 0).
    probe = jnp.stack([guess[..., 0], jnp.full(shape, 1e-7, dtype)], -1)
    need_y = -jnp.sin(slope) * jnp.sin(heading)
    band = jnp.abs(f0(probe)[..., 1] - need_y) * 0.999

    def jac(x):
        # Both Jacobian columns from one traced jvp (vmapped over tangents).
        def column(t):
            return jax.jvp(f0, (x,), (jnp.broadcast_to(t, x.shape),))
        r, cols = jax.vmap(column, out_axes=(None, 0))(eye)
        return r, cols[0], cols[1]

    def balanced(x, r):
        at_zero = x[..., 1] == 0
        return (jnp.abs(r[..., 0]) < tol) & ((jnp.abs(r[..., 1]) < tol)
                                              | (at_zero & (jnp.abs(r[..., 1]) <= band)))

    def step(carry):
        x, k, done, stuck = carry
        r, jx, jy = jac(x)
        a, c = jx[..., 0], jx[..., 1]   # d r / d s
        b, d = jy[..., 0], jy[..., 1]   # d r / d beta
        det = a * d - b * c
        ok = jnp.abs(det) > 1e-14
        det_safe = jnp.where(ok, det, 1.0)
        ds = -(d * r[..., 0] - b * r[..., 1]) / det_safe
        db = -(-c * r[..., 0] + a * r[..., 1]) / det_safe
        # At beta = 0 within the band only the slip equation is live.
        in_band = (x[..., 1] == 0) & (jnp.abs(r[..., 1]) <= band)
        ds = jnp.where(in_band, -r[..., 0] / jnp.where(a != 0, a, 1.0), ds)
        db = jnp.where(in_band, 0.0, db)
        ds = jnp.where(ok | in_band, ds, 0.05)
        db = jnp.where(ok | in_band, db, 0.0)
        # Damp: at most 0.15 in slip and 0.15 rad in angle per step.
        scale = jnp.minimum(1.0, jnp.minimum(0.15 / (jnp.abs(ds) + 1e-30),
                                             0.15 / (jnp.abs(db) + 1e-30)))
        s_new = jnp.clip(x[..., 0] + scale * ds, SLIP_MIN, s_hi)
        b_new = x[..., 1] + scale * db
        # The side force jumps at beta = 0: never step across it; halve towards
        # it instead, and snap to 0 when close (then the band test applies).
        b_new = jnp.where(b_new * x[..., 1] < 0, 0.5 * x[..., 1], b_new)
        b_new = jnp.where(jnp.abs(b_new) < 1e-9, 0.0, b_new)
        b_new = jnp.clip(b_new, -beta_hi, beta_hi)
        converged = balanced(x, r)
        pinned = (x[..., 0] >= s_hi) & (ds > 0)
        stuck_new = jnp.where(pinned, stuck + 1, 0)
        done_new = done | converged | (stuck_new >= 3)
        x_new = jnp.where((done | converged)[..., None], x, jnp.stack([s_new, b_new], -1))
        return x_new, k + 1, done_new, stuck_new

    def cond(carry):
        return jnp.any(~carry[2]) & (carry[1] < max_steps)

    init = (guess, 0, ~active, jnp.zeros(shape, jnp.int32))
    x, _, _, _ = jax.lax.while_loop(cond, step, init)
    r = f0(x)
    converged = balanced(x, jnp.where(jnp.abs(r) < 10 * tol, 0.0, r)) | (
        jnp.max(jnp.abs(r), -1) < 10 * tol)
    within = (x[..., 0] <= s_max * (1 + 1e-12)) & (jnp.abs(x[..., 1]) <= BETA_MAX)
    x_safe = jnp.where(converged[..., None], x, guess)

    def tangent_solve(g, rhs):
        # 2x2 Jacobian of the residual, column by column.
        c0, c1 = g(jnp.broadcast_to(eye[0], rhs.shape)), g(jnp.broadcast_to(eye[1], rhs.shape))
        det = c0[..., 0] * c1[..., 1] - c1[..., 0] * c0[..., 1]
        ok = jnp.abs(det) > 1e-300
        det = jnp.where(ok, det, 1.0)
        y0 = (c1[..., 1] * rhs[..., 0] - c1[..., 0] * rhs[..., 1]) / det
        y1 = (-c0[..., 1] * rhs[..., 0] + c0[..., 0] * rhs[..., 1]) / det
        return jnp.where(ok[..., None], jnp.stack([y0, y1], -1), 0.0)

    x_imp = jax.lax.custom_root(make_f(params), jax.lax.stop_gradient(x_safe),
                                lambda f, x0: x0, tangent_solve)
    x_out = jnp.where(converged[..., None], x_imp, x)
    return x_out[..., 0], x_out[..., 1], converged, within


def _is_straight(rover, heading) -> bool:
    """Straight climbing (psi = 0, no steering) known at trace time?"""
    if not is_concrete(heading) or np.any(np.asarray(heading) != 0):
        return False
    if rover.steering is None:
        return True
    return is_concrete(rover.steering) and bool(np.all(np.asarray(rover.steering) == 0))


def _operating_point(soil, rover, slope, heading, s_max, nodes, straight, guess=None):
    slope = jnp.asarray(slope)
    heading = jnp.asarray(heading)
    loads = wheel_loads(rover, slope, heading)
    tipped = jnp.min(loads, -1) <= 0
    if straight:
        slip, found = _straight_slip(soil, rover, slope, s_max, nodes)
        slip_angle = jnp.zeros_like(slip)
        converged, within = found, found
    else:
        slip, slip_angle, converged, within = _newton_balance(
            soil, rover, slope, heading, s_max, nodes, guess)
    forces = _rover_forces(soil, rover, loads, slip, slip_angle, nodes)
    wslip, wbeta = wheel_kinematics(rover, slip, slip_angle)
    ratio = jnp.max(forces.torque / rover.torque_limit, -1)
    weight = rover.mass * rover.gravity
    need = jnp.sin(slope)[..., None] * jnp.stack(
        jnp.broadcast_arrays(jnp.cos(heading), jnp.sin(heading)), -1)
    residual = _traction(rover, forces, slip_angle) / weight - need
    kernel_ok = jnp.all(forces.status == RESULTS.successful, -1)
    status = jnp.where(tipped, RESULTS.tipover,
                       jnp.where(~(converged & within), RESULTS.no_steady_state,
                                 jnp.where(kernel_ok, RESULTS.successful,
                                           RESULTS.max_steps_reached)))
    return OperatingPoint(slip=slip, slip_angle=slip_angle, wheel_slip=wslip,
                          wheel_slip_angle=wbeta, loads=loads, forces=forces,
                          torque_ratio=ratio, residual=residual,
                          status=status.astype(jnp.int32))


_operating_point_jit = jax.jit(_operating_point, static_argnames=("nodes", "straight"))


def operating_point(soil: Soil, rover: Rover, slope, heading=0.0, *, s_max=1.0,
                    nodes: int = DEFAULT_NODES) -> OperatingPoint:
    """Steady operating point of a rover on a slope (SPEC §6).

    Finds the common slip s (and, unless climbing straight up with no
    steering, the body slip angle beta_v) at which
    sum_i R(delta_i) (F_x,i, -F_y,i) = m g sin(alpha) (cos psi, sin psi).
    Climbing straight up (heading exactly 0 and zero steering, known at trace
    time) this is a bracketed scalar root on s in [-0.5, s_max]; otherwise a
    damped Newton iteration from (s, beta_v) = (0.1, 0), which follows the
    low-slip solution. Simplification: the yaw moment is assumed to be held
    by the steering controller and is not balanced. Derivatives come from the
    implicit function theorem (`jax.lax.custom_root`).

    Args:
        soil: `Soil`.
        rover: `Rover`.
        slope: alpha, rad (scalar or array).
        heading: psi, rad, from the uphill direction (+pi/2: uphill on the left).
        s_max: Largest admissible slip (default 1.0).
        nodes: Quadrature nodes per panel (static).

    Returns:
        `OperatingPoint`; its `status` is successful, no_steady_state or
        tipover (`RESULTS`), and `stalled` flags the mobility limit.

    References:
        Ishigami et al. (2006), §4; SPEC.md §6.
    """
    check_finite_array("slope", slope)
    check_finite_array("heading", heading)
    return _operating_point_jit(soil, rover, slope, heading, s_max, nodes,
                                _is_straight(rover, heading))
