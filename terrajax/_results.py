"""Solver status codes, returned instead of raising inside traced code."""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["RESULTS", "describe_status"]


class RESULTS(enum.IntEnum):
    """Status of a kernel or solve, stored as an int32 array in results.

    successful: converged, every constraint satisfied.
    max_steps_reached: the iteration budget ran out before the tolerance.
    load_exceeds_capacity: the load is more than the wheel carries with its
        sinkage below the radius (h -> r); the values belong to h ~ r.
    invalid_input: an input was outside its domain (only reachable with traced
        inputs, which cannot be checked before tracing); outputs are NaN.
    no_steady_state: no slip in the allowed range balances the load.
    tipover: a wheel's normal load is <= 0.
    """

    successful = 0
    max_steps_reached = 1
    load_exceeds_capacity = 2
    invalid_input = 3
    no_steady_state = 4
    tipover = 5


def describe_status(status) -> str:
    """Human-readable summary of an array of status codes."""
    codes, counts = np.unique(np.asarray(status), return_counts=True)
    return ", ".join(f"{RESULTS(int(c)).name}: {int(n)}" for c, n in zip(codes, counts))
