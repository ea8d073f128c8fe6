"""The default level's worst errors over many random states of the contract's envelope.

The test suite checks the accuracy contract (1e-7 of the load at
`tj.DEFAULT_NODES`) on 240 + 60 states. This scan draws many more at a
prescribed sinkage, with the suite's generator (`tests/contact_cases.py`:
every preset and random soils, s in [-1, 1] with half near the locked
wheel, |beta| <= 60 deg, r 0.05-0.5 m, h/r log-uniform in [0.003, 0.6]),
and compares the default level with the reference grade
(`tj.REFERENCE_NODES`, within 1e-10 of SciPy's quadrature). Errors are
relative to the largest of |F_x|, |F_y|, |F_z| (the torque's also divided by
the radius), as in `tests/test_contact.py`. The worst states are checked
against the independent SciPy reference (`tests/reference.py`) too, so an
exceedance is not an artefact of the reference grade. docs/model.md ("Known
exceedances") quotes its output:

    PYTHONPATH=.:tests python scripts/envelope_scan.py --states 20000 --seeds 1,2

About 10 s for the two seeds of 20 000 states on a 2-core CPU.

`--roots` draws the slips instead at offsets of 0 to 1e-3 from those that put
a j_x root at theta_r (half the states) or at theta_f (the other half):
windows a few 1e-6 wide in slip, which random slips practically never hit but
a slip sweep or a solve can (a review's scan in session 21 found 1e-6 of the
load there; docs/model.md, "A root next to theta_r").
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

import reference
import terrajax as tj
from contact_cases import FORCES, random_states, stack


#: `--roots`: slip offsets from a root at theta_r or theta_f.
ROOT_OFFSETS = (0.0, 1e-16, 1e-13, 1e-10, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3)


def root_slips(rng, soils, ratio):
    """Braking slips near those that put a j_x root at theta_r (first half) or
    theta_f (second half) at the sinkage ratio h/r, offset by +-`ROOT_OFFSETS`."""
    lam = np.array([d["lam"] for d in soils])
    theta_f, theta_r = np.arccos(1 - ratio), -np.arccos(1 - lam * ratio)
    # j_x(theta) ~ (1 + s)(theta_f - theta) - (sin theta_f - sin theta) when braking.
    at_rear = (np.sin(theta_f) - np.sin(theta_r)) / (theta_f - theta_r)
    q = np.where(np.arange(len(soils)) < len(soils) // 2, at_rear, np.cos(theta_f))
    offset = rng.choice(ROOT_OFFSETS, len(soils)) * rng.choice([-1.0, 1.0], len(soils))
    return np.clip(q - 1 + offset, -1.0, -1e-300)


def scan(seed: int, count: int, worst: int, roots: bool = False) -> None:
    rng = np.random.default_rng(seed)
    soils, slip, beta, radius, width = random_states(rng, count)
    sinkage = radius * np.exp(rng.uniform(np.log(0.003), np.log(0.6), count))
    if roots:
        slip = root_slips(rng, soils, sinkage / radius)
    soil, wheel = stack(soils), tj.Wheel(radius=radius, width=width)
    fine = tj.forces_at_sinkage(soil, wheel, sinkage, slip, beta, nodes=tj.REFERENCE_NODES)
    ours = tj.forces_at_sinkage(soil, wheel, sinkage, slip, beta)
    scale = np.max([np.abs(np.asarray(getattr(fine, k))) for k in FORCES[:3]], axis=0)
    errors = np.max(
        [
            np.abs(np.asarray(getattr(ours, k)) - np.asarray(getattr(fine, k)))
            / scale
            / (radius if k == "torque" else 1.0)
            for k in FORCES
        ],
        axis=0,
    )
    print(
        f"seed {seed}, {count} states: worst {errors.max():.2e}, "
        f"above 1e-7: {(errors > 1e-7).sum()}, above 3e-8: {(errors > 3e-8).sum()}, "
        f"99.9 % {np.quantile(errors, 0.999):.1e}, 99 % {np.quantile(errors, 0.99):.1e}, "
        f"median {np.median(errors):.1e}"
    )
    names = tj.soils.names()
    for i in np.argsort(errors)[::-1][:worst]:
        exact = reference.forces_at_sinkage(
            soils[i], radius[i], width[i], sinkage[i], slip[i], beta[i]
        )
        exact_scale = max(abs(exact[k]) for k in FORCES[:3])
        against_scipy = max(
            abs(float(getattr(ours, k)[i]) - exact[k])
            / exact_scale
            / (radius[i] if k == "torque" else 1.0)
            for k in FORCES
        )
        soil_name = names[i % len(names)] if i % 3 != 2 else "random soil"
        print(
            f"  #{i}: {errors[i]:.1e} (against SciPy {against_scipy:.1e}); {soil_name}, "
            f"n {soils[i]['n']:.2f}, s {slip[i]:+.4f}, beta {np.degrees(beta[i]):+.1f} deg, "
            f"r {radius[i]:.3f} m, h/r {sinkage[i] / radius[i]:.3f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=20000, help="states per seed")
    parser.add_argument("--seeds", default="1,2", help="comma-separated generator seeds")
    parser.add_argument("--worst", type=int, default=4, help="worst states listed per seed")
    parser.add_argument(
        "--roots", action="store_true", help="slips next to a j_x root at theta_r or theta_f"
    )
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    for seed in (int(s) for s in args.seeds.split(",")):
        scan(seed, args.states, args.worst, args.roots)


if __name__ == "__main__":
    main()
