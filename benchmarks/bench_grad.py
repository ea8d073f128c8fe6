"""Gradient cost: jax.grad of a sweep's summed drawbar pull vs the forward pass.

The gradient is taken with respect to every `Soil` field (13 parameters) and
the wheel (2), in reverse mode, through the chunked sweep. The sinkage solve
is differentiated implicitly (`tj.solvers.implicit_root`), so the Newton iterations
are not unrolled: the backward pass is one linearisation of F_z at the root
plus the transpose of the force integrals, and the target is <= 3x forward.
Both are compiled ahead of time (compile times reported separately) and timed
interleaved.
"""

from __future__ import annotations

import numpy as np

from ._common import block, interleaved, print_table, timed


def run(
    quick: bool = False, budget_s: float = 120.0, size: int | None = None, dtype: str = "float64"
) -> dict:
    """Time forward and gradient of sum(sweep(...).drawbar_pull).

    Args:
        quick: 10x10x5 grid and 3 repeats.
        budget_s: wall budget of the timed rounds, s.
        size: points (grid n x n x 10), default 4000 (quick 500).
        dtype: "float64" or "float32".
    """
    import jax

    import terrajax as tj

    size = size or (500 if quick else 4000)
    nb = 10 if size % 10 == 0 else 1
    n = int(round((size // nb) ** 0.5))
    with jax.enable_x64(dtype == "float64"):
        coords = dict(
            load=np.linspace(10.0, 80.0, n),
            slip=np.linspace(-0.9, 0.9, n),
            slip_angle=np.linspace(0.0, np.deg2rad(30.0), nb),
        )
        wheel = tj.Wheel(0.09, 0.11)
        soil = tj.soils.get("ishigami2006-regolith")
        cast = lambda tree: jax.tree.map(lambda x: np.asarray(x, dtype), tree)  # noqa: E731
        params = (cast(soil), cast(wheel))

        def objective(p):
            s, w = p
            return tj.sweep(s, w, **coords, chunk=1024, devices=1).drawbar_pull.sum()

        t_fwd_c, fwd = timed(lambda: tj.jit(objective).lower(params).compile())
        t_grad_c, grad = timed(lambda: tj.jit(jax.grad(objective)).lower(params).compile())
        f_val = block(fwd(params))
        g_val = block(grad(params))
        timing = interleaved(
            {"forward": lambda: block(fwd(params)), "grad": lambda: block(grad(params))},
            3 if quick else 9,
            budget_s=budget_s,
        )
    finite = all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(g_val))
    ratio = timing["grad"]["median"] / timing["forward"]["median"]
    # Spread of the ratio from the per-round pairs (same round = same load).
    pairs = np.asarray(timing["grad"]["times"]) / np.asarray(timing["forward"]["times"])
    res = dict(
        size=n * n * nb,
        grid=[n, n, nb],
        dtype=dtype,
        parameters=15,
        forward=dict(timing=timing["forward"], compile_s=t_fwd_c),
        grad=dict(timing=timing["grad"], compile_s=t_grad_c),
        ratio=ratio,
        ratio_per_round_min=float(pairs.min()),
        ratio_per_round_max=float(pairs.max()),
        grad_finite=finite,
        value=float(f_val),
    )
    print_table(
        f"gradient of sum(drawbar pull) over a {n}x{n}x{nb} sweep wrt 15 soil+wheel "
        f"parameters ({dtype}, {jax.devices()[0].device_kind})",
        ["pass", "median s", "spread", "reps", "compile s"],
        [
            [
                "forward",
                f"{timing['forward']['median']:.4g}",
                f"{timing['forward']['rel_iqr'] * 100:.0f}%",
                timing["forward"]["n"],
                f"{t_fwd_c:.1f}",
            ],
            [
                "grad (reverse)",
                f"{timing['grad']['median']:.4g}",
                f"{timing['grad']['rel_iqr'] * 100:.0f}%",
                timing["grad"]["n"],
                f"{t_grad_c:.1f}",
            ],
        ],
    )
    print(
        f"  grad / forward = {ratio:.2f} (per-round range {pairs.min():.2f}-{pairs.max():.2f}),"
        f" gradient finite: {finite}"
    )
    return res
