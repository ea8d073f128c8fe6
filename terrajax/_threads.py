"""Both cores for large concrete batches: equal parts, one thread each.

XLA:CPU parallelises each fusion of one call over the cores, but the wheel
kernel is a sequence of small fusions inside loops (blocks of states, the
sinkage solve's steps), and one call scaled 1.41x from one core to two.
Calls of the same compiled kernel on parts of a batch, made at once from
several threads, give each core a whole part: measured in session 13 on the
2-core CPU, `tj.wheel_forces` on 65 536 states 3.5e5 -> 4.6e5 states/s
(one core 2.41e5: 1.92x). JAX releases the GIL while a call runs.

`wheel_forces`, `forces_at_sinkage` (`terrajax._buckets`) and `sweep`
(`terrajax._sweep`) split a batch only when eager (a caller's trace stages
one call), on a CPU, and only into parts of at least
`PARALLEL_MIN_PART_STATES` states, which compile for throughput. Measured:
`sweep` of 200 000 points 3.2e5 -> 4.5e5 points/s (one core 2.4e5).
"""

from __future__ import annotations

import collections
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

import jax

__all__ = [
    "PARALLEL_MIN_PART_STATES",
    "set_batch_threads",
    "batch_threads",
    "usable_cores",
    "cgroup_cpu_quota",
    "in_threads",
]

#: A batch runs in parts only when each part holds at least this many states:
#: twice `LATENCY_MAX_ELEMENTS`, so that no part is compiled for latency (a
#: part at or below it would run the -O0 program of the first calls) and each
#: gains more than the thread costs. Counted in states, not in blocks of the
#: kernel (`CHUNK_STATES`, 4096 before session 15, now 1024).
PARALLEL_MIN_PART_STATES = 8192

_THREADS: list[int | None] = [None]
_POOLS: dict[int, ThreadPoolExecutor] = {}


