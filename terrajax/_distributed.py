"""Multi-host start-up and splitting a grid over processes.

Within one process, `terrajax.sweep` already shards a grid over all local
devices (`devices=None`). Across hosts, JAX runs one process per host (or
per GPU); `distributed_initialize` connects them, after which each process
sees the global device list, and `process_slice` hands each process its
share of a coordinate axis, so that N hosts sweep a grid N times faster
with no communication during the sweep (each process writes its own part).
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["distributed_initialize", "process_slice"]


def distributed_initialize(coordinator_address: str | None = None,
                           num_processes: int | None = None,
                           process_id: int | None = None, **kwargs) -> tuple[int, int]:
    """Connect this process to a multi-host JAX job; call before any JAX work.

    Thin wrapper over `jax.distributed.initialize`. On managed clusters
    (SLURM, Open MPI, Cloud TPU, Kubernetes with JAX's env vars) all
    arguments can be omitted and JAX detects them; otherwise pass the same
    `coordinator_address` ("host:port" of process 0) and `num_processes` to
    every process, and each its own `process_id`. Calling it twice is a
    no-op (the second call returns the current layout).

    Args:
        coordinator_address: "host:port" of process 0.
        num_processes: number of processes in the job.
        process_id: this process's rank in [0, num_processes).
        **kwargs: passed to `jax.distributed.initialize` (e.g.
            `local_device_ids`, `initialization_timeout`).

    Returns:
        (process_index, process_count) after initialisation.

    Example:
        >>> # on every host: python my_sweep.py  (SLURM sets the rest)
        >>> import terrajax as tj
        >>> rank, size = tj.distributed_initialize()
        >>> loads = tj.process_slice(np.linspace(10, 80, 4096))
        >>> part = tj.sweep(soil, wheel, load=loads, slip=slips, slip_angle=angles)
        >>> np.save(f"sweep_part{rank}.npy", np.asarray(part.drawbar_pull))
    """
    if not jax.distributed.is_initialized():
        jax.distributed.initialize(coordinator_address=coordinator_address,
                                   num_processes=num_processes, process_id=process_id,
                                   **kwargs)
    return jax.process_index(), jax.process_count()


def process_slice(values, process_index: int | None = None,
                  process_count: int | None = None) -> np.ndarray:
    """This process's contiguous share of a 1-D coordinate array.

    Shares differ in length by at most one and, concatenated in process
    order, give back `values`; with one process it is `values` itself.

    Args:
        values: 1-D array (e.g. the `load` axis of a sweep).
        process_index, process_count: default `jax.process_index()` and
            `jax.process_count()`.
    """
    values = np.asarray(values)
    i = jax.process_index() if process_index is None else int(process_index)
    n = jax.process_count() if process_count is None else int(process_count)
    return np.array_split(values, n)[i]
