"""Start of a fit: the base soil, the free set and its transforms, the starts.

`setup` resolves the initial soil, applies `fixed`, folds kc into
K = kc/b + kphi when one wheel width cannot separate them (warning with an
`IdentifiabilityWarning`), picks each free parameter's transform and builds
the start vectors in transformed space.
"""

from __future__ import annotations

import warnings

import numpy as np

import terrajax as tj

from ._result import IdentifiabilityWarning
from ._design import start_design
from ._transforms import (
    BOUNDS,
    BRAKING_FREE,
    SOIL_FIELDS,
    SWITCH_ON_START,
    Spec,
    inverse,
    kind_of,
)

__all__ = ["resolve_soil", "setup"]

_DEFAULT_INITIAL = "ishigami2006-regolith"


def resolve_soil(soil) -> tj.Soil:
    """The initial soil: a `terrajax.Soil`, a preset name or TOML path, or the default."""
    if soil is None:
        return tj.soils.get(_DEFAULT_INITIAL)
    if isinstance(soil, tj.Soil):
        return soil
    return tj.load_soil(soil)


def setup(initial, free, fixed, widths, starts, bounds=None, design="sign"):
    """Base soil, spec, scales, start vectors and identifiability notes.

    Args:
        initial: Initial soil (see `resolve_soil`).
        free: Soil fields to fit.
        fixed: Field -> value (SI) held fixed.
        widths: Wheel width (m) of every row.
        starts: Number of starts (laid out by `design`) or start soils.
        bounds: Field -> (lo, hi), SI: the fields fitted inside a box
            (default `fitting._transforms.BOUNDS`).
        design: ``"sign"`` or ``"halton"`` (`fitting._design`): the layout of
            a number of starts around the initial soil, where a free field
            that is 0 there and in `SWITCH_ON_START` starts at that value.

    Returns:
        (base soil, Spec, per-parameter scales, (k, p) starts, whether kc was
        folded into kphi, notes).
    """
    base = resolve_soil(initial)
    base = tj.Soil(**{k: float(v) for k, v in base.as_dict().items()})
    fixed = dict(fixed or {})
    for name in list(free) + list(fixed):
        if name not in SOIL_FIELDS:
            raise ValueError(f"unknown soil field {name!r}; fields: {', '.join(SOIL_FIELDS)}")
    if fixed:
        base = base.replace(**{k: float(v) for k, v in fixed.items()})
    free = tuple(f for f in SOIL_FIELDS if f in set(free) and f not in fixed)
    if not free:
        raise ValueError("no free parameters: every requested field is fixed")
    notes: list[str] = []
    combined = False
    unique_w = np.unique(np.asarray(widths, float))
    if "kc" in free and "kphi" in free and unique_w.size == 1:
        b = float(unique_w[0])
        k_eff = float(base.kc) / b + float(base.kphi)
        if k_eff <= 0:
            raise ValueError(f"initial kc/b + kphi = {k_eff!r} <= 0 for width b={b} m")
        base = base.replace(kc=0.0, kphi=k_eff)
        free = tuple(f for f in free if f != "kc")
        combined = True
        msg = (
            f"kc and kphi are not separately identifiable from logs of a single wheel width "
            f"(b = {b} m): only K = kc/b + kphi enters the model. Fitted K as 'kphi_eff' "
            "(the fitted soil has kc = 0, kphi = K, exact for this width only); "
            "fit logs of two or more widths jointly to separate them."
        )
        notes.append(msg)
        warnings.warn(msg, IdentifiabilityWarning, stacklevel=3)  # the caller of fit_soil
    base_vals = {k: float(v) for k, v in base.as_dict().items()}
    bounds = BOUNDS if bounds is None else dict(bounds)
    for name, box in bounds.items():
        if name not in SOIL_FIELDS:
            raise ValueError(f"bounds: unknown soil field {name!r}")
        lo, hi = (float(v) for v in box)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"bounds[{name!r}] = {box!r}: need finite lo < hi")
    kinds = tuple(kind_of(f, base_vals[f], bounds) for f in free)
    scales = np.array(
        [max(abs(base_vals[f]), 1e3) if k == "lin" else 1.0 for f, k in zip(free, kinds)]
    )
    boxes = tuple(
        tuple(float(v) for v in bounds[f]) if k == "box" else None for f, k in zip(free, kinds)
    )
    spec = Spec(free, kinds, boxes)

    def to_u(soil_vals):
        return np.array(
            [
                inverse(k, soil_vals[f], s, soil_vals["a0"], f, box)
                for f, k, s, box in zip(free, kinds, scales, boxes)
            ]
        )

    centre = dict(base_vals)
    for f in free:
        if f in SWITCH_ON_START and centre[f] == 0.0:
            centre[f] = SWITCH_ON_START[f]
    u0 = to_u(centre)
    if isinstance(starts, int):
        if starts < 1:
            raise ValueError(f"starts must be >= 1, got {starts}")
        lead = [i for i, f in enumerate(free) if f in BRAKING_FREE]
        rows_u = list(start_design(u0, starts, design, lead))
    else:
        rows_u = []
        for s in starts:
            s = resolve_soil(s)
            vals = dict({k: float(v) for k, v in s.as_dict().items()}, **dict(fixed))
            if combined:
                vals["kphi"] = vals["kc"] / float(unique_w[0]) + vals["kphi"]
            rows_u.append(to_u(vals))
        if not rows_u:
            raise ValueError("starts is empty")
    return base, spec, scales, np.stack(rows_u), combined, notes
