"""Wheel forces at the sinkage that carries a load: the solve, then the forces.

`wheel_forces` solves F_z(h) = W for the sinkage (`terrajax._sinkage`) and
integrates the four forces there, both differentiated in one implicit rule
(`terrajax._root_forces`).

At the default level a batch of more than one block (`chunk` states) runs
the solve's fine phase on evaluations of all four forces and moves them to
the root (`terrajax._moved_root`, whose docstring has the rules).

Derivatives: the moved solve is a `custom_jvp` whose rule is the fine solve
(`fine_root`, the forces at its root and their one implicit linearisation,
`terrajax._root_forces`), over blocks. So a program that differentiates
`wheel_forces` holds what it held before the moved solve, and one that does
not holds the moved solve alone; under differentiation the values are the
fine solve's. The reference grade and batches of one block keep the fine
solve, per block (`unchecked_wheel_forces`).

References:
    Ishigami et al. (2006), §2; SPEC.md §5.
"""

from __future__ import annotations

import functools
import math

import jax
from jax.ad_checkpoint import checkpoint_name
import jax.numpy as jnp
import numpy as np

from ._blocks import CHUNK_STATES, SINKAGE_NAME, map_over_blocks
from ._buckets import BUCKET_STATES, run_bucketed
from ._contact import DEFAULT_NODES, REFERENCE_NODES
from ._forces import WheelForces, empty_forces
from ._jit import jit
from ._params import Soil, Wheel, is_concrete
from ._results import RESULTS
from ._root_forces import forces_at_root
from ._sinkage import (
    attach_implicit_derivative,
    coarse_root,
    fine_root,
    residual_tolerance,
    solve_params,
)
from ._moved_root import coarse_block_jit, moved_to_root
from ._validation import (
    as_state_arrays,
    check_domain,
    field_shapes,
    valid_and_safe_load,
    validate_state,
)

__all__ = ["wheel_forces", "unchecked_wheel_forces", "wheel_forces_jit"]


def _result(valid, load, h, status, steps, out, nodes):
    """`WheelForces` of a block: `successful` checked on the residual, NaN where invalid."""
    # The contract of `successful`, checked on the residual at the returned h.
    rtol = residual_tolerance(jnp.result_type(h), nodes)
    meets = jnp.abs(out["normal_force"] - load) <= rtol * load
    status = jnp.where((status == RESULTS.successful) & ~meets, RESULTS.max_steps_reached, status)
    out = {k: jnp.where(valid, v, jnp.nan) for k, v in out.items()}
    status = jnp.where(valid, status, RESULTS.invalid_input).astype(jnp.int32)
    shape = jnp.shape(status)
    return WheelForces(
        sinkage=jnp.where(valid, h, jnp.nan),
        status=status,
        num_steps=jnp.broadcast_to(steps, shape),
        **{k: jnp.broadcast_to(v, shape) for k, v in out.items()},
    )


def _solved_block(args, nodes):
    """A block solved on the fine F_z, the forces at its root, differentiated implicitly."""
    soil, wheel, load, slip, slip_angle, gravity = args
    valid, safe_load = valid_and_safe_load(soil, wheel, load, slip, slip_angle, gravity)
    params = solve_params(soil, wheel, safe_load, slip, slip_angle, gravity)
    y, status, steps = fine_root(
        params, coarse_root(params, jax.lax.stop_gradient(safe_load)), nodes
    )
    h = attach_implicit_derivative(y, soil, wheel, safe_load, slip, slip_angle, gravity, nodes)
    h = checkpoint_name(h, SINKAGE_NAME)
    out, h = forces_at_root(nodes, soil, wheel, safe_load, slip, slip_angle, gravity, h)
    return _result(valid, safe_load, h, status, steps, out, nodes)


def _moved_block(args, nodes):
    """`WheelForces` of a block from the moved solve's results (no derivative)."""
    (soil, wheel, load, slip, slip_angle, gravity), (y, status, steps, out) = args
    valid, safe_load = valid_and_safe_load(soil, wheel, load, slip, slip_angle, gravity)
    return _result(valid, safe_load, jnp.exp(y), status, steps, out, nodes)


#: Traced once per block signature (its jaxpr and JAX's cached transforms of it
#: are shared by every caller: solves, gradients, rover balances).
_solved_block_jit = jax.jit(_solved_block, static_argnums=1)
_moved_block_jit = jax.jit(_moved_block, static_argnums=1)


