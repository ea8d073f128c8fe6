"""Large concrete batches in parts on threads (`tj.set_batch_threads`,
`terrajax/_threads.py`): the same results as one call, state by state."""

import jax
import numpy as np
import pytest

import terrajax as tj
from contact_cases import FORCES, PAPER_WHEEL, REGOLITH
from terrajax import _buckets, _sweep, _threads

# Batches run in parts on CPUs only (`tj.batch_threads`).
pytestmark = pytest.mark.skipif(jax.default_backend() != "cpu", reason="parts are CPU-only")


@pytest.fixture
def threads():
    """Restores the process's batch threads after the test."""
    previous = tj.set_batch_threads(None)
    yield tj.set_batch_threads
    tj.set_batch_threads(previous)


def _spy(monkeypatch, module, name):
    calls = []
    real = getattr(module, name)

    def spy(*args, **kwargs):
        calls.append(args[-1] if name == "_run_in_parts" else name)  # parts, or the name
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, spy)
    return calls


def test_large_batches_run_in_parts_with_the_same_results(threads, monkeypatch):
    """A batch of at least two blocks per thread runs in equal parts, one call per
    thread; each state's results are those of one call (to rounding: other part
    sizes are other compiled shapes), a per-state soil field is split with its
    states, and a failing state in a later part is named by its index in the whole
    batch. The parts run under the caller's JAX configuration (contexts are per
    thread): float32 inside an enable_x64(False) block, as one call there."""
    split = _spy(monkeypatch, _buckets, "_run_in_parts")
    rng = np.random.default_rng(12)
    n = 8 * _buckets.BUCKET_STATES + 123  # 9 steps: 2 parts of 5 (10 padded), 3 of 3
    load, slip, beta = rng.uniform(10, 80, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    soil = REGOLITH.replace(c=rng.uniform(500.0, 1500.0, n))
    load[n - 5] = 1e6  # beyond capacity, in the last part
    threads(1)
    one = tj.wheel_forces(soil, PAPER_WHEEL, load, slip, beta, throw=False)
    assert not split
    for k in (2, 3):
        threads(k)
        parts = tj.wheel_forces(soil, PAPER_WHEEL, load, slip, beta, throw=False)
        assert split[-1] == k, split
        for f in FORCES + ("sinkage",):
            np.testing.assert_allclose(getattr(parts, f), getattr(one, f), rtol=1e-13)
        np.testing.assert_array_equal(parts.status, one.status)
    assert np.flatnonzero(np.asarray(one.status)).tolist() == [n - 5]
    with pytest.raises(RuntimeError, match=rf"at index \({n - 5},\); 1 of {n} states"):
        tj.wheel_forces(soil, PAPER_WHEEL, load, slip, beta)
    with jax.enable_x64(False):
        threads(2)
        parts = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, beta, throw=False)
        threads(1)
        single = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, beta, throw=False)
    assert parts.drawbar_pull.dtype == single.drawbar_pull.dtype == np.float32
    np.testing.assert_allclose(parts.drawbar_pull, single.drawbar_pull, rtol=1e-6)
    with pytest.raises(ValueError, match="batch threads must be >= 1 or None, got 0"):
        tj.set_batch_threads(0)


def test_a_traced_batch_is_one_call(threads, monkeypatch):
    """Under a caller's jit a concrete batch is staged as one call, never run in
    parts at trace time (the parts' threads would run outside the trace)."""
    split = _spy(monkeypatch, _buckets, "_run_in_parts")
    threads(2)
    n = 4 * _buckets.BUCKET_STATES
    load, slip = np.full(n, 40.0), np.linspace(-0.9, 0.9, n)

    @jax.jit
    def pull(angle):
        return tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, angle).drawbar_pull

    traced = pull(0.1)
    assert not split
    eager = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, 0.1).drawbar_pull
    assert split
    # Two programs (one call, and bucketed parts) of the same solve. At XLA's
    # default flags they agree to 2e-15 of the load. At the suite's flags (the
    # classic emitters at -O0) XLA can round one fine residual of the composed
    # solve ~1e-9 differently (benchmarks/README.md, Session 19: sinkages 5e-9
    # relative apart in 4 of 4096 braking states), and each solve may then stop
    # anywhere inside its residual tolerance (5e-8 of the load). So both must
    # agree to the default level's contract, 1e-7 of the load, not to rounding.
    np.testing.assert_allclose(traced, eager, rtol=0, atol=1e-7 * 40.0)


def test_a_large_sweep_runs_in_parts_written_in_place(threads, monkeypatch):
    """A sweep of at least two chunks per thread runs as parts of whole chunks,
    the last one ending at the grid's last point; the grid (with a slope axis and
    a point count no chunk divides) equals the one-call sweep bitwise."""
    split = _spy(monkeypatch, _sweep, "_sweep_in_parts")
    coords = dict(
        load=np.linspace(10.0, 80.0, 37),
        slip=np.linspace(-0.9, 0.9, 41),
        slip_angle=np.linspace(0.0, 0.5, 3),
        slope=np.linspace(0.0, 0.3, 3),
    )  # 13 653 points
    threads(1)
    one = tj.sweep(REGOLITH, PAPER_WHEEL, **coords, chunk=1024, devices=1)
    threads(2)
    parts = tj.sweep(REGOLITH, PAPER_WHEEL, **coords, chunk=1024, devices=1)
    assert split == ["_sweep_in_parts"]
    for k in ("drawbar_pull", "side_force", "torque", "sinkage", "status"):
        np.testing.assert_array_equal(getattr(parts, k), getattr(one, k), k)
        assert getattr(parts, k).shape == (37, 41, 3, 3)


def test_parts_inside_parts_run_in_order(threads):
    """`tj.in_threads` called from one of its own pool threads (a part that splits a
    batch of its own) runs that inner work in order instead of waiting on the busy
    pool: every inner batch completes, with the one-call results."""
    threads(2)
    n = 4 * _buckets.BUCKET_STATES
    slip = np.linspace(-0.9, 0.9, n)

    def batch(load):
        return np.asarray(tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, 0.2).drawbar_pull)

    import threading

    outer = []
    worker = threading.Thread(
        target=lambda: outer.extend(tj.in_threads(batch, [30.0, 50.0, 70.0], 2)), daemon=True
    )
    worker.start()
    worker.join(timeout=300)  # a deadlock fails here instead of hanging the suite
    assert not worker.is_alive() and len(outer) == 3
    threads(1)
    for load, got in zip((30.0, 50.0, 70.0), outer, strict=True):
        np.testing.assert_allclose(got, batch(load), rtol=1e-13)


@pytest.mark.parametrize(
    "files, quota",
    [
        ({"cpu.max": "150000 100000"}, 1.5),  # cgroup v2, a container's --cpus=1.5
        ({"cpu.max": "max 100000"}, None),
        ({"cpu/cpu.cfs_quota_us": "300000", "cpu/cpu.cfs_period_us": "100000"}, 3.0),  # v1
        ({"cpu,cpuacct/cpu.cfs_quota_us": "-1", "cpu,cpuacct/cpu.cfs_period_us": "100000"}, None),
        ({}, None),
    ],
)
def test_usable_cores_follow_a_cgroup_quota(tmp_path, files, quota):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text + "\n")
    assert _threads.cgroup_cpu_quota(str(tmp_path)) == quota
    affinity = _threads.usable_cores(str(tmp_path / "none"))
    expected = affinity if quota is None else min(affinity, max(1, int(quota)))
    assert _threads.usable_cores(str(tmp_path)) == expected
