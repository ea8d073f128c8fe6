"""Shape buckets: concrete batches of any size share a few compilations.

XLA compiles a function once per input shape, and compiling the wheel
kernel costs seconds, far more than evaluating it on a few thousand states.
The public entry points (`wheel_forces`, `forces_at_sinkage`) therefore
run a concrete batch as a flat vector padded to one of a few sizes
(`bucket_size`), then slice the padding off: calls with 1, 7 or 200 states
all use the compilation of 256 states. The padding repeats the batch's last
state, which the caller's inputs put in the domain; its results are
dropped before anyone sees them, so a padding state never changes a status
or raises. Traced inputs (under the caller's `jit`, `grad` or `vmap`) are
passed through unchanged: the caller's compilation fixes the shape anyway.

Large concrete batches run in equal parts, one per thread
(`terrajax._threads`): one call scaled 1.41x from one core to two, parts on
two threads 1.92x.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ._jit import is_top_level
from ._params import is_concrete
from ._threads import PARALLEL_MIN_PART_STATES, batch_threads, in_threads

__all__ = ["BUCKET_STATES", "SMALL_BUCKETS", "bucket_size", "run_bucketed"]

#: The step of large batches' padded sizes and of their parts, in states: a
#: whole number of the kernel's blocks (`CHUNK_STATES`), fixed apart from them
#: so that a smaller block does not multiply the compiled shapes (at blocks
#: of 1024, sizes 1-40 000 on 2 threads compiled 21 shapes instead of 7).
BUCKET_STATES = 4096
#: Padded sizes of batches up to one bucket step (below `BUCKET_STATES`);
#: evaluating 256 states costs milliseconds, compiling once more seconds.
SMALL_BUCKETS = (256, 2048)
#: Above one step, the step count is rounded up to a power of two up to
#: this many steps (at most twice the work), then to a whole step (at most
#: 1/8 more): large batches are dominated by evaluation, not compilation.
_POWER_OF_TWO_BLOCKS = 8


def bucket_size(size: int, block: int = SMALL_BUCKETS[-1]) -> int:
    """The padded length of a flat batch of `size` states (>= size).

    Args:
        size: Number of states (>= 1).
        block: The step of large sizes, states (`BUCKET_STATES` for the
            wheel kernels: a multiple of their blocks).

    Returns:
        The smallest of `SMALL_BUCKETS` (capped at `block`) that holds
        `size`; above `block`, a multiple of `block`.
    """
    for b in SMALL_BUCKETS:
        if b <= block and size <= b:
            return b
    if size <= block:
        return block
    blocks = -(-size // block)
    if blocks <= _POWER_OF_TWO_BLOCKS:
        blocks = 1 << (blocks - 1).bit_length()
    return blocks * block


def _parts(blocks: int, block: int) -> int:
    """Parts a padded batch of `blocks` steps of `block` states runs in
    (`terrajax._threads`): at most one per thread and at least
    `PARALLEL_MIN_PART_STATES` states each; of those, the count with the fewest
    steps per part, then the least padding to equal parts (on 2 threads an odd
    count gains one step)."""
    most = min(batch_threads(), blocks * block // PARALLEL_MIN_PART_STATES)
    if most < 2:
        return 1
    # The fewest blocks per part (the wall time) first, then the least padding.
    return min(range(most, 1, -1), key=lambda p: (-(-blocks // p), -(-blocks // p) * p - blocks))


def _run_in_parts(fn, padded, statics, bucket, parts):
    """fn on `parts` equal slices of the flat padded batch, `parts` threads at once."""
    n = bucket // parts

    def part(i):
        args = jax.tree_util.tree_map(lambda x: x[i * n : (i + 1) * n] if np.ndim(x) else x, padded)
        return fn(*args, *statics)

    return list(in_threads(part, range(parts), parts))


def _join(outs, size, shape):
    """The parts' outputs joined, the padding removed, in `shape` (one copy)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:size].reshape(shape), *outs)


_join_jit = jax.jit(_join, static_argnums=(1, 2))


def _flat_padded(x, shape, size, bucket, dtype):
    """x broadcast to `shape`, flattened and padded with its last state (NumPy)."""
    if not hasattr(x, "dtype") or getattr(x, "weak_type", False):
        x = np.asarray(x, dtype)  # a Python number takes the batch's dtype, as jnp promotes it
    flat = np.broadcast_to(np.asarray(x), shape).reshape(size)
    if bucket > size:
        flat = np.concatenate([flat, np.broadcast_to(flat[-1], (bucket - size,))])
    return flat


def _unpad(out, size, shape):
    return jax.tree_util.tree_map(
        lambda x: x[:size].reshape(shape) if jnp.ndim(x) else jnp.broadcast_to(x, shape), out
    )


_unpad_jit = jax.jit(_unpad, static_argnums=(1, 2))


def run_bucketed(
    fn, args: tuple, states: tuple[int, ...], shape, block: int, *statics, params=(0, 1)
):
    """fn(*args, *statics) on the states of `shape`, run as one padded flat batch.

    Args:
        fn: The compiled kernel; its outputs are per-state arrays of the
            broadcast shape (a pytree).
        args: Its array arguments (pytrees: soil, wheel, states, gravity).
        states: Indices in `args` of the state arguments, which are always
            made flat arrays (so scalar and array calls share one bucket);
            the other arguments' array leaves are padded, their scalars kept.
        shape: The broadcast state shape of all of `args`' leaves (non-empty).
        params: Indices in `args` of the parameter pytrees (soil, wheel): if
            any of their leaves is an array, all of them are made flat arrays,
            so that every call with per-state parameters shares one
            compilation, whichever fields vary.
        block: States per block of the kernel (see `bucket_size`).
        statics: Static arguments, passed after `args`.

    Returns:
        fn's output with the padding removed, in `shape`. Traced `args` go
        to `fn` unchanged.
    """
    if not is_concrete(args):
        return fn(*args, *statics)
    shape = tuple(shape)
    size = math.prod(shape)
    bucket = bucket_size(size, block)
    parts = _parts(bucket // block, block) if is_top_level() else 1  # traced by a caller: one call
    if parts > 1:  # equal parts: one compilation
        bucket = -(-bucket // (parts * block)) * parts * block
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(args))

    def pad(x, force):
        if force or np.ndim(x) > 0:
            return _flat_padded(x, shape, size, bucket, dtype)
        return x

    per_state = any(np.ndim(x) > 0 for i in params for x in jax.tree_util.tree_leaves(args[i]))
    forced = set(states) | (set(params) if per_state else set())
    padded = tuple(
        jax.tree_util.tree_map(lambda x, f=(i in forced): pad(x, f), a) for i, a in enumerate(args)
    )
    if parts > 1:
        return _join_jit(_run_in_parts(fn, padded, statics, bucket, parts), size, shape)
    out = fn(*padded, *statics)
    if bucket == size and shape == (size,):
        return out
    return _unpad_jit(out, size, shape)
