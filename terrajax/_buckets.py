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

Large concrete batches run in equal parts, one per core this process may
use, each part a call of the same compiled kernel from its own thread. XLA
parallelises each fusion of one call over the cores, but the kernel is a
sequence of small fusions inside loops (blocks, Newton steps), and one call
scaled 1.41x from one core to two; two calls at once make each core run a
whole part (measured in session 13 on the 2-core CPU, 131 072 states: 4.3e5
-> 5.9e5 states/s).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np

from ._params import is_concrete

__all__ = [
    "set_batch_threads",
    "SMALL_BUCKETS",
    "PARALLEL_MIN_PART_BLOCKS",
    "bucket_size",
    "run_bucketed",
    "usable_cores",
]

#: Padded sizes of batches up to one block of the kernel (the last entry);
#: evaluating 256 states costs milliseconds, compiling once more seconds.
SMALL_BUCKETS = (256, 2048)
#: A batch runs in parts (one per usable core, module docstring) only when each
#: part holds at least this many blocks: smaller parts would be compiled for
#: latency (`LATENCY_MAX_ELEMENTS` is one block) and gain little.
PARALLEL_MIN_PART_BLOCKS = 2
#: Above one block, the block count is rounded up to a power of two up to
#: this many blocks (at most twice the work), then to a whole block (at most
#: 1/8 more): large batches are dominated by evaluation, not compilation.
_POWER_OF_TWO_BLOCKS = 8


def bucket_size(size: int, block: int = SMALL_BUCKETS[-1]) -> int:
    """The padded length of a flat batch of `size` states (>= size).

    Args:
        size: Number of states (>= 1).
        block: States per block of the kernel (`CHUNK_STATES`).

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


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity: `taskset` counts)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


_THREADS: list[int | None] = [None]


def set_batch_threads(threads: int | None) -> int | None:
    """How many threads a large concrete batch of `wheel_forces` runs on.

    A batch of at least ``threads * PARALLEL_MIN_PART_BLOCKS`` blocks of
    `CHUNK_STATES` states runs as that many equal parts, each a call of the
    same compiled kernel from its own thread (results are the same as one
    call's, state by state). Traced calls are never split.

    Args:
        threads: Parts (>= 1; 1: one call, as before session 13), or None (the
            default: the cores this process may use, `usable_cores`).

    Returns:
        The previous setting (to restore it).

    Raises:
        ValueError: `threads` < 1.
    """
    if threads is not None and int(threads) < 1:
        raise ValueError(f"batch threads must be >= 1 or None, got {threads!r}")
    previous, _THREADS[0] = _THREADS[0], None if threads is None else int(threads)
    return previous


_POOL: dict[int, ThreadPoolExecutor] = {}


def _pool(workers: int) -> ThreadPoolExecutor:
    """A thread pool of `workers` threads, made once per size."""
    if workers not in _POOL:
        _POOL[workers] = ThreadPoolExecutor(workers, thread_name_prefix="terrajax-part")
    return _POOL[workers]


def _parts(bucket: int, block: int) -> int:
    """Parts a padded batch of `bucket` states runs in (module docstring)."""
    threads = usable_cores() if _THREADS[0] is None else _THREADS[0]
    return max(1, min(threads, bucket // (PARALLEL_MIN_PART_BLOCKS * block)))


def _run_in_parts(fn, padded, statics, bucket, parts):
    """fn on `parts` equal slices of the flat padded batch, one thread each, joined."""
    n = bucket // parts
    # JAX's configuration contexts are per thread: the parts run under the
    # caller's (without this, a caller's `jax.enable_x64(True)` block ran its
    # parts in float32).
    x64, device = jax.config.jax_enable_x64, jax.config.jax_default_device

    def part(i):
        args = jax.tree_util.tree_map(lambda x: x[i * n : (i + 1) * n] if np.ndim(x) else x, padded)
        with jax.enable_x64(x64), jax.default_device(device):
            return jax.block_until_ready(fn(*args, *statics))

    outs = list(_pool(parts).map(part, range(parts)))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *outs)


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
    parts = _parts(bucket, block)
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
    out = fn(*padded, *statics) if parts == 1 else _run_in_parts(fn, padded, statics, bucket, parts)
    if bucket == size and shape == (size,):
        return out
    return _unpad_jit(out, size, shape)
