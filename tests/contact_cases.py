"""Random wheel states and reference comparisons shared by the contact tests.

The accuracy contract's envelope (`random_states`), the reference model's own
copy of the presets (`ref_soil`), and errors scaled as the contract states
them (`scale_errors`). Tolerances: the default level 1e-7 of the load in
float64 and 1e-4 in float32, the reference grade 1e-10.
"""

from __future__ import annotations

import numpy as np

import reference as ref
import terrajax as tj

FORCES = ("drawbar_pull", "side_force", "normal_force", "torque")


REGOLITH = tj.soils.get("ishigami2006-regolith")


PAPER_WHEEL = tj.Wheel(radius=0.09, width=0.11)


DEFAULT_TOL, REFERENCE_TOL, FLOAT32_TOL = 1e-7, 1e-10, 1e-4


def ref_soil(name):
    """The reference's own copy of a preset (typed independently from SPEC §1)."""
    key = {"wong-snow-us": "wong_snow"}.get(name, name.replace("-", "_"))
    return ref.PRESETS[key]


def random_soils(rng, count):
    """Every preset in turn, each third one with a random soil in its place.

    The random soils draw n in [0.5, 1.5] and the other fields around the
    presets' ranges (the reference takes the same dicts).
    """
    soils = [dict(ref_soil(tj.soils.names()[i % len(tj.soils.names())])) for i in range(count)]
    for d in soils[2::3]:
        a1 = rng.uniform(-0.2, 0.2)
        d.update(
            c=rng.uniform(0, 5e3),
            phi=np.radians(rng.uniform(10, 45)),
            kc=rng.uniform(0, 2e4),
            kphi=10 ** rng.uniform(5, 6.3),
            n=rng.uniform(0.5, 1.5),
            kx0=rng.uniform(0.005, 0.05),
            kx1=rng.uniform(0, 0.05),
            ky0=rng.uniform(0.005, 0.05),
            ky1=rng.uniform(0, 0.05),
            rho=rng.uniform(800, 2000),
            a0=rng.uniform(abs(a1) + 0.05, 0.9 - abs(a1)),
            a1=a1,
            lam=rng.uniform(0, 1),
        )
    return soils


def stack(soils):
    return tj.Soil(**{k: np.array([d[k] for d in soils]) for k in soils[0]})


def random_states(rng, count):
    """Random operating points over the envelope of the accuracy contract."""
    soils = random_soils(rng, count)
    slip = rng.uniform(-1, 1, count)
    slip[count // 2 :] = rng.uniform(-1, -0.9, count - count // 2)  # braking to locked
    slip[:6] = [-1.0, -1.0, 0.0, 0.0, 1.0, -0.999]
    beta = np.radians(rng.uniform(-60, 60, count))
    beta[6:9] = 0.0
    radius = rng.uniform(0.05, 0.5, count)
    width = rng.uniform(0.05, 0.3, count)
    return soils, slip, beta, radius, width


def scale_errors(ours, theirs, radius, scale=None):
    """|ours - theirs| / scale per force (torque / radius); scale: the load by default."""
    scale = np.abs(theirs["normal_force"]) if scale is None else scale
    errs = {k: np.abs(np.asarray(getattr(ours, k)) - theirs[k]) / scale for k in FORCES}
    errs["torque"] = errs["torque"] / radius
    return errs


def reference_batch(fn, soils, *args):
    out = [fn(d, *a) for d, *a in zip(soils, *args)]
    return {k: np.array([o[k] for o in out]) for k in out[0]}
