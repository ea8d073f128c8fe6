"""Traversability map: operating point and binding criterion on a slope x heading grid.

One compiled call: a scan over increasing slope with all headings batched;
each row's crossing Newton iteration is warm-started from the rows below, and
cells where that fails are retried from a few cold starts inside one
`jax.lax.while_loop` over attempts (the balance solver is traced once).

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._bearing import soil_failure_ratio
from ._contact import DEFAULT_NODES
from ._jit import jit
from ._limits import FAILED, LIMITS, NONE, TRAFFICABILITY, classify_limit
from ._force_balance import kernel_status
from ._balance_newton import default_guess, placeholder_balance, solve_balance
from ._params import Soil
from ._results import RESULTS
from ._rover import Rover, wheel_loads
from ._solvers import worst_status

__all__ = ["TraversabilityMap", "traversability_map"]


class TraversabilityMap(NamedTuple):
    """Result of `traversability_map` (arrays of shape (n_slopes, n_headings)).

    Attributes:
        slopes, headings: Grid axes, rad.
        limit_code: Per cell, `LIMITS` index of the violated criterion
            ("none" = traversable); priority tip-over > trafficability >
            mobility > soil failure. A cell whose wheel forces failed (the soil cannot carry
            a wheel: `status` load_exceeds_capacity) is trafficability-limited.
        slip, slip_angle: Operating point (body slip, body slip angle, rad);
            NaN where there is none.
        torque_ratio: max_i T_R,i / tau_i.
        min_load: Smallest wheel load, N.
        status: Per cell `RESULTS` code, the worst of its parts (tip-over, no
            steady state, the wheels' sinkage solves); a heading that lost its
            steady state keeps the reason at steeper slopes.
    """

    slopes: np.ndarray
    headings: np.ndarray
    limit_code: jax.Array
    slip: jax.Array
    slip_angle: jax.Array
    torque_ratio: jax.Array
    min_load: jax.Array
    status: jax.Array

    def max_slope_per_heading(self) -> np.ndarray:
        """Largest grid slope before the first non-traversable cell, per heading, rad."""
        ok = np.asarray(self.limit_code) == NONE
        first_bad = np.where(ok.all(0), len(self.slopes), np.argmin(ok, axis=0))
        slopes = np.asarray(self.slopes)
        return np.where(first_bad > 0, slopes[np.maximum(first_bad - 1, 0)], np.nan)

    def limit_per_heading(self) -> np.ndarray:
        """Code of the first violated criterion along increasing slope, per heading."""
        code = np.asarray(self.limit_code)
        ok = code == NONE
        first_bad = np.argmin(ok, axis=0)
        return np.where(ok.all(0), NONE, code[first_bad, np.arange(code.shape[1])])

    def reasons(self) -> np.ndarray:
        """Per cell, why it is (not) traversable: a string array.

        "none" (traversable), "mobility", "trafficability", "tipover" or
        "soil_failure" where
        the model holds; otherwise the failing status's name (for example
        "load_exceeds_capacity": the soil cannot carry a wheel).
        """
        code = np.asarray(self.limit_code)
        status = np.asarray(self.status)
        names = np.array(LIMITS, dtype=object)[code]
        physical = np.isin(status, [RESULTS.successful, RESULTS.tipover, RESULTS.no_steady_state])
        failed = np.array([RESULTS(int(s)).name for s in status.ravel()], dtype=object).reshape(
            status.shape
        )
        return np.where(physical, names, failed)


#: Newton passes per attempt.
_MAX_STEPS = 30

#: Cold starts (slip, body slip angle in rad) tried, in order, where the
#: warm-started Newton iteration of a map cell fails.
_FALLBACK_GUESSES = ((0.1, 0.0, 0.0), (0.3, 0.1, 0.0), (0.3, -0.1, 0.0))


#: Cells per Newton batch of a map row. A row's cells are solved in batches
#: of this many, the cells that need an attempt first: a cold-start retry of
#: the few cells whose warm start failed (typically 1-4 of 72) then iterates a
#: small batch, not the whole row, and a batch stops with its slowest cell.
#: 8 measured fastest on a 100 x 72 map (24: 1.4x slower, 6: 1.05x slower;
#: benchmarks/README.md).
_CELLS = 8


def _solve_row(soil, rover, a, headings, s_max, nodes, guess, alive):
    """Balance of one map row: the warm start, then the cold starts where it failed.

    One `while_loop` over (attempt, batch), not a Python loop: attempt 0
    starts every live cell from `guess`, attempt k from `_FALLBACK_GUESSES[k -
    1]` only the cells still unconverged; each attempt runs over batches of
    `_CELLS` cells gathered from the cells that need it, so that the Newton
    solver and the wheel-force kernel inside it are traced once, and
    attempts stop as soon as no cell needs one. Every cell iterates on its
    own (the solver is elementwise over cells), so the batching does not
    change a cell's result.
    """
    n_h = headings.shape[0]
    size = min(_CELLS, n_h)
    batches = -(-n_h // size)
    pad = batches * size - n_h
    starts = jnp.asarray(_FALLBACK_GUESSES, guess.dtype)
    n_attempts = starts.shape[0] + 1
    slots = jnp.arange(size)

    def queue(need):
        # The cells needing the attempt first, in row order, padded to whole
        # batches with the first entries. Those belong to batch 0, so a padding
        # slot (never valid: count <= n_h) never shares a batch with the same
        # cell's valid slot, and each batch scatters to distinct cells.
        order = jnp.argsort(~need, stable=True)
        return jnp.concatenate([order, order[:pad]]), jnp.sum(need)

    def attempt(carry):
        k, batch, order, count, best = carry
        idx = jax.lax.dynamic_slice(order, (batch * size,), (size,))
        valid = batch * size + slots < count
        start = jnp.where(
            k == 0, guess[idx], jnp.broadcast_to(starts[jnp.maximum(k - 1, 0)], (size, 3))
        )
        sol = solve_balance(
            soil,
            rover,
            a[idx],
            headings[idx],
            s_max,
            nodes,
            start,
            active=valid,
            max_steps=_MAX_STEPS,
        )
        use = valid & ((k == 0) | sol.converged)

        def put(old, new):
            keep = use.reshape(use.shape + (1,) * (jnp.ndim(new) - 1))
            return old.at[idx].set(jnp.where(keep, new, old[idx]))

        best = jax.tree_util.tree_map(put, best, sol)
        batch = batch + 1
        finished = batch * size >= count
        k = jnp.where(finished, k + 1, k)
        next_order, next_count = queue(alive & ~best.converged)
        order = jnp.where(finished, next_order, order)
        count = jnp.where(finished, next_count, count)
        return k, jnp.where(finished, 0, batch), order, count, best

    def more(carry):
        k, _, _, count, _ = carry
        return (k < n_attempts) & (count > 0)

    # A placeholder, not an evaluation: the solver is traced once, in the loop.
    # Cells no attempt reaches (not alive) keep it: their start, not converged,
    # and their true wheel loads.
    best0 = placeholder_balance(guess, wheel_loads(rover, a, headings))
    order0, count0 = queue(alive)
    return jax.lax.while_loop(more, attempt, (0, 0, order0, count0, best0))[4]


#: Rows below a map row through which its start is extrapolated.
_HISTORY = 4


def _continuation_guess(history, alphas, alpha, depth):
    """Start of a map row: the solution branch extrapolated from the rows below.

    `history` holds the last `_HISTORY` rows' solutions (newest first) and
    `alphas` their slopes; `depth` per cell how many of those rows are
    steady in a row. The start is the Lagrange polynomial in alpha through
    them (the row below itself where only it is steady): a solution branch is
    smooth in alpha away from its limit, so each extra row brings the start
    closer to the root (see benchmarks/README.md for the Newton passes).
    Slip and beta_v keep the sign of the row below (both change branch at 0).
    """
    guess = history[0]
    for m in range(2, _HISTORY + 1):
        poly = 0.0
        for i in range(m):
            w = 1.0
            for j in range(m):
                if j != i:
                    gap = alphas[i] - alphas[j]
                    w = w * (alpha - alphas[j]) / jnp.where(gap == 0, 1.0, gap)
            poly = poly + w * history[i]
        guess = jnp.where((depth >= m)[:, None], poly, guess)
    same_sign = (guess * history[0] > 0).at[..., 2].set(True)
    return jnp.where(same_sign, guess, history[0]).at[..., 0].min(1.0)


def _map_cells(soil, rover, slopes, headings, s_max, nodes):
    """Scan over increasing slope, all headings at once, warm-started.

    Each row's Newton iteration starts from the solution extrapolated from
    the rows below (continuation in alpha, `_continuation_guess`: most cells
    converge in two passes), and cells where that fails are retried from a
    few cold starts. A heading that has lost its steady state
    (trafficability, a failed wheel solve) or tipped stays so at steeper
    slopes (assumed monotone): those cells are not iterated again and keep
    the reason.
    """
    sg = jax.lax.stop_gradient
    soil, rover = sg(soil), sg(rover)
    dtype = jnp.result_type(slopes, headings, rover.mass)
    n_h = headings.shape[0]
    guess0 = default_guess((n_h,), dtype)

    def row(carry, alpha):
        history, alphas, depth, alive, reason = carry
        a = jnp.full((n_h,), alpha, dtype)
        guess = _continuation_guess(history, alphas, alpha, depth)
        sol = _solve_row(soil, rover, a, headings, s_max, nodes, guess, alive)
        s, b = sol.x[..., 0], sol.x[..., 1]
        ratio = jnp.max(sol.forces.torque / rover.torque_limit, -1)
        tipped = jnp.min(sol.loads, -1) <= 0
        live = worst_status(
            jnp.where(sol.converged & sol.within, RESULTS.successful, RESULTS.no_steady_state),
            kernel_status(sol.forces, sol.loads),
        )
        status = worst_status(
            jnp.where(tipped, RESULTS.tipover, RESULTS.successful), jnp.where(alive, live, reason)
        )
        steady = status == RESULTS.successful
        soil_ratio = soil_failure_ratio(soil, rover, sol.forces, sol.loads, a, headings)
        # A failed wheel solve is not traversable: trafficability, with its status.
        code = classify_limit(status, ratio, soil_ratio)
        code = jnp.where(code == FAILED, TRAFFICABILITY, code)
        nan = jnp.nan
        out = (
            code.astype(jnp.int32),
            jnp.where(steady, s, nan),
            jnp.where(steady, b, nan),
            jnp.where(steady, ratio, nan),
            jnp.min(sol.loads, -1),
            status,
        )
        new_x = jnp.where(steady[:, None], sol.x, history[0])
        new_reason = jnp.where(alive & ~steady, status, reason)
        history = jnp.concatenate([new_x[None], history[:-1]])
        alphas = jnp.concatenate([alpha[None], alphas[:-1]])
        depth = jnp.where(steady, jnp.minimum(depth + 1, _HISTORY), 0)
        return (history, alphas, depth, steady, new_reason), out

    history = jnp.broadcast_to(guess0, (_HISTORY,) + guess0.shape)
    alphas = jnp.zeros((_HISTORY,), dtype)
    depth = jnp.zeros((n_h,), jnp.int32)
    ok = jnp.full((n_h,), RESULTS.successful, jnp.int32)
    init = (history, alphas, depth, jnp.ones((n_h,), bool), ok)
    _, out = jax.lax.scan(row, init, slopes.astype(dtype))
    return out


def _map_size(args, kwargs) -> int:
    """Cells of the map a `_map_cells` call solves (slopes x headings)."""
    slopes, headings = (
        (args[2], args[3]) if len(args) > 3 else (kwargs["slopes"], kwargs["headings"])
    )
    return int(np.size(slopes) * np.size(headings))


#: Latency-bound by its cell count, with LLVM at -O1 (its scan of Newton passes
#: runs 3x longer at -O0): the report's 41 x 37 map compiles in 2.8 s and runs
#: in 0.64 s, against 4.8 s and 0.33 s at full optimisation (3.9 + 1.2 s of CPU
#: time against 7.9 + 0.6 s; -O0: 2.0 s and 1.9 s, 2.3 + 3.2 s of CPU time;
#: 2-core CPU); a 100 x 72 map (7200 cells) compiles for throughput.
_map_cells_jit = jit(
    _map_cells,
    latency_bound=True,
    work=_map_size,
    latency_options={"xla_backend_optimization_level": 1},
    static_argnames=("nodes",),
)


def traversability_map(
    soil: Soil, rover: Rover, slopes, headings, *, s_max=1.0, nodes: int = DEFAULT_NODES
) -> TraversabilityMap:
    """Operating point and violated criterion on a slope x heading grid.

    One compiled call: a scan over increasing slope, all headings batched,
    each row's crossing Newton iteration warm-started from the rows below;
    every cell is classified as traversable, mobility-, trafficability- or
    tip-over-limited, with its status (`TraversabilityMap.reasons` names
    it: a soil that cannot carry the rover shows "load_exceeds_capacity").
    Assumes that a heading which loses its steady state (or tips) at some
    slope stays so at steeper ones. `slopes` should increase from a gentle
    slope (0 is fine).

    Args:
        soil, rover: Parameters.
        slopes: alpha grid, rad (1-D).
        headings: psi grid, rad (1-D), from the uphill direction.
        s_max: Largest admissible slip.
        nodes: Quadrature nodes per panel.

    Returns:
        `TraversabilityMap`.
    """
    slopes = np.asarray(slopes, float)
    headings = np.asarray(headings, float)
    out = _map_cells_jit(soil, rover, jnp.asarray(slopes), jnp.asarray(headings), s_max, nodes)
    return TraversabilityMap(slopes, headings, *out)
