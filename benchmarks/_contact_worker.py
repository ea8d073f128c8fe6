"""Subprocess worker: states/s of the float64 contact kernel on this process's cores.

Run by `bench_contact` under `taskset -c 0` (one core) and unpinned (all
cores), so that the two rates come from the same code in like processes.
Prints one JSON line: {"states_per_s": ..., "median_s": ..., "public_states_per_s":
..., "public_median_s": ..., "n": ...} (one compiled call; `tj.wheel_forces`).
"""

from __future__ import annotations

import json
import sys


def main(n: int, repeats: int) -> None:
    import jax
    import jax.numpy as jnp

    import terrajax as tj

    from ._common import block, interleaved
    from .bench_contact import RADIUS, SOIL, WIDTH, states

    jax.config.update("jax_enable_x64", True)
    soil, wheel = tj.soils.get(SOIL), tj.Wheel(RADIUS, WIDTH)
    st = states(n)
    args = tuple(jnp.asarray(st[k]) for k in ("load", "slip", "slip_angle"))
    kernel = tj.jit(tj.kernels.wheel_forces).lower(soil, wheel, *args, 9.80665).compile()
    block(kernel(soil, wheel, *args, 9.80665))
    host = tuple(st[k] for k in ("load", "slip", "slip_angle"))
    block(tj.wheel_forces(soil, wheel, *host, throw=False))  # compile
    t = interleaved(
        {
            "k": lambda: block(kernel(soil, wheel, *args, 9.80665)),
            "public": lambda: block(tj.wheel_forces(soil, wheel, *host, throw=False)),
        },
        repeats,
    )
    print(
        json.dumps(
            {
                "states_per_s": n / t["k"]["median"],
                "median_s": t["k"]["median"],
                "public_states_per_s": n / t["public"]["median"],
                "public_median_s": t["public"]["median"],
                "n": n,
            }
        )
    )


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
