"""Rover statics on a slope: the `Rover` pytree, wheel loads, tip-over angle.

The rover is a rigid body on N >= 3 wheels standing on a uniform slope of
angle alpha, heading psi from the uphill direction (SPEC §6). Wheel loads come
in closed form from the three static equations closed by the equal-stiffness
(minimum-norm) assumption; they do not depend on the tangential wheel forces,
which act at ground level and so add no pitch or roll moment.

The force balance is in `_force_balance`, the steady operating point in
`_operating_point`.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._gravity import EARTH
from ._jit import jit
from ._params import Wheel, _pytree_dataclass, check_finite_array, is_concrete

__all__ = [
    "SLIP_MIN",
    "Rover",
    "flat_load_shares",
    "tipover_slope",
    "wheel_loads",
]

#: Slip bounds of the operating-point search (the steady slip may be slightly
#: negative on gentle slopes, where the free-rolling wheel already pushes).
SLIP_MIN = -0.5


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
        raise ValueError(
            f"{name} must be a scalar or have one value per wheel ({n}), got shape {shape}"
        )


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
            wheel = Wheel(
                **{
                    f: jnp.stack([jnp.asarray(getattr(w, f)) for w in wheel])
                    for f in ("radius", "width", "grouser_height", "grouser_count")
                }
            )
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
        for name, rule, ok in (
            ("mass", "> 0 kg", lambda v: v > 0),
            ("cg_height", ">= 0 m", lambda v: v >= 0),
            ("torque_limit", "> 0 N*m", lambda v: v > 0),
            ("gravity", "> 0 m/s^2", lambda v: v > 0),
        ):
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
        steer = (
            None if self.steering is None else check_finite_array("Rover.steering", self.steering)
        )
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
                f"inside the support polygon of the wheels {pos.tolist()} m"
            )
        shares = np.asarray(flat_load_shares(self.wheel_positions))
        if np.any(shares <= 0):
            raise ValueError(
                "with equal-stiffness load sharing some wheel carries no load on flat "
                f"ground (load shares {shares.round(4).tolist()}); move the centre of mass"
            )

    @property
    def steering_angles(self):
        """Steering angles, rad, (N,) (zeros when `steering` is None)."""
        if self.steering is None:
            return jnp.zeros(self.num_wheels, jnp.result_type(self.wheel_positions))
        return jnp.broadcast_to(self.steering, (self.num_wheels,))

    @property
    def num_wheels(self) -> int:
        return int(np.shape(self.wheel_positions)[0])

    def replace(self, **changes) -> Rover:
        """Returns a copy with the given fields replaced (validated)."""
        return dataclasses.replace(self, **changes)

    def shift_cg(self, dx=0.0, dy=0.0) -> Rover:
        """The same rover with its centre of mass moved by (dx, dy), m (forward, left).

        Traceable: works with `dx`, `dy` as tracers (no validation then).
        """
        pos = self.wheel_positions - jnp.stack([jnp.asarray(dx), jnp.asarray(dy)]).astype(
            jnp.result_type(self.wheel_positions, dx, dy)
        )
        return _unchecked_replace(self, wheel_positions=pos)

    def __repr__(self) -> str:
        def short(v):
            v = np.asarray(v) if is_concrete(v) else v
            return repr(v.tolist()) if isinstance(v, np.ndarray) else type(v).__name__

        return (
            f"Rover(mass={short(self.mass)}, wheel={self.wheel!r}, "
            f"wheel_positions={short(self.wheel_positions)}, "
            f"cg_height={short(self.cg_height)}, torque_limit={short(self.torque_limit)}, "
            f"steering={short(self.steering)}, gravity={short(self.gravity)})"
        )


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
    ax = (syy * dx - sxy * dy) / det  # coefficient of rx in N_i
    ay = (sxx * dy - sxy * dx) / det  # coefficient of ry in N_i
    u = 1.0 / n - xm * ax - ym * ay
    return u, ax, ay


def flat_load_shares(positions):
    """Fraction of the weight on each wheel on flat ground, (N,)."""
    return _load_coefficients(jnp.asarray(positions))[0]


@jit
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


@jit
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