def _solved(nodes, chunk, args):
    return map_over_blocks(_solved_block_jit, args, (nodes,), chunk)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _moved(nodes, chunk, args):
    """The default level's `WheelForces` (module docstring), differentiated as `_solved`.

    A program that differentiates `wheel_forces` traces the rule alone: the
    fine solve with the forces at its root and their one linearisation, as
    before the moved solve (with both, such programs compiled 20-45 % longer:
    benchmarks/README.md, session 28). Its values there are the fine solve's,
    within ~1e-9 of the load of the moved ones (both within the level's 1e-7).
    """
    coarse = map_over_blocks(coarse_block_jit, args, (nodes,), chunk)
    solved = moved_to_root(args, coarse, nodes, chunk)
    return map_over_blocks(_moved_block_jit, (args, solved), (nodes,), chunk)


@_moved.defjvp
def _moved_jvp(nodes, chunk, primals, tangents):
    return jax.jvp(functools.partial(_solved, nodes, chunk), primals, tangents)


def unchecked_wheel_forces(
    soil,
    wheel,
    load,
    slip,
    slip_angle,
    gravity=9.80665,
    nodes=DEFAULT_NODES,
    *,
    chunk: int = CHUNK_STATES,
):
    """`wheel_forces` without host-side validation (traceable, never raises).

    Batches of more than `chunk` states run the moved solve (module
    docstring), smaller ones the fine solve, within ~1e-9 of the load of
    each other.
    """
    args = (soil, wheel, load, slip, slip_angle, gravity)
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in jax.tree_util.tree_leaves(args)))
    # The reference grade keeps the fine solve, and so do batches of one block:
    # the solvers' small batches (a rover's wheels, a fit's rows, a sweep's
    # vmapped points) would gain little and hold both programs where they
    # also differentiate (module docstring).
    if nodes >= REFERENCE_NODES or math.prod(shape) <= chunk:
        return _solved(nodes, chunk, args)
    return _moved(nodes, chunk, args)


wheel_forces_jit = jit(
    unchecked_wheel_forces, latency_bound=True, static_argnames=("nodes", "chunk")
)


def wheel_forces(
    soil: Soil,
    wheel: Wheel,
    load,
    slip,
    slip_angle,
    gravity=9.80665,
    *,
    nodes: int = DEFAULT_NODES,
    throw: bool = True,
) -> WheelForces:
    """Wheel forces at the sinkage that carries a normal load (SPEC §5).

    Solves F_z(h) = load for the sinkage h, then integrates the stresses.
    Inputs broadcast against each other and against array-valued soil and
    wheel fields; the function works under `jit`, `vmap`, `grad` and
    `jacfwd` (the sinkage is differentiated implicitly).

    Args:
        soil: `Soil` parameters.
        wheel: `Wheel` geometry.
        load: Normal load W, N (> 0).
        slip: Slip ratio s in [-1, 1]; s = -1 is the locked wheel.
        slip_angle: beta, rad, |beta| < pi/2.
        gravity: m/s^2 (bulldozing term only).
        nodes: Gauss-Legendre nodes per panel (8 panels); static.
        throw: when the result is concrete (not traced), raise if any state's
            solve failed. Traced results never raise: read `status`.

    Returns:
        `WheelForces`, with `status` per state (`RESULTS`).

    Raises:
        ValueError: a concrete input is out of its domain (the message names it).
        RuntimeError: `throw` and some state's sinkage solve failed.

    References:
        Ishigami et al. (2006), §2; SPEC.md §5.
    """
    args, shape = as_state_arrays(
        dict(
            load=load,
            slip=slip,
            slip_angle=slip_angle,
            gravity=gravity,
            **field_shapes(soil, wheel),
        )
    )
    load, slip, slip_angle, gravity = (args[k] for k in ("load", "slip", "slip_angle", "gravity"))
    validate_state(soil, wheel, slip, slip_angle, gravity)
    check_domain("load", load, lambda v: v > 0, "> 0 N")
    if 0 in shape:
        return empty_forces(shape, jnp.result_type(load, slip, slip_angle, float))
    # Concrete batches run padded to a few sizes (one compilation each).
    args = (soil, wheel, load, slip, slip_angle, gravity)
    out = run_bucketed(wheel_forces_jit, args, (2, 3, 4), shape, BUCKET_STATES, nodes)
    if throw and is_concrete(out.status):
        status = np.asarray(out.status)
        bad = status != RESULTS.successful
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0]) if status.ndim else ()
            code = RESULTS(int(status[idx]))
            pick = lambda x: np.broadcast_to(np.asarray(x), status.shape)[idx]  # noqa: E731
            raise RuntimeError(
                f"sinkage solve failed ({code.name}) for load={pick(load)!r} N, "
                f"slip={pick(slip)!r}, slip_angle={pick(slip_angle)!r} rad"
                + (f" at index {idx}" if idx else "")
                + f"; {int(bad.sum())} of {status.size} states failed. "
                "Pass throw=False to get the status array instead."
            )
    return out
