"""The sinkage solve's fine phase on four-force evaluations, the forces moved to the root.

At the default level, in batches of more than one block (`chunk` states),
the solve's fine phase evaluates all four forces, not
F_z alone, and the forces are moved to the root instead of evaluated there
again. In y = log h, an evaluation at y gives the fine forces F and the
log-residual r = log F_z - log W; the secant step (`secant_step`, the rule
of `fine_root`) goes to y + dy. Where that step ends the solve, F_z moves to
W with it and each other force F = F_z q moves with its ratio q = F/F_z,
along dq/dy: at the first evaluation (at the coarse root) the secant of the
coarse quadrature's last two evaluations (`coarse_root(...,
with_forces=True)`), later the secant of the last two fine ones. Ratios,
because a secant of F itself across the coarse phase's last step is up to
10 % off at its end (F grows like h^(n + 1/2)). A secant's slope is exact to
second order at its middle; at a distance D from there it is off by ~q'' D
(5 % at D ~ 0.05 in snow). So the move is trusted where max F_z |dq dy|
(torque over the radius) is at most `TRUSTED_MOVE` times the load, times
min(1, `SECANT_RUN` / D). Measured: the results are as close to the
reference grade as those of the fine solve with its forces at the root
(benchmarks/README.md, session 28). Elsewhere (near-locked wheels, thin
shear layers, deep sinkage in weak soils) the iteration goes on, and a step
that ends the solve but cannot be moved along is evaluated once more, where
the forces are taken as they are. For a moved state F_z is W by
construction, so the final residual check is the secant's own trust rule.

The evaluations run over the whole batch (or its part on one core) in
passes: each pass takes every state still pending once, packed into rounds
of `CHUNK_STATES` gathered states. The first pass takes every state at its
coarse root, later ones only the states that need another evaluation. A
state that takes many evaluations (a braking state that bisects) costs
rounds, not a block's every state. The coarse phase runs first over blocks,
the results' checks last, over blocks again.

References:
    Ishigami et al. (2006), §2; SPEC.md §5.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._angles import contact_angles
from ._contact import contact_integrals
from ._results import RESULTS
from ._sinkage import (
    COARSE_SLOPE_ERROR,
    FORCE_KEYS,
    MAX_STEPS,
    RATIO_KEYS,
    coarse_root,
    solve_params,
    trusted_residual,
)
from ._solvers import SecantState, secant_start, secant_step
from ._validation import valid_and_safe_load

__all__ = [
    "TRUSTED_MOVE",
    "SECANT_RUN",
    "OUT_KEYS",
    "coarse_block",
    "coarse_block_jit",
    "moved_to_root",
]

#: Largest move of a force along its slope, as a fraction of the load, that is
#: trusted (module docstring): float64 and float32 (whose level is 1e-4).
TRUSTED_MOVE = {"float64": 1e-6, "float32": 1e-4}
#: The distance in log h from a secant's middle within which its slope keeps
#: the full limit of `TRUSTED_MOVE`.
SECANT_RUN = 2e-3
#: The contact angles at the root (theta_f, theta_r, theta_m).
ANGLE_KEYS = ("theta_f", "theta_r", "theta_m")
OUT_KEYS = FORCE_KEYS + ANGLE_KEYS


def coarse_block(args, nodes):
    """The coarse phase of a block, with its four forces' slopes (per state)."""
    del nodes
    soil, wheel, load, slip, slip_angle, gravity = args
    valid, safe_load = valid_and_safe_load(soil, wheel, load, slip, slip_angle, gravity)
    params = solve_params(soil, wheel, safe_load, slip, slip_angle, gravity)
    coarse = coarse_root(params, jax.lax.stop_gradient(safe_load), with_forces=True)
    shape = jnp.shape(coarse.y)
    out = {
        k: jnp.broadcast_to(v, shape) for k, v in coarse._asdict().items() if k != "ratio_slopes"
    }
    out.update({"slope_" + k: jnp.broadcast_to(v, shape) for k, v in coarse.ratio_slopes.items()})
    out["valid"] = jnp.broadcast_to(valid, shape)
    return out


#: Traced once per block signature.
coarse_block_jit = jax.jit(coarse_block, static_argnums=1)


def _flat(x, shape):
    return jnp.broadcast_to(x, shape).reshape(-1) if jnp.ndim(x) else x


