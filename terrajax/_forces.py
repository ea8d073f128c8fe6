"""Wheel forces at a prescribed sinkage: the result type and its public entry point."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._buckets import SMALL_BUCKETS, run_bucketed
from ._contact import DEFAULT_NODES, contact_integrals
from ._jit import jit
from ._params import Soil, Wheel, check_finite_array, is_concrete
from ._results import RESULTS
from ._validation import as_state_arrays, check_domain, field_shapes, state_is_valid, validate_state

__all__ = ["WheelForces", "empty_forces", "forces_at_sinkage", "unchecked_forces_at_sinkage"]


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
        num_steps: Fine-quadrature evaluations of the sinkage solve (usually
            1, after 2-3 of its coarse phase, which are not counted; 0 when
            given h).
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


def empty_forces(shape, dtype) -> WheelForces:
    """The result for a zero-size batch: empty arrays of the broadcast shape."""
    z = jnp.zeros(shape, dtype)
    return WheelForces(
        drawbar_pull=z,
        side_force=z,
        normal_force=z,
        torque=z,
        sinkage=z,
        theta_f=z,
        theta_r=z,
        theta_m=z,
        status=jnp.zeros(shape, jnp.int32),
        num_steps=jnp.zeros(shape, jnp.int32),
    )


def unchecked_forces_at_sinkage(
    soil, wheel, sinkage, slip, slip_angle, gravity=9.80665, nodes=DEFAULT_NODES
):
    """`forces_at_sinkage` without host-side validation (traceable)."""
    valid = (
        state_is_valid(soil, wheel, slip, slip_angle, gravity)
        & (sinkage > 0)
        & (sinkage < wheel.radius)
    )
    # Evaluate at a harmless sinkage where invalid, then blank the outputs.
    safe_h = jnp.where(valid, sinkage, 0.1 * wheel.radius)
    out = contact_integrals(soil, wheel, safe_h, slip, slip_angle, gravity, nodes=nodes)
    shape = jnp.shape(out["drawbar_pull"])
    out = {k: jnp.where(valid, v, jnp.nan) for k, v in out.items()}
    status = jnp.where(valid, RESULTS.successful, RESULTS.invalid_input).astype(jnp.int32)
    return WheelForces(
        sinkage=jnp.broadcast_to(jnp.where(valid, sinkage, jnp.nan), shape),
        status=jnp.broadcast_to(status, shape),
        num_steps=jnp.zeros(shape, jnp.int32),
        **out,
    )


_forces_at_sinkage_jit = jit(unchecked_forces_at_sinkage, static_argnames="nodes")
#: States per padded block of a large batch (`terrajax._buckets.bucket_size`).
BLOCK = SMALL_BUCKETS[-1]


def forces_at_sinkage(
    soil: Soil,
    wheel: Wheel,
    sinkage,
    slip,
    slip_angle,
    gravity=9.80665,
    *,
    nodes: int = DEFAULT_NODES,
) -> WheelForces:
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
        nodes: Gauss-Legendre nodes per panel (8 panels).

    Returns:
        `WheelForces`.

    Raises:
        ValueError: a concrete input is outside its domain (the message names it).

    References:
        Ishigami et al. (2006), eqs. (3)-(8); SPEC.md §4-§5.
    """
    args, shape = as_state_arrays(
        dict(
            sinkage=sinkage,
            slip=slip,
            slip_angle=slip_angle,
            gravity=gravity,
            **field_shapes(soil, wheel),
        )
    )
    sinkage, slip, slip_angle, gravity = (
        args[k] for k in ("sinkage", "slip", "slip_angle", "gravity")
    )
    validate_state(soil, wheel, slip, slip_angle, gravity)
    h = check_finite_array("sinkage", sinkage)
    if h is not None:
        check_domain("sinkage", h, lambda v: v > 0, "> 0 m")
        if is_concrete(wheel.radius):
            h_b, r_b = np.broadcast_arrays(h, np.asarray(wheel.radius, float))
            deep = h_b >= r_b
            if deep.any():
                idx = tuple(int(i) for i in np.argwhere(deep)[0])
                raise ValueError(
                    f"sinkage must be < wheel radius {float(r_b[idx])!r} m, got "
                    f"{float(h_b[idx])!r}" + (f" at index {idx}" if idx else "")
                )
    if 0 in shape:
        return empty_forces(shape, jnp.result_type(sinkage, slip, slip_angle, float))
    # Concrete batches run padded to a few sizes (one compilation each).
    args = (soil, wheel, sinkage, slip, slip_angle, gravity)
    return run_bucketed(_forces_at_sinkage_jit, args, (2, 3, 4), shape, BLOCK, nodes)
