"""Fitting the wheel-model extensions (issue 12): free sets, transforms, recovery.

`fitting.default_free` adds the skid fields for logs with braking rows and
lam_s for grousered wheels; every transform kind round-trips and boxed
fields stay in their box; noiseless synthetic logs that can separate them
give back the extension fields.
"""

from __future__ import annotations


import numpy as np
import pytest

import fitting
import terrajax as tj
from fitting import _transforms

TRUE = tj.soils.get("ishigami2006-regolith")


def test_default_free_adds_skid_and_grouser_fields():
    assert fitting.default_free([0.0, 0.5], [0.0]) == fitting.DEFAULT_FREE
    # nominal-zero rows scatter around 0 (CMU: +-0.006): not braking rows
    assert fitting.default_free([-0.005, 0.5], [0.0]) == fitting.DEFAULT_FREE
    assert fitting.default_free([-0.5, 0.5], [0.0]) == fitting.DEFAULT_FREE + (
        "n1_skid",
        "front_bulldozing",
    )
    assert fitting.default_free([0.5], [0.005]) == fitting.DEFAULT_FREE + ("lam_s",)
    # a skid field free: 128 Halton starts, the best 16 polished (docs/fitting.md,
    # "Extensions on real data")
    assert fitting.default_starts(fitting.DEFAULT_FREE + ("lam_s",)) == 4
    assert fitting.default_starts(fitting.default_free([-0.5, 0.5], [0.0])) == 128
    assert fitting.default_plan(("c", "front_bulldozing")) == fitting.StartPlan(
        starts=128, design="halton", screen_iter=12, polish=16
    )
    assert fitting.default_plan(("c", "phi")) == fitting.StartPlan(
        starts=4, design="sign", screen_iter=6, polish=None
    )


def test_every_transform_kind_round_trips():
    """Each kind of parameter transform (log, lin, phi, unit, box, and a1 relative to
    a0) maps a start to transformed space and back unchanged. Freeing a1 raised a
    TypeError here before (its forward map was called without the box argument).
    Private on purpose: the transforms are fitting's internal parameterisation."""

    soil = TRUE.replace(kc=-50.0, front_bulldozing=2.0, a0=0.45, a1=-0.2)
    vals = soil.as_dict()
    free = ("c", "kc", "phi", "a0", "a1", "lam", "front_bulldozing")
    kinds = tuple(_transforms.kind_of(f, vals[f]) for f in free)
    assert set(kinds) == {"log", "lin", "phi", "unit", "a1", "box"}
    boxes = tuple(_transforms.BOUNDS.get(f) if k == "box" else None for f, k in zip(free, kinds))
    spec = _transforms.Spec(free, kinds, boxes)
    scales = [max(abs(vals[f]), 1e3) if k == "lin" else 1.0 for f, k in zip(free, kinds)]
    u = [
        _transforms.inverse(k, vals[f], s, vals["a0"], f, b)
        for f, k, s, b in zip(free, kinds, scales, boxes)
    ]
    back = _transforms.unpack(spec, np.asarray(u), np.asarray(scales), TRUE).as_dict()
    for f in free:
        assert float(back[f]) == pytest.approx(vals[f], rel=1e-12, abs=1e-15), f