def moved_to_root(args, coarse, nodes, rows):
    """(log h, status, steps, forces) per state (module docstring), flat."""
    soil, wheel, load, slip, slip_angle, gravity = args
    shape = jnp.shape(coarse["y"])
    size = int(np.prod(shape)) if shape else 1
    rows = min(rows, size)
    dtype = coarse["y"].dtype
    tiny = jnp.finfo(dtype).tiny
    trusted_move = TRUSTED_MOVE["float32" if dtype == jnp.float32 else "float64"]
    trusted = trusted_residual(dtype, nodes)
    c = {k: jnp.reshape(v, (size,)) for k, v in coarse.items()}
    # The fine phase's first step as `fine_root` takes it (`terrajax._sinkage`).
    first_trusted = jnp.where(c["measured"], 0.02 * trusted * trusted / COARSE_SLOPE_ERROR, 0.0)
    slope0 = jnp.where(c["measured"], c["slope"], c["model_slope"])
    inputs = (
        [_flat(x, shape) for x in jax.tree_util.tree_leaves((soil, wheel))],
        [_flat(x, shape) for x in (load, slip, slip_angle, gravity)],
        (first_trusted, slope0, c["hi"], c["slopes_at"]),
        [c["slope_" + k] for k in RATIO_KEYS],
    )
    leaves, tree = jax.tree_util.tree_flatten(inputs)
    zeros = jnp.zeros((size,), dtype)

    padded = -(-size // rows) * rows

    def one_round(carry):
        (j, work, count), (state, f_prev, again, pending, out, y_out, status, steps) = carry
        index = jax.lax.dynamic_slice(work, (j * rows,), (rows,))  # size: padding, dropped
        take = jnp.minimum(index, size - 1)
        # Materialised before use: gathers fused into the quadrature's
        # consumers ran as scalar loops.
        gathered = jax.lax.optimization_barrier([x[take] if jnp.ndim(x) else x for x in leaves])
        gathered = tree.unflatten(gathered)
        (fields, (w, s, b, g), (first_ok, slope0_, y_hi, coarse_at), coarse_slopes) = gathered
        soil_, wheel_ = jax.tree_util.tree_unflatten(
            jax.tree_util.tree_structure((soil, wheel)), fields
        )
        st, prev, again_ = jax.lax.optimization_barrier(
            (SecantState(*(x[take] for x in state)), [x[take] for x in f_prev], again[take])
        )
        f = contact_integrals(soil_, wheel_, jnp.exp(st.y), s, b, g, nodes=nodes)
        f = {k: jnp.broadcast_to(f[k], (rows,)) for k in OUT_KEYS}
        r = jnp.log(jnp.maximum(f["normal_force"], tiny)) - jnp.log(w)
        nxt = secant_step(st, r, slope0_, y_hi, trusted, first_ok)
        # Each force as F_z times its ratio q = F/F_z: F_z moves to the root along
        # the step's own slope (to W), q along its slope in y, the coarse one's at
        # the first evaluation, later the secant of the last two fine ones.
        first = st.k == 0
        run = st.y - st.y_prev
        apart = run != 0
        fz, fz_prev = f["normal_force"], prev[FORCE_KEYS.index("normal_force")]
        positive = (fz > 0) & (first | (fz_prev > 0))
        ratios = {k: f[k] / jnp.where(positive, fz, 1.0) for k in RATIO_KEYS}
        slopes = {
            k: jnp.where(
                first,
                cs,
                (ratios[k] - prev[FORCE_KEYS.index(k)] / jnp.where(positive, fz_prev, 1.0))
                / jnp.where(apart, run, 1.0),
            )
            for k, cs in zip(RATIO_KEYS, coarse_slopes)
        }
        dy = nxt.y - st.y
        fz_root = fz * jnp.exp(-r * jnp.where(dy == 0, 0.0, 1.0))  # the step's own: to W
        radius = jnp.broadcast_to(wheel_.radius, (rows,))
        move = (
            fz_root
            * jnp.abs(dy)
            * jnp.maximum(
                jnp.maximum(jnp.abs(slopes["drawbar_pull"]), jnp.abs(slopes["side_force"])),
                jnp.abs(slopes["torque"]) / radius,
            )
        )
        # A secant's slope is exact to second order at its middle, off by ~ q'' D
        # at a distance D from there (module docstring).
        off = jnp.abs(jnp.where(first, st.y - coarse_at, 0.5 * run))
        limit = trusted_move * w * jnp.minimum(1.0, SECANT_RUN / off)
        solved = nxt.done & ~nxt.pinned
        exact = again_ | nxt.pinned | (solved & (dy == 0))
        moved = solved & ~exact & positive & (first | apart) & (move <= limit)  # False where NaN
        exhausted = ~nxt.done & (nxt.k >= MAX_STEPS)
        final = exact | moved | exhausted
        y_root = jnp.where(moved, nxt.y, st.y)
        result = {k: fz_root * (ratios[k] + slopes[k] * dy) for k in RATIO_KEYS}
        result["normal_force"] = fz_root
        result.update(zip(ANGLE_KEYS, contact_angles(soil_, wheel_, jnp.exp(y_root), s)))
        result = {k: jnp.where(moved, jnp.broadcast_to(result[k], (rows,)), f[k]) for k in OUT_KEYS}
        code = jnp.where(
            nxt.pinned,
            RESULTS.load_exceeds_capacity,
            jnp.where(nxt.done, RESULTS.successful, RESULTS.max_steps_reached),
        )

        def put(a, v):
            return a.at[index].set(jnp.broadcast_to(v, (rows,)).astype(a.dtype), mode="drop")

        return (j + 1, work, count), (
            SecantState(*(put(a, v) for a, v in zip(state, nxt))),
            [put(a, f[k]) for a, k in zip(f_prev, FORCE_KEYS)],
            put(again, again_ | (nxt.done & ~final)),
            put(pending, ~final),
            {k: put(out[k], result[k]) for k in OUT_KEYS},
            put(y_out, y_root),
            put(status, code),
            put(steps, nxt.k + again_.astype(jnp.int32)),
        )

    def one_pass(data):
        # Every pending state once, packed into rounds; the list of pending
        # states is made once per pass (`nonzero` costs ~1 ms per 65 536 states).
        pending = data[3]
        work = jnp.nonzero(pending, size=padded, fill_value=size)[0]
        head = (0, work, jnp.sum(pending))
        return jax.lax.while_loop(lambda c: c[0][0] * rows < c[0][2], one_round, (head, data))[1]

    init = (
        secant_start(c["y"], slope0, c["lo"], c["hi"]),
        [zeros] * len(FORCE_KEYS),
        jnp.zeros((size,), bool),
        c["valid"],
        {k: zeros for k in OUT_KEYS},
        c["y"],
        jnp.full((size,), RESULTS.successful, jnp.int32),
        jnp.zeros((size,), jnp.int32),
    )
    *_, out, y, status, steps = jax.lax.while_loop(lambda c: jnp.any(c[3]), one_pass, init)
    reshape = lambda x: jnp.reshape(x, shape)  # noqa: E731
    return reshape(y), reshape(status), reshape(steps), {k: reshape(v) for k, v in out.items()}
