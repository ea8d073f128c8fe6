"""Input validation shared by the public kernels: domain checks that name the bad value.

Concrete inputs are checked on the host (`validate_state`, `check_domain`),
raising a ValueError that names the argument, the rule and the first
offending value with its index; traced inputs are checked inside `jit`
(`state_is_valid`, `params_are_valid`) and flagged as `invalid_input`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ._params import Soil, Wheel, check_finite_array, is_concrete

__all__ = [
    "valid_and_safe_load",
    "check_domain",
    "as_state_arrays",
    "validate_state",
    "params_are_valid",
    "state_is_valid",
    "field_shapes",
]


def check_domain(name: str, value, ok, rule: str) -> None:
    arr = check_finite_array(name, value)
    if arr is None:
        return
    bad = ~ok(arr)
    if np.any(bad):
        idx = np.argwhere(bad)[0] if arr.ndim else ()
        where = f" at index {tuple(int(i) for i in idx)}" if arr.ndim else ""
        raise ValueError(f"{name} must be {rule}, got {float(arr[tuple(idx)])!r}{where}")


def as_state_arrays(named: dict) -> tuple:
    """Lists and tuples as arrays, and one broadcast shape that names its culprits.

    Args:
        named: argument name -> value (scalars, arrays, lists; tracers pass).

    Returns:
        (values, shape): the values with lists/tuples made arrays, and their
        broadcast shape.

    Raises:
        ValueError: the shapes do not broadcast; the message names each
            argument with its shape.
    """
    values = {k: (jnp.asarray(v) if isinstance(v, (list, tuple)) else v) for k, v in named.items()}
    try:
        shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in values.values()))
    except ValueError:
        shapes = ", ".join(f"{k} {tuple(jnp.shape(v))}" for k, v in values.items())
        raise ValueError(f"inputs do not broadcast together: {shapes}") from None
    return values, shape


def validate_state(soil: Soil, wheel: Wheel, slip, slip_angle, gravity) -> None:
    """Raise a clear ValueError for concrete out-of-domain inputs."""
    check_domain("slip", slip, lambda v: (v >= -1) & (v <= 1), "in [-1, 1]")
    check_domain(
        "slip_angle", slip_angle, lambda v: np.abs(v) < math.pi / 2, "in (-pi/2, pi/2) rad"
    )
    check_domain("gravity", gravity, lambda v: v > 0, "> 0 m/s^2")
    if is_concrete((soil.kc, soil.kphi, wheel.width)):
        modulus = np.asarray(soil.kc, float) / np.asarray(wheel.width, float) + np.asarray(
            soil.kphi, float
        )
        if np.any(modulus <= 0):
            raise ValueError(
                f"Soil.kc/Wheel.width + Soil.kphi must be > 0 (a positive pressure-sinkage "
                f"modulus), got kc={soil.kc!r}, kphi={soil.kphi!r}, width={wheel.width!r}"
            )


def params_are_valid(soil: Soil, wheel: Wheel):
    """The `Soil` and `Wheel` constructors' domain rules, on traced values.

    Inside `jit` the constructors cannot inspect their fields; the kernels
    check the same rules here and flag a violation as `invalid_input`.
    """
    finite = jnp.array(True)
    for leaf in jax.tree_util.tree_leaves((soil, wheel)):
        finite = finite & jnp.isfinite(leaf)
    return (
        finite
        & (soil.c >= 0)
        & (soil.phi > 0)
        & (soil.phi < math.pi / 2)
        & (soil.n > 0)
        & (soil.kx0 > 0)
        & (soil.ky0 > 0)
        & (soil.kx1 >= 0)
        & (soil.ky1 >= 0)
        & (soil.rho >= 0)
        & (soil.lam >= 0)
        & (soil.lam <= 1)
        & (soil.a0 - jnp.abs(soil.a1) > 0)
        & (soil.a0 + jnp.abs(soil.a1) < 1)
        & (wheel.radius > 0)
        & (wheel.width > 0)
        & (soil.kc / wheel.width + soil.kphi > 0)
        & (soil.n1 >= 0)
        & (soil.skid_transition >= 0)
        & (soil.skid_transition <= 1)
        & (soil.lam_s >= 0)
        & (soil.lam_s <= 1)
        & (soil.n1_skid >= 0)
        & (soil.front_bulldozing >= 0)
        & (wheel.grouser_height >= 0)
        & (wheel.grouser_height < wheel.radius)
        & (wheel.grouser_count >= 0)
    )


def state_is_valid(soil: Soil, wheel: Wheel, slip, slip_angle, gravity):
    """Traced counterpart of `validate_state` and of the parameter checks."""
    return (
        (slip >= -1)
        & (slip <= 1)
        & (jnp.abs(slip_angle) < math.pi / 2)
        & (gravity > 0)
        & jnp.isfinite(gravity)
        & params_are_valid(soil, wheel)
        & jnp.isfinite(slip)
        & jnp.isfinite(slip_angle)
    )


def field_shapes(soil: Soil, wheel: Wheel) -> dict:
    """Array-valued soil and wheel fields, named for broadcast errors."""
    fields = {f"Soil.{k}": v for k, v in soil.as_dict().items()}
    fields.update(
        {
            "Wheel.radius": wheel.radius,
            "Wheel.width": wheel.width,
            "Wheel.grouser_height": wheel.grouser_height,
            "Wheel.grouser_count": wheel.grouser_count,
        }
    )
    return {k: v for k, v in fields.items() if jnp.ndim(v) > 0}


def valid_and_safe_load(soil: Soil, wheel: Wheel, load, slip, slip_angle, gravity):
    """(valid, load): whether each state is in the domain with a finite load > 0,
    and the load with 1 N where it is not (so that the kernel runs finite)."""
    valid = state_is_valid(soil, wheel, slip, slip_angle, gravity) & (load > 0) & jnp.isfinite(load)
    return valid, jnp.where(valid, load, 1.0)