def test_boxed_fields_stay_inside_their_physical_box():
    """front_bulldozing is fitted inside (0, 5) by default (a logistic map), any field
    can be boxed by FitOptions.bounds, bounds={} restores the unbounded log map, and a
    bad box is an error naming it. No fit: the transforms alone (jax.grad checks the
    map's slope against its closed form)."""
    import jax

    assert _transforms.kind_of("front_bulldozing", 1.0) == "box"
    assert _transforms.kind_of("front_bulldozing", 1.0, {}) == "log"
    assert _transforms.kind_of("kphi", 1e6, {"kphi": (1e5, 1e8)}) == "box"
    lo, hi = _transforms.BOUNDS["front_bulldozing"]
    assert (lo, hi) == (0.0, 5.0)
    spec = _transforms.Spec(("front_bulldozing",), ("box",), ((lo, hi),))
    base = TRUE.replace(front_bulldozing=0.0)
    for p in (0.5, 2.0, 4.9):
        u = _transforms.inverse("box", p, 1.0, 0.4, "front_bulldozing", (lo, hi))
        back = float(_transforms.physical(spec, np.array([u]), np.ones(1), base)[0])
        assert back == pytest.approx(p, rel=1e-13)
        slope = jax.grad(lambda v: _transforms.physical(spec, v, np.ones(1), base)[0])(
            np.array([u])
        )[0]
        assert float(slope) == pytest.approx((p - lo) * (hi - p) / (hi - lo), rel=1e-12)
    # far outside: every iterate stays in the box; starts on or past a bound move inside
    for u in (-800.0, 800.0):
        v = float(_transforms.physical(spec, np.array([u]), np.ones(1), base)[0])
        assert lo <= v <= hi
    floor = _transforms.BOX_FLOOR
    for p, expect in ((0.0, lo + floor * (hi - lo)), (25.0, hi - floor * (hi - lo))):
        u = _transforms.inverse("box", p, 1.0, 0.4, "front_bulldozing", (lo, hi))
        v = float(_transforms.physical(spec, np.array([u]), np.ones(1), base)[0])
        assert v == pytest.approx(expect, rel=1e-12)
    log = fitting.synthesize(TRUE, tj.Wheel(0.09, 0.11), [0.1, 0.2], [0.0], [40.0])
    with pytest.raises(ValueError, match=r"bounds\['kphi'\] = \(5, 1\): need finite lo < hi"):
        fitting.fit_soil(log, free=("c", "phi"), bounds={"kphi": (5, 1)})
    with pytest.raises(ValueError, match="bounds: unknown soil field 'heap'"):
        fitting.fit_soil(log, free=("c", "phi"), bounds={"heap": (0, 1)})


@pytest.mark.slow  # one fit of 6 parameters: ~1 min on 2 cores
def test_recovery_of_the_extension_fields():
    """A noiseless log that separates them (driving and braking slips, a grousered wheel,
    two loads) recovers n1, skid_transition and lam_s with the paper fields, from a
    start away from the truth, and the default free set includes the new fields."""
    truth = TRUE.replace(n1=0.2, skid_transition=0.6, lam_s=0.5)
    wheel = tj.Wheel(0.09, 0.11, grouser_height=0.01, grouser_count=16)
    slips = np.array([-0.9, -0.6, -0.3, -0.1, 0.1, 0.3, 0.6, 0.8])
    log = fitting.synthesize(truth, wheel, slips, np.deg2rad([0.0, 10.0, 20.0]), [40.0, 70.0])
    assert float(log.wheel.grouser_height) == 0.01
    free = ("phi", "kphi", "kx0", "n1", "skid_transition", "lam_s")
    start = truth.replace(
        phi=truth.phi * 0.8,
        kphi=truth.kphi * 1.5,
        kx0=truth.kx0 * 0.7,
        n1=0.1,
        skid_transition=0.3,
        lam_s=0.8,
    )
    res = fitting.fit_soil(log, initial=start, free=free, starts=1)
    assert res.converged
    for name in free:
        assert float(getattr(res.soil, name)) == pytest.approx(
            float(getattr(truth, name)), rel=1e-4
        ), name


@pytest.mark.slow  # one fit of 5 parameters: ~1 min on 2 cores
def test_recovery_of_the_skid_sinkage_and_front_bulldozing():
    """With the sinkage measured (it separates the heap ratio from the sinkage it
    multiplies), a noiseless log of driving and braking slips recovers n1_skid and
    front_bulldozing with the paper fields from a start away from the truth."""
    truth = TRUE.replace(n1_skid=0.3, front_bulldozing=1.5)
    slips = np.array([-1.0, -0.7, -0.4, -0.15, 0.0, 0.2, 0.5, 0.8])
    log = fitting.synthesize(
        truth,
        tj.Wheel(0.09, 0.11),
        slips,
        np.deg2rad([0.0, 15.0]),
        [40.0, 70.0],
        with_sinkage=True,
    )
    free = ("phi", "kphi", "kx0", "n1_skid", "front_bulldozing")
    start = truth.replace(
        phi=truth.phi * 0.8,
        kphi=truth.kphi * 1.5,
        kx0=truth.kx0 * 0.7,
        n1_skid=0.1,
        front_bulldozing=0.7,
    )
    res = fitting.fit_soil(log, initial=start, free=free, starts=1)
    assert res.converged
    for name in free:
        assert float(getattr(res.soil, name)) == pytest.approx(
            float(getattr(truth, name)), rel=1e-4
        ), name
