"""Start designs of a multi-start fit: where, in transformed space, the starts lie.

Two designs, both deterministic and both starting with the initial soil:

* ``"sign"``: the initial soil and copies of it moved half a unit along the
  sign patterns of a Sylvester-Hadamard matrix (a factor ~1.65 on log
  fields): a local spread for smooth cost surfaces (the paper model on
  driving data; 4 starts).
* ``"halton"``: the initial soil and a Halton sequence filling the box of
  half-width `HALTON_HALF_WIDTH` around it, one coordinate per free field (a
  factor e = 2.7 either way on log fields). For rugged cost surfaces, where
  which basin a start falls into decides the answer: the skid fields of a
  log with braking rows (docs/fitting.md, "Extensions on real data"). Many
  starts are screened briefly and only the best few are run to completion
  (`StartPlan.polish`).

`default_plan` says which a fit gets when `FitOptions` leaves it open.

References:
    J. H. Halton, "On the efficiency of certain quasi-random sequences of
    points in evaluating multi-dimensional integrals", Numer. Math. 2, 1960.
    J. J. Sylvester (1867) (the sign matrix).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._transforms import BRAKING_FREE

__all__ = [
    "DESIGNS",
    "HALTON_HALF_WIDTH",
    "StartPlan",
    "DEFAULT_PLAN",
    "BRAKING_PLAN",
    "default_plan",
    "default_starts",
    "halton",
    "start_design",
]

DESIGNS = ("sign", "halton")

#: Half-width of the Halton box in transformed units. On the CMU smooth log with
#: braking rows (rows equal) 128 starts at 1.0 put 1-5 of the 16 best screened
#: starts into the lowest basin (cost 18.7) in each of six designs tried, at 1.25
#: and 1.5 often none (scratch scans of session 13).
HALTON_HALF_WIDTH = 1.0

# Enough bases for every soil field (one Halton coordinate per free field).
_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71)


class StartPlan(NamedTuple):
    """How many starts, laid out how, screened how long, and how many polished.

    Attributes:
        starts: Number of starts (-).
        design: ``"sign"`` or ``"halton"`` (module docstring).
        screen_iter: Levenberg-Marquardt iterations screening each start (-).
        polish: Screened starts run to completion, best screened first
            (``None``: all of them).
    """

    starts: int
    design: str
    screen_iter: int
    polish: int | None


#: Fits without a skid field: the paper model's surface is smooth enough that
#: four nearby starts, each polished, agree (docs/fitting.md).
DEFAULT_PLAN = StartPlan(starts=4, design="sign", screen_iter=6, polish=None)
#: Fits with a skid field free. Sixteen sign starts found the CMU smooth log's
#: lowest basin or not depending on 1e-13 changes in the forces (none of them
#: did since session 11). 128 Halton starts screened for 12 iterations, the 16
#: best polished: the lowest basin among the polished in every design and
#: XLA option set tried (scratch scans of session 13; 2-3 s after compilation).
BRAKING_PLAN = StartPlan(starts=128, design="halton", screen_iter=12, polish=16)


def default_plan(free) -> StartPlan:
    """The `StartPlan` of a fit of the fields `free` that leaves it open:
    `BRAKING_PLAN` when a skid field (`fitting._transforms.BRAKING_FREE`) is
    free, else `DEFAULT_PLAN`."""
    return BRAKING_PLAN if set(BRAKING_FREE) & set(free) else DEFAULT_PLAN


def default_starts(free) -> int:
    """Number of starts of a fit of the fields `free` when none are given
    (`default_plan`): 4, or 128 when a skid field is free."""
    return default_plan(free).starts


def halton(n: int, dim: int) -> np.ndarray:
    """Points 1..n of the Halton sequence in [0, 1)^dim, (n, dim).

    Point 0 (the origin, a corner of the box) is skipped. Bases: the first
    `dim` primes (at most 20).
    """
    if dim > len(_PRIMES):
        raise ValueError(f"halton: at most {len(_PRIMES)} dimensions, got {dim}")
    out = np.zeros((n, dim))
    for j, base in enumerate(_PRIMES[:dim]):
        k = np.arange(1, n + 1)
        f = 1.0
        while np.any(k > 0):  # radical inverse, digit by digit
            f /= base
            out[:, j] += f * (k % base)
            k //= base
    return out


def start_design(u0: np.ndarray, n: int, design: str, lead=()) -> np.ndarray:
    """(n, p) starts in transformed space: `u0` (the initial soil) first.

    Args:
        u0: Initial soil in transformed space, (p,).
        n: Number of starts (>= 1).
        design: ``"sign"`` or ``"halton"``.
        lead: Coordinates given the Halton sequence's lowest bases (2, 3, ...),
            whose points cover their plane best: unscrambled, the high bases'
            first points lie on a few lines. `setup` passes the skid fields
            (on the CMU log with braking 7 of the 16 polished starts then
            reach the lowest basin, against 5 with them last).
    """
    u0 = np.asarray(u0, float)
    p = u0.shape[0]
    if design == "halton":
        order = list(lead) + [i for i in range(p) if i not in set(lead)]
        points = np.empty((n - 1, p))
        points[:, order] = halton(n - 1, p)
        return np.vstack([u0, u0 + HALTON_HALF_WIDTH * (2.0 * points - 1.0)])
    if design != "sign":
        raise ValueError(f"design must be one of {DESIGNS}, got {design!r}")
    # Deterministic spread: sign patterns of a Sylvester-Hadamard matrix, half a
    # unit in transformed space; past the matrix's rows, the same patterns negated.
    size = 1 << max(1, (p - 1).bit_length())
    had = np.array([[1.0]])
    while had.shape[0] < size:
        had = np.block([[had, had], [had, -had]])
    rows = [u0] + [
        u0 + 0.5 * had[(k % (size - 1)) + 1, :p] * (1 if k < size - 1 else -1) for k in range(n - 1)
    ]
    return np.stack(rows)
