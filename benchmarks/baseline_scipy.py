"""The per-point SciPy baseline: quad + brentq, one wheel state at a time.

The "what one would write first" implementation of SPEC.md §2-§5 (no
``terrajax`` import, no JAX): per state, ``scipy.optimize.brentq`` on the
sinkage of a ``scipy.integrate.quad`` normal force (epsrel 1e-10 by
default), then ``quad`` for every force. Soil is a dict as in
`benchmarks.baselines`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import integrate, optimize

__all__ = ["scipy_wheel_forces_pointwise"]


def _pointwise_forces(soil, r, b, h, s, beta, g, epsrel, fz_only=False):
    c, phi, n = soil["c"], soil["phi"], soil["n"]
    tanphi = math.tan(phi)
    kbek = soil["kc"] / b + soil["kphi"]
    kx = soil["kx0"] + soil["kx1"] * abs(beta)
    ky = soil["ky0"] + soil["ky1"] * abs(beta)
    locked = s <= -1.0
    kap = 1.0 - s if s >= 0.0 else (0.0 if locked else 1.0 / (1.0 + s))
    tf = math.acos(1.0 - h / r)
    tr = -math.acos(1.0 - soil["lam"] * h / r)
    tm = (soil["a0"] + soil["a1"] * s) * tf
    sgnb = (beta > 0) - (beta < 0)
    tanb = math.tan(beta)

    def sigma(t):
        te = t if t >= tm else tf - (t - tr) / (tm - tr) * (tf - tm)
        d = r * (math.cos(te) - math.cos(tf))
        return kbek * d**n if d > 0.0 else 0.0

    def shear(j, k):
        return math.copysign(-math.expm1(-abs(j) / k), j) if j else 0.0

    def jx(t):
        return r * ((tf - t) - kap * (math.sin(tf) - math.sin(t)))

    def tau_x(t):
        f = -1.0 if locked else shear(jx(t), kx)
        return (c + sigma(t) * tanphi) * f

    pts = [tm]
    if not locked and kap > 1.0:
        tc = math.acos(1.0 / kap)
        grid = sorted([tr, tf] + [x for x in (-tc, tc) if tr < x < tf])
        for lo, hi in zip(grid[:-1], grid[1:]):
            if hi < tf and jx(lo) * jx(hi) < 0.0:
                pts.append(optimize.brentq(jx, lo, hi, xtol=1e-14))
    pts = [p for p in pts if tr < p < tf]

    def q(f):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", integrate.IntegrationWarning)
            return integrate.quad(f, tr, tf, points=pts, epsabs=0.0, epsrel=epsrel, limit=100)[0]

    fz = r * b * q(lambda t: tau_x(t) * math.sin(t) + sigma(t) * math.cos(t))
    if fz_only:
        return fz
    fx = r * b * q(lambda t: tau_x(t) * math.cos(t) - sigma(t) * math.sin(t))
    tq = r * r * b * q(tau_x)
    if sgnb == 0:
        fy = 0.0
    else:
        xc = math.pi / 4.0 - phi / 2.0
        cot = 1.0 / math.tan(xc)
        D1 = cot + math.tan(xc + phi)
        D2 = cot + cot * cot * tanphi

        def ig_fy(t):
            if locked:
                fyf = float(sgnb)
            else:
                fyf = shear(r * kap * (tf - t) * tanb, ky)
            depth = r * (math.cos(t) - math.cos(tf))
            rbull = D1 * (c * depth + 0.5 * D2 * soil["rho"] * g * depth**2)
            return r * b * (c + sigma(t) * tanphi) * fyf + sgnb * rbull * (r - depth * math.cos(t))

        fy = q(ig_fy)
    return dict(
        drawbar_pull=fx,
        side_force=fy,
        normal_force=fz,
        torque=tq,
        theta_f=tf,
        theta_r=tr,
        theta_m=tm,
        sinkage=h,
    )


def scipy_wheel_forces_pointwise(
    soil, radius, width, loads, slips, slip_angles, gravity=9.80665, epsrel=1e-10
):
    """Python loop: per state, brentq on h of a quad F_z, then quad forces.

    ``soil``, ``radius``, ``width``, ``gravity`` are scalars (one soil and
    wheel); ``loads``, ``slips``, ``slip_angles`` broadcast to N states.
    Returns a dict of arrays; states that cannot carry their load are NaN."""
    r, b, g = float(radius), float(width), float(gravity)
    W, S, B = np.broadcast_arrays(
        np.asarray(loads, float), np.asarray(slips, float), np.asarray(slip_angles, float)
    )
    keys = (
        "drawbar_pull",
        "side_force",
        "normal_force",
        "torque",
        "theta_f",
        "theta_r",
        "theta_m",
        "sinkage",
    )
    out = {k: np.full(W.shape, np.nan) for k in keys}
    lo, hi = 1e-12 * r, r * (1.0 - 1e-12)
    for i in np.ndindex(W.shape):
        w, s, be = float(W[i]), float(S[i]), float(B[i])

        def f(h):
            return _pointwise_forces(soil, r, b, h, s, be, g, epsrel, fz_only=True) - w

        if f(hi) < 0.0:
            continue
        h = optimize.brentq(f, lo, hi, xtol=1e-13 * r, rtol=1e-13)
        res = _pointwise_forces(soil, r, b, h, s, be, g, epsrel)
        for k in keys:
            out[k][i] = res[k]
    return out
