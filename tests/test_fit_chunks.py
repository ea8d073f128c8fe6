"""The fit's normal equations over row chunks, and batches of logs.

The chunked accumulation of J^T J and J^T r equals one full Jacobian, a
chunked fit equals a one-chunk fit, and `fit_soil_batch` (sequential or
vmapped lanes) equals single fits.
"""

from __future__ import annotations


import jax
import numpy as np
import pytest

import fitting
import terrajax as tj

TRUE = tj.soils.get("ishigami2006-regolith")


def test_chunked_normal_equations_equal_the_full_jacobian():
    """J^T J and J^T r summed over 8-row chunks equal one jacfwd over all rows (default
    nodes, so that the finite-difference reference reuses wheel_forces' compilation)."""
    import jax
    import jax.numpy as jnp

    # Private on purpose: the chunked normal equations are fitting's internal
    # form; this checks them against one Jacobian of the whole residual.
    from fitting import _core, _rows, _transforms

    log = fitting.synthesize(
        TRUE,
        tj.Wheel(0.09, 0.11),
        [0.05, 0.2, 0.5, 0.8],
        np.deg2rad([0.0, 10.0, 25.0]),
        [40.0, 70.0],
        noise=0.02,
        seed=2,
    )
    free = ("c", "phi", "kphi", "kx0", "ky0")
    spec = _transforms.Spec(free, ("log", "phi", "log", "log", "log"))
    rows = _rows.pad_rows(_rows.joint_rows([log], 0.02), 32)  # 24 rows + 8 padding
    with jax.enable_x64(True):
        jrows = _rows.Rows(*(jnp.asarray(f) for f in rows))
        u = jnp.array([np.log(700.0), 0.3, np.log(9e5), np.log(0.03), np.log(0.02)])
        scales = jnp.ones(5)

        def run(chunk):
            cfg = _core.Config(spec, tj.DEFAULT_NODES, "lm", 0, chunk, False)
            return jax.jit(lambda v: _core.normal_equations(v, scales, TRUE, jrows, tj.EARTH, cfg))(
                u
            )

        cost32, g32, a32, (pred32, _) = run(32)
        cost8, g8, a8, (pred8, _) = run(8)

        # reference: the residual vector differentiated by central differences, by the
        # public wheel_forces (a soil of Python floats, like the presets: its compiled
        # kernel is shared with the other tests)
        def resid(v):
            soil = _transforms.unpack(spec, v, scales, TRUE)
            soil = tj.Soil(**{k: float(x) for k, x in soil.as_dict().items()})
            f = tj.wheel_forces(
                soil, tj.Wheel(0.09, 0.11), rows.load, rows.slip, rows.slip_angle, tj.EARTH
            )
            pred = np.stack([f.drawbar_pull, f.side_force, f.torque, f.sinkage], axis=-1)
            return np.where(rows.weight > 0, (pred - rows.measured) * rows.weight, 0).ravel()

        r = np.asarray(resid(u))
        jac = np.stack(
            [
                (np.asarray(resid(u + h)) - np.asarray(resid(u - h))) / 2e-6
                for h in np.eye(5) * 1e-6
            ],
            axis=1,
        )
    assert float(cost32) == pytest.approx(0.5 * r @ r, rel=1e-10)
    assert float(cost8) == pytest.approx(float(cost32), rel=1e-12)
    assert np.linalg.norm(np.asarray(g8) - np.asarray(g32)) <= 1e-10 * np.linalg.norm(g32)
    np.testing.assert_allclose(np.asarray(a8), np.asarray(a32), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(pred8), np.asarray(pred32), rtol=1e-12)
    # finite differences through a 1e-12-tolerance sinkage solve: ~1e-6 relative
    g_fd, a_fd = jac.T @ r, jac.T @ jac
    assert np.linalg.norm(np.asarray(g32) - g_fd) <= 1e-5 * np.linalg.norm(g_fd)
    assert np.linalg.norm(np.asarray(a32) - a_fd) <= 1e-5 * np.linalg.norm(a_fd)


