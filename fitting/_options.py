"""`FitOptions`: the settings shared by `fit_soil` and `fit_soil_batch`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import terrajax as tj

from ._design import DESIGNS, default_plan
from ._logio import DOMAIN_MODES

__all__ = ["FitOptions", "resolve_options", "with_plan"]


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How a soil fit runs (everything except the data, start soil and free set).

    Pass one to :func:`fitting.fit_soil` / :func:`fitting.fit_soil_batch` as
    ``options=``, or give any field as a keyword (``fit_soil(log,
    max_iter=40)``); keywords override the fields of ``options``.

    Attributes:
        starts: Number of starts (the initial soil and points of `design`
            around it), explicit start soils (`terrajax.Soil`, preset names or
            TOML paths), or ``None`` (the default): `fitting.default_starts` of
            the free set, 4, or 128 when a skid field is free (its cost surface
            is rugged, docs/fitting.md; 16, each polished, with
            ``screen="lbfgs"``, which screens its starts at once).
        design: Layout of a number of starts in transformed space: ``"sign"``
            (sign patterns, half a unit from the initial soil) or ``"halton"``
            (a Halton sequence filling a box one unit either way); ``None``
            (the default): ``"halton"`` when a skid field is free, else
            ``"sign"``. A free field that is 0 in the initial soil and has a
            typical "on" value (n1_skid 0.5, front_bulldozing 1,
            skid_transition 0.5) is centred there instead.
        screen: Screening optimiser per start: ``"lm"`` (Levenberg-Marquardt,
            starts screened one after another in the same compiled loop) or
            ``"lbfgs"`` (optax L-BFGS, vmapped over starts).
        screen_iter: Screening iterations per start (0: only the first
            start); ``None`` (the default): 6, or 12 when a skid field is free.
        polish: How many of the best screened starts are run to completion
            (at most `max_iter` iterations each); ``None`` (the default): all
            of them, or, when `starts` is left at its default with a skid field
            free, the best 16 of 128. A polished start whose rows all carry
            their load beats one with failing rows; among equals the lowest
            final cost wins. The best start after screening is often not the
            best at the end: on the CMU braking rows the winner was screened
            third of four (docs/fitting.md).
        max_iter: Iteration limit of each polishing Levenberg-Marquardt run
            (a run that converges stops earlier; the CMU fits with the skid
            fields need 130-240).
        ftol: Relative cost-reduction tolerance (-).
        xtol: Relative step tolerance in transformed space (-).
        gtol: Absolute gradient tolerance in transformed space.
        rel_floor: Residual sigma floor as a fraction of load (-), see
            :func:`fitting.residual_scales`.
        absolute_sigma: Trust the sigmas as absolute (no chi-square scaling
            of the covariance).
        gravity: Gravity, m/s^2.
        nodes: Quadrature nodes per panel of the model.
        chunk_size: Rows per chunk (-): the Jacobian is formed and reduced to
            J^T J and J^T r one chunk at a time, so memory grows with the
            chunk, not with the log. Logs up to this length are one chunk.
        out_of_domain: Rows outside the model's domain (|slip angle| >= 90
            deg): ``"drop"`` (default; left out with a
            `fitting.DomainWarning` naming their lines) or ``"error"``
            (ValueError). ``"keep"`` is treated as ``"drop"``: the model is
            undefined there.
        bounds: Field -> (lo, hi), SI: soil fields fitted inside a physical
            box (a logistic map onto it), replacing the default boxes
            (``None``: ``{"front_bulldozing": (0, 5)}``, a heap at most five
            sinkages high). ``{}`` fits every field unboxed (front_bulldozing
            on a log scale, as before); any field may be boxed, e.g.
            ``{"kphi": (1e5, 1e8)}``. A start outside its box is moved inside.
        progress: Optional callback ``progress(iteration, cost)`` called from
            the compiled loop at every final-stage iteration (`fit_soil`
            only).
    """

    starts: int | Sequence[Any] | None = None
    design: str | None = None
    screen: str = "lm"
    screen_iter: int | None = None
    polish: int | None = None
    max_iter: int = 400
    ftol: float = 1e-12
    xtol: float = 1e-11
    gtol: float = 1e-10
    rel_floor: float = 0.02
    absolute_sigma: bool = False
    gravity: float = tj.EARTH
    nodes: int = tj.DEFAULT_NODES
    chunk_size: int = 256
    out_of_domain: str = "drop"
    bounds: Mapping[str, tuple[float, float]] | None = None
    progress: Callable[[int, float], None] | None = None

    def __post_init__(self):
        if self.screen not in ("lm", "lbfgs"):
            raise ValueError(f"screen must be 'lm' or 'lbfgs', got {self.screen!r}")
        if self.design is not None and self.design not in DESIGNS:
            raise ValueError(f"design must be one of {DESIGNS} or None, got {self.design!r}")
        if self.out_of_domain not in DOMAIN_MODES:
            raise ValueError(
                f"out_of_domain must be one of {DOMAIN_MODES}, got {self.out_of_domain!r}"
            )
        if self.polish is not None and int(self.polish) < 1:
            raise ValueError(f"polish must be >= 1, got {self.polish}")
        for name in ("screen_iter", "max_iter"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if int(self.chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size}")
        if not self.rel_floor > 0:
            raise ValueError(f"rel_floor must be > 0, got {self.rel_floor!r}")
        if isinstance(self.starts, int) and self.starts < 1:
            raise ValueError(f"starts must be >= 1, got {self.starts}")

    def replace(self, **changes) -> FitOptions:
        """A copy with the given fields replaced (validated)."""
        return dataclasses.replace(self, **changes)


_FIELDS = frozenset(f.name for f in dataclasses.fields(FitOptions))


def resolve_options(
    options: FitOptions | None, overrides: Mapping[str, Any], func: str
) -> FitOptions:
    """`options` (default `FitOptions()`) with keyword overrides applied.

    Raises:
        TypeError: An override that is not a `FitOptions` field.
    """
    unknown = sorted(set(overrides) - _FIELDS)
    if unknown:
        raise TypeError(
            f"{func}() got unexpected keyword argument(s) {', '.join(unknown)}; "
            f"options are: {', '.join(sorted(_FIELDS))}"
        )
    opts = FitOptions() if options is None else options
    if not isinstance(opts, FitOptions):
        raise TypeError(f"options must be a fitting.FitOptions, got {type(opts).__name__}")
    return opts.replace(**overrides) if overrides else opts


#: Starts of a default plan screened by L-BFGS (`with_plan`).
LBFGS_MAX_STARTS = 16


def with_plan(opts: FitOptions, free) -> FitOptions:
    """`opts` with the start fields it leaves open (``None``) taken from the
    `fitting._design.default_plan` of the free fields `free`; `polish` only
    when `starts` is open too (a user's start count is polished whole). The
    L-BFGS screen runs its starts at once (vmapped: memory grows with them),
    so its plan keeps at most `LBFGS_MAX_STARTS`, each polished."""
    plan = default_plan(free)
    if opts.screen == "lbfgs" and plan.starts > LBFGS_MAX_STARTS:
        plan = plan._replace(starts=LBFGS_MAX_STARTS, polish=None)
    changes = {}
    if opts.starts is None:
        changes["starts"] = plan.starts
        changes["polish"] = plan.polish if opts.polish is None else opts.polish
    if opts.design is None:
        changes["design"] = plan.design
    if opts.screen_iter is None:
        changes["screen_iter"] = plan.screen_iter
    return opts.replace(**changes) if changes else opts
