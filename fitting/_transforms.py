"""Parameter transforms: the well-scaled, unconstrained space a fit works in.

``log`` for positive moduli (kc, kphi, c, n, shear moduli, rho), a logistic
map of phi onto (0, pi/2) and of a0 and lam onto (0, 1), and
``a1 = min(a0, 1 - a0) tanh(u)``, so that every iterate is a valid soil.
The kind of each free parameter is static (part of the compiled function);
`kc` with a non-positive start is a scaled identity map (some published
soils have kc < 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import terrajax as tj

__all__ = [
    "SOIL_FIELDS",
    "DEFAULT_FREE",
    "Spec",
    "kind_of",
    "inverse",
    "unpack",
    "physical",
    "default_free",
    "BRAKING_SLIP",
    "BRAKING_FREE",
    "BOUNDS",
    "SWITCH_ON_START",
]

SOIL_FIELDS: tuple[str, ...] = tuple(tj.Soil.units())

#: Parameters fitted when `free` is not given.
DEFAULT_FREE: tuple[str, ...] = ("c", "phi", "kc", "kphi", "n", "kx0", "kx1", "ky0", "ky1")

#: Rows with slip below this are braking rows (nominal-zero rows scatter around 0).
BRAKING_SLIP = -0.01

#: Skid fields freed by default for logs with braking rows: skid-sinkage and the
#: front bulldozing that carry the braking resistance of real data (docs/fitting.md,
#: "Extensions on real data"). The Wong-Reece reversal `skid_transition` is freed
#: only by name: on the CMU data it goes to its bound 0.
BRAKING_FREE: tuple[str, ...] = ("n1_skid", "front_bulldozing")


def default_free(slips, grouser_heights) -> tuple[str, ...]:
    """`DEFAULT_FREE`, plus the skid fields `BRAKING_FREE` when braking rows are
    present (slip < `BRAKING_SLIP`) and the grouser ratio lam_s for grousered wheels."""
    extra = ()
    if np.any(np.asarray(slips) < BRAKING_SLIP):
        extra += BRAKING_FREE
    if np.any(np.asarray(grouser_heights) > 0):
        extra += ("lam_s",)
    return DEFAULT_FREE + extra


#: Start value of a field freed from its "off" value 0 (the paper model), where its
#: transform would start it on its floor (`LOG_FLOOR`, `BOX_FLOOR`; for the unit map
#: a slope of 1e-9: the field could not move): a value inside the range the data that
#: need it give (the CMU braking fits: n1_skid 0.4-0.9, front_bulldozing 2-5, on its
#: bound; docs/fitting.md). front_bulldozing 1 is Bekker's bulldozing depth, the sinkage.
SWITCH_ON_START: dict[str, float] = {
    "n1_skid": 0.5,
    "front_bulldozing": 1.0,
    "skid_transition": 0.5,
}

#: Default physical boxes (lower, upper), SI, of fields fitted by a logistic map onto
#: the box (`FitOptions.bounds` replaces them). front_bulldozing: the soil heaped
#: ahead of the wheel is at most 5 sinkages high. Unbounded, a fit without a sinkage
#: column slides along the valley h_b = f_b h = const to h -> 0, f_b -> 1e5
#: (docs/fitting.md, "Extensions on real data"); the box closes that valley.
BOUNDS: dict[str, tuple[float, float]] = {"front_bulldozing": (0.0, 5.0)}

_LOG_FIELDS = (
    "c",
    "kc",
    "kphi",
    "n",
    "kx0",
    "kx1",
    "ky0",
    "ky1",
    "rho",
    "n1",
    "n1_skid",
    "front_bulldozing",
)
#: Smallest start value of a log-transformed field (a zero start has no logarithm).
LOG_FLOOR = dict(
    c=1.0,
    kc=1.0,
    kphi=1.0,
    n=0.05,
    kx0=1e-4,
    kx1=1e-4,
    ky0=1e-4,
    ky1=1e-4,
    rho=1.0,
    n1=0.01,
    n1_skid=0.05,
    front_bulldozing=0.1,
)
#: Smallest start value of a boxed field, as a fraction of its box (a start on a
#: bound has a vanishing logistic slope).
BOX_FLOOR = 0.02
_HALF_PI = 0.5 * math.pi


def kind_of(name: str, value: float, bounds=None) -> str:
    """Transform kind of field `name` whose start value is `value` (SI); `bounds`
    (field -> (lo, hi)) are the boxed fields (default `BOUNDS`)."""
    if name in (BOUNDS if bounds is None else bounds):
        return "box"
    if name in _LOG_FIELDS:
        # kc may legitimately be negative: then a scaled identity map.
        return "log" if (name != "kc" or value > 0) else "lin"
    return {
        "phi": "phi",
        "a0": "unit",
        "lam": "unit",
        "a1": "a1",
        "skid_transition": "unit",
        "lam_s": "unit",
    }[name]


def _forward(kind: str, u, scale, a0, box):
    """Physical value of transformed `u` (traceable); `box` (lo, hi) of a boxed field."""
    if kind == "box":
        lo, hi = box
        return lo + (hi - lo) * jax.nn.sigmoid(u)
    if kind == "log":
        return jnp.exp(u)
    if kind == "lin":
        return u * scale
    if kind == "phi":
        return _HALF_PI * jax.nn.sigmoid(u)
    if kind == "unit":
        return jax.nn.sigmoid(u)
    return jnp.minimum(a0, 1.0 - a0) * jnp.tanh(u)  # a1


def inverse(kind: str, p: float, scale: float, a0: float, name: str, box=None) -> float:
    """Transformed value of the physical value `p` (SI); clipped into range (a boxed
    start at most `BOX_FLOOR` of the box from either bound)."""
    if kind == "box":
        lo, hi = box
        t = (p - lo) / (hi - lo)
        t = min(max(t, BOX_FLOOR), 1.0 - BOX_FLOOR)
        return math.log(t / (1.0 - t))
    if kind == "log":
        return math.log(max(p, LOG_FLOOR[name]))
    if kind == "lin":
        return p / scale
    if kind in ("phi", "unit"):
        t = p / _HALF_PI if kind == "phi" else p
        t = min(max(t, 1e-9), 1.0 - 1e-9)
        return math.log(t / (1.0 - t))
    m = min(a0, 1.0 - a0)
    return math.atanh(min(max(p / m, -1.0 + 1e-9), 1.0 - 1e-9))


class Spec(NamedTuple):
    """Static description of the parameter vector (hashable)."""

    free: tuple[str, ...]
    kinds: tuple[str, ...]
    #: (lo, hi) per free field of kind "box", else None (static: part of the
    #: compiled fit, so a changed box recompiles instead of reusing a stale one).
    boxes: tuple = ()

    def box(self, i: int):
        return self.boxes[i] if self.boxes else None


def unpack(spec: Spec, u, scales, base: tj.Soil) -> tj.Soil:
    """Soil with the free fields taken from the transformed vector `u`."""
    vals = {}
    for i, (name, kind) in enumerate(zip(spec.free, spec.kinds)):
        if kind != "a1":
            vals[name] = _forward(kind, u[i], scales[i], None, spec.box(i))
    a0 = vals.get("a0", base.a0)
    for i, (name, kind) in enumerate(zip(spec.free, spec.kinds)):
        if kind == "a1":
            vals[name] = _forward(kind, u[i], scales[i], a0, None)
    return base.replace(**vals)


def physical(spec: Spec, u, scales, base: tj.Soil):
    """Physical values (SI) of the free fields at `u`, as a (p,) array."""
    soil = unpack(spec, u, scales, base)
    return jnp.stack([jnp.asarray(getattr(soil, n), u.dtype) for n in spec.free])
