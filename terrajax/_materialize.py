"""Per-state values computed once into memory, not inside every consumer.

XLA:CPU fuses an elementwise producer into each consumer and, inside a
loop-emitted fusion, evaluates it once per output element. Stacked into the
(state, edge) array of the rear panels, the cut logic of `terrajax._contact`
(the root flags, layer cuts and split rule) ran once per column: the stack
took 317 us per 4096 states, against 25 us with the edges computed once
(one F_z, one core, xprof). `jax.lax.optimization_barrier` does not help:
XLA:CPU removes it before fusion. A while loop's outputs are buffers, and a
loop whose trip count XLA cannot prove (its counter starts from the data) is
kept: one trip, so the values are computed once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["materialized", "MATERIALIZED"]

#: The name scope of the one-trip loops (in each equation's name stack).
MATERIALIZED = "materialized"


def materialized(*arrays):
    """`arrays`, unchanged, computed into memory once (no gradient flows).

    Args:
        arrays: Arrays of any shapes and dtypes (at least one, the first
            floating).

    Returns:
        The same values, as the outputs of a one-trip `jax.lax.while_loop`.
    """
    arrays = jax.lax.stop_gradient(arrays)
    # 0 for finite data, NaN otherwise: either way the loop runs once, and XLA
    # cannot fold it to a constant (x * 0 is not 0 in IEEE arithmetic). The sum
    # of at most one element: an empty batch has none (0, and nothing to compute).
    start = jnp.sum(jnp.ravel(arrays[0])[:1]) * 0.0

    def once(carry):
        _, values, _ = carry
        return jnp.ones_like(start), values, values

    empty = tuple(jnp.zeros_like(a) for a in arrays)
    # The name marks the loop for op counts (benchmarks/bench_profile.py): one trip.
    with jax.named_scope(MATERIALIZED):
        return jax.lax.while_loop(lambda c: ~(c[0] >= 1.0), once, (start, arrays, empty))[2]