def usable_cores(cgroup_root: str = "/sys/fs/cgroup") -> int:
    """Cores this process may use: its CPU affinity (`taskset` counts), capped by
    a cgroup CPU quota (a container's `--cpus`), rounded down, at least 1.

    Args:
        cgroup_root: Where the cgroup file systems are mounted (tests point it
            at a fake tree).
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    quota = cgroup_cpu_quota(cgroup_root)
    if quota is not None:
        cores = min(cores, max(1, int(quota)))
    return cores


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return None


def cgroup_cpu_quota(cgroup_root: str = "/sys/fs/cgroup") -> float | None:
    """CPUs' worth of time a cgroup quota allows this process, or None (no quota).

    cgroup v2: ``cpu.max`` ("quota period", or "max period" for none) of the
    process's own cgroup (from ``/proc/self/cgroup``) or of the root seen
    from a container's namespace; cgroup v1: ``cpu.cfs_quota_us`` /
    ``cpu.cfs_period_us`` (quota -1 for none) of the ``cpu`` controller.
    """
    own = {}
    for line in (_read("/proc/self/cgroup") or "").splitlines():
        parts = line.split(":", 2)
        if len(parts) == 3:
            for controller in parts[1].split(",") or [""]:
                own[controller] = parts[2]
    v2 = own.get("", "/")
    for base in (cgroup_root + v2.rstrip("/"), cgroup_root):
        text = _read(os.path.join(base, "cpu.max"))
        if text:
            quota, _, period = text.partition(" ")
            if quota == "max":
                return None
            try:
                return float(quota) / float(period or 100000)
            except ValueError:
                return None
    v1 = own.get("cpu", "/").rstrip("/")
    for mount in ("cpu", "cpu,cpuacct", "cpuacct,cpu"):
        for base in (os.path.join(cgroup_root, mount) + v1, os.path.join(cgroup_root, mount)):
            quota, period = (
                _read(os.path.join(base, name))
                for name in ("cpu.cfs_quota_us", "cpu.cfs_period_us")
            )
            if quota is not None and period is not None:
                try:
                    q, t = float(quota), float(period)
                except ValueError:
                    return None
                return q / t if q > 0 and t > 0 else None
    return None


def set_batch_threads(threads: int | None) -> int | None:
    """How many threads a large concrete batch of `wheel_forces`, `forces_at_sinkage`
    or `sweep` runs on.

    A padded batch of at least ``2 * PARALLEL_MIN_PART_STATES`` states runs in
    equal parts of whole buckets (`terrajax._buckets.BUCKET_STATES`) of at
    least `PARALLEL_MIN_PART_STATES` states, at most `threads` of them, each a
    call of the same compiled kernel from a pool of threads, on a CPU only (a
    sweep: from ``threads * MIN_PART_CHUNKS`` chunks on, a multiple of
    `threads` parts of at most `PART_POINTS` points). Each state's results are those of one call, to
    rounding where a part's shape compiles differently (tested: equal to
    1e-13 relative; a sweep's parts bitwise). Calls traced by a caller's
    `jit`, `grad` or `vmap` are never split. Each part counts as one call of
    its entry point towards the latency tier's `LATENCY_CALLS`.

    Args:
        threads: Threads (>= 1; 1: one call, as before session 13), or None
            (the default: the cores this process may use, `usable_cores`).

    Returns:
        The previous setting (to restore it).

    Raises:
        ValueError: `threads` < 1.
    """
    if threads is not None and int(threads) < 1:
        raise ValueError(f"batch threads must be >= 1 or None, got {threads!r}")
    previous, _THREADS[0] = _THREADS[0], None if threads is None else int(threads)
    return previous


def batch_threads() -> int:
    """The threads a large batch runs on now (`set_batch_threads`); 1 unless the
    default device is a CPU (the parts' gain is XLA:CPU's, measured there only)."""
    device = jax.config.jax_default_device or jax.devices()[0]
    if getattr(device, "platform", device) != "cpu" or jax.config.jax_disable_jit:
        return 1  # not measured off CPUs; under disable_jit each part would run op by op
    return usable_cores() if _THREADS[0] is None else _THREADS[0]


_LOCK = threading.Lock()
_WORKER = threading.local()  # set while a pool thread runs a part


def _pool(workers: int) -> ThreadPoolExecutor:
    with _LOCK:
        if workers not in _POOLS:
            _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="terrajax-part")
        return _POOLS[workers]


# A forked child has the executors but not their threads: it makes its own.
os.register_at_fork(after_in_child=_POOLS.clear)


def in_threads(fn: Callable, items: Iterable, threads: int | None = None) -> Iterator:
    """fn(item) for each item, `threads` at a time (default `batch_threads()`),
    results in order: for calls of compiled programs on parts of a batch. A
    generator: nothing runs until it is iterated.

    Each call runs under the caller's JAX configuration (contexts such as
    `jax.enable_x64` are per thread: without this, the parts of an
    `enable_x64(True)` block ran in float32) and is waited for in its
    thread. At most `threads` results are held before the caller takes
    them, so memory grows with the parts in flight, not with their number.
    """
    threads = batch_threads() if threads is None else int(threads)
    if getattr(_WORKER, "active", False):
        # Called from one of the pool's own threads (fn splitting a batch of its
        # own): waiting there on the same pool could wait forever, so in order.
        for item in items:
            yield jax.block_until_ready(fn(item))
        return
    x64, device = jax.config.jax_enable_x64, jax.config.jax_default_device

    def call(item):
        _WORKER.active = True
        try:
            with jax.enable_x64(x64), jax.default_device(device):
                return jax.block_until_ready(fn(item))
        finally:
            _WORKER.active = False

    pool, pending = _pool(threads), collections.deque()
    for item in items:
        if len(pending) == threads:
            yield pending.popleft().result()
        pending.append(pool.submit(call, item))
    while pending:
        yield pending.popleft().result()