@pytest.mark.slow  # about 25 s: an acceptance check, run by `-m slow` and CI
def test_chunked_fit_recovers_truth_and_matches_one_chunk():
    """Noiseless synthetic log, 5 free parameters: truth recovered, chunking changes nothing."""
    wheel = tj.Wheel(0.09, 0.11)
    log = fitting.synthesize(
        TRUE, wheel, [0.05, 0.2, 0.5, 0.8], np.deg2rad([0.0, 10.0, 25.0]), [40.0, 70.0], nodes=8
    )
    free = ("c", "phi", "kphi", "kx0", "ky0")
    start = TRUE.replace(c=400.0, phi=0.5, kphi=1.5e6, kx0=0.05, ky0=0.01)
    # absolute sigmas: the chi-square of noiseless data (round-off) would scale the errors
    opts = fitting.FitOptions(starts=1, nodes=8, absolute_sigma=True)
    one = fitting.fit_soil(log, start, free, {"kc": 0.0}, opts)
    chunked = fitting.fit_soil(log, start, free, {"kc": 0.0}, opts, chunk_size=8)
    assert one.converged and chunked.converged, (one.message, chunked.message)
    # with kc fixed at 0, kphi stands for K = kc/b + kphi of the true soil
    truth = dict(
        c=TRUE.c, phi=TRUE.phi, kphi=TRUE.kc / 0.11 + TRUE.kphi, kx0=TRUE.kx0, ky0=TRUE.ky0
    )
    for name in free:
        assert one.values[name] == pytest.approx(truth[name], rel=1e-6), name
        assert chunked.values[name] == pytest.approx(one.values[name], rel=1e-8), name
        assert chunked.stderr[name] == pytest.approx(one.stderr[name], rel=1e-6), name
    assert one.cost < 1e-12 and one.n_rows == chunked.n_rows == 24
    # Tolerances, limits and the row count within a 32-row bucket are traced, not
    # compiled in: a fit with other values and 20 rows reuses the compiled fit.
    from fitting import _core  # private on purpose: the compiled fit's cache size

    compiled = _core.fit_core_jit._cache_size()
    shorter = fitting.select(log, slip_min=0.1)
    assert shorter.n_rows == 18
    seen = []
    again = fitting.fit_soil(
        shorter,
        start,
        free,
        {"kc": 0.0},
        opts,
        max_iter=7,
        ftol=1e-8,
        xtol=1e-9,
        gtol=1e-8,
        screen_iter=2,
        absolute_sigma=False,
        progress=lambda it, cost: seen.append(it),
    )
    assert again.n_rows == 18 and again.iterations <= 7
    assert seen == list(range(1, again.iterations + 1))  # every final-stage iteration
    fitting.fit_soil(
        shorter, start, free, {"kc": 0.0}, opts, max_iter=5, progress=lambda it, cost: None
    )  # another callback: no recompile
    assert _core.fit_core_jit._cache_size() == compiled + 1  # only the progress variant


@pytest.mark.slow  # about 25 s: an acceptance check, run by `-m slow` and CI
def test_batch_sequential_and_vmapped_equal_single_fits():
    """lanes=1 (lax.map) and lanes=None (vmap) give what fit_soil gives per log."""
    wheel = tj.Wheel(0.09, 0.11)
    logs = [
        fitting.synthesize(
            TRUE,
            wheel,
            [0.05, 0.2, 0.5, 0.8],
            np.deg2rad([0.0, 10.0, 25.0]),
            [40.0, 70.0],
            noise=0.02,
            seed=s,
            nodes=8,
        )
        for s in range(3)
    ]
    logs[2] = fitting.select(logs[2], slip_min=0.1)  # unequal lengths: padded, masked
    free = ("c", "phi", "kphi", "kx0", "ky0")
    start = TRUE.replace(c=400.0, phi=0.5, kphi=1.5e6, kx0=0.05, ky0=0.01)
    opts = fitting.FitOptions(starts=1, nodes=8, absolute_sigma=True)  # as in the test above
    seq = fitting.fit_soil_batch(logs, start, free, {"kc": 0.0}, opts)
    lock = fitting.fit_soil_batch(logs, start, free, {"kc": 0.0}, opts, lanes=None)
    for lg, a, b in zip(logs, seq, lock, strict=True):
        one = fitting.fit_soil(lg, start, free, {"kc": 0.0}, opts)
        assert a.n_rows == b.n_rows == one.n_rows == lg.n_rows
        assert a.converged and b.converged and one.converged
        for name in free:
            assert a.values[name] == pytest.approx(one.values[name], rel=1e-8), name
            assert b.values[name] == pytest.approx(one.values[name], rel=1e-8), name
            assert a.stderr[name] == pytest.approx(one.stderr[name], rel=1e-6), name
        assert a.iterations == one.iterations  # each log stops at its own convergence


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="threads are CPU-only")
def test_a_batch_on_threads_equals_one_call(monkeypatch):
    """On one CPU device a batch of at least two logs per thread is fitted as equal
    groups, one compiled call per thread, the last group padded with copies of the
    last log: each log's fit is the one-call fit's (the same values, errors and
    iterations)."""
    from fitting import _fit

    groups = []
    real = _fit._fit_in_threads
    monkeypatch.setattr(_fit, "_fit_in_threads", lambda *a: groups.append(a[-1]) or real(*a))
    wheel = tj.Wheel(0.09, 0.11)
    logs = [
        fitting.synthesize(
            TRUE, wheel, [0.05, 0.3, 0.7], np.deg2rad([0.0, 20.0]), [50.0], noise=0.02, seed=s
        )
        for s in range(5)
    ]
    free = ("c", "phi", "kx0")
    opts = fitting.FitOptions(starts=1)
    previous = tj.set_batch_threads(1)
    try:
        one = fitting.fit_soil_batch(logs, TRUE, free, None, opts)
        tj.set_batch_threads(2)
        two = fitting.fit_soil_batch(logs, TRUE, free, None, opts)
    finally:
        tj.set_batch_threads(previous)
    assert groups == [2]
    for a, b in zip(one, two, strict=True):
        assert a.values == b.values and a.stderr == b.stderr
        assert a.iterations == b.iterations and a.n_rows == b.n_rows
