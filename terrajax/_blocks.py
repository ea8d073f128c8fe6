"""Large batches mapped over cache-sized blocks, and their reverse-mode memory.

The contact kernel's temporaries are (states x nodes) arrays: a block of
`CHUNK_STATES` states keeps them in cache. `map_over_blocks` maps a kernel
over such blocks of a flat batch; `recompute_in_reverse` keeps only a block's
inputs and its solved sinkage (`SINKAGE_NAME`) for the backward pass.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["CHUNK_STATES", "SINKAGE_NAME", "map_over_blocks", "recompute_in_reverse"]

#: States per block of a large batch: the kernel maps over blocks so that its
#: (state x node) temporaries stay in cache. Measured in session 15 (4096
#: before): `tj.wheel_forces` on 131 072 states, both cores (two parts in
#: threads), 7.74e5 states/s against 7.32e5 at 4096 and 7.67e5 at 512; one
#: core 4.03e5 against 3.87e5; a 1e6-point `tj.sweep` 1.28 against 1.31 s.
#: One compiled call over both cores (XLA splitting each fusion over them)
#: prefers larger blocks: 1878 against 1717 ns/state at 4096 (65 536 states;
#: at the head of session 15, after the coarse-then-fine solve: 1544 against
#: 1329, and 1273 at 8192).
CHUNK_STATES = 1024


def map_over_blocks(fn, arrays, statics, chunk):
    """fn over the broadcast state arrays, mapped over blocks of `chunk` states.

    `arrays` is a pytree whose leaves broadcast together (scalars stay scalars
    and are closed over); outputs must be per-state arrays of that shape.

    A scan whose carry holds the current block, the next one sliced into it at
    the end of each step, rather than `lax.map`: XLA:CPU fuses `lax.map`'s
    slice of the inputs into every consumer, and a fused dynamic slice left
    the contact kernel's stacked panel cuts as scalar loops (read from the
    carry they run vectorised). `tj.wheel_forces` on 65 536 states, one core,
    one call: 1786-1820 -> 1716-1721 ns/state (session 16).
    """
    leaves, tree = jax.tree_util.tree_flatten(arrays)
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in leaves))
    size = int(np.prod(shape)) if shape else 1
    if size <= chunk:
        return fn(tree.unflatten(leaves), *statics)
    blocks = -(-size // chunk)
    pad = blocks * chunk - size
    is_state = [jnp.ndim(x) > 0 for x in leaves]

    def split(x):
        flat = jnp.broadcast_to(x, shape).reshape(-1)
        # Pad with the last state (in-domain), never with zeros.
        flat = jnp.concatenate([flat, jnp.broadcast_to(flat[-1], (pad,))]) if pad else flat
        return flat.reshape(blocks, chunk)

    mapped = [split(x) for x, st in zip(leaves, is_state) if st]

    def one(block):
        it = iter(block)
        full = [next(it) if st else x for x, st in zip(leaves, is_state)]
        return fn(tree.unflatten(full), *statics)

    kernel = recompute_in_reverse(one)

    def step(block, index):
        # The next block's inputs are sliced into the carry, so the kernel reads
        # a materialised block (see the docstring).
        following = jnp.minimum(index + 1, blocks - 1)
        ahead = [jax.lax.dynamic_index_in_dim(m, following, keepdims=False) for m in mapped]
        return ahead, kernel(block)

    _, out = jax.lax.scan(step, [m[0] for m in mapped], jnp.arange(blocks))
    return jax.tree_util.tree_map(lambda x: x.reshape(-1)[:size].reshape(shape), out)


#: The name of the solved sinkage in the kernel's jaxpr (`recompute_in_reverse`).
SINKAGE_NAME = "terrajax_sinkage"


def recompute_in_reverse(fn):
    """`fn` (a block of wheel-force evaluations) whose reverse-mode derivative keeps
    only its inputs and the solved sinkage and recomputes the force integrals'
    linearisation in the backward pass.

    For the loops over blocks (`map_over_blocks`' `lax.map`, a sweep's chunks): storing
    that linearisation, (states x nodes) residuals of every block, made the
    backward pass memory-bound. The gradient of a sweep: 3.3x -> 1.8x its forward
    pass (`benchmarks/bench_grad.py`, session 13). Forward mode (fits' jacfwd)
    and plain calls are unchanged. Not applied to a single block: its programs
    (the report's solvers) compiled 10 % slower with it and gain nothing.
    prevent_cse=False: inside a loop XLA cannot merge the recomputation away;
    with the barrier the default adds, a 20-log fit batch took 0.92 s against 0.86.
    """
    return jax.checkpoint(
        fn,
        prevent_cse=False,
        policy=jax.checkpoint_policies.save_only_these_names(SINKAGE_NAME),
    )
