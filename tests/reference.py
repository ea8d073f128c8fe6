"""Independent point-by-point reference for the terrajax single-wheel model.

This module is a *check*, written from ``/work/shared/SPEC.md`` sections 1-5
only (it does not import ``terrajax``).  It evaluates one state at a time in
plain Python floats with ``scipy.integrate.quad`` (epsabs=0, epsrel=1e-13)
and ``scipy.optimize.brentq``, aiming at ~1e-12 relative accuracy, and is
used to validate and benchmark the JAX kernels.

Soil is a plain ``dict`` with keys ``c, phi, kc, kphi, n, kx0, kx1, ky0, ky1,
rho, a0, a1, lam`` (SI units, angles in radians).

Model (SPEC §2-§5), written literally:

* kappa = v_x/(r w) = 1 - s (s >= 0), 1/(1 + s) (s < 0); kappa = inf at s = -1.
* theta_f = acos(1 - h/r), theta_r = -acos(1 - lam h/r),
  theta_m = (a0 + a1 s) theta_f.
* sigma(theta) = (kc/b + kphi) [r (cos theta - cos theta_f)]^n on
  [theta_m, theta_f]; on [theta_r, theta_m) the same law at the equivalent
  angle theta_e = theta_f - (theta - theta_r)/(theta_m - theta_r)
  (theta_f - theta_m).
* j_x = r[(theta_f - theta) - kappa (sin theta_f - sin theta)],
  j_y = r kappa (theta_f - theta) tan(beta).
* tau_i = (c + sigma tan phi) sign(j_i) (1 - exp(-|j_i|/k_i)),
  k_x = kx0 + kx1 |beta|, k_y = ky0 + ky1 |beta|.
* R_b = D1 (c h + 1/2 D2 rho g h^2) at local depth h(theta) = r (cos theta -
  cos theta_f), X_c = pi/4 - phi/2, D1 = cot X_c + tan(X_c + phi),
  D2 = cot X_c + cot^2 X_c tan phi.
* F_x = r b Int(tau_x cos - sigma sin), F_y = Int(r b tau_y + sign(beta) R_b
  (r - h(theta) cos theta)), F_z = r b Int(tau_x sin + sigma cos),
  T = r^2 b Int(tau_x), over [theta_r, theta_f].

Extensions (issue 12; each switched off by its default, written from the
``Soil``/``Wheel`` docstrings, not from the kernel):

* slip-sinkage (Ding et al. 2014): exponent n + n1 |s| (default n1 = 0);
* grousers (Ding et al. 2011): shearing radius r_s = r + lam_s h_g; j_x =
  r_s (theta_0 - theta) - v/omega (sin theta_0 - sin theta) with v/omega =
  kappa r, the shear acts on area r_s b dtheta (tau carries the factor
  r_s/r) and on the torque arm r_s (defaults h_g = 0, lam_s = 1);
* skid reversal (Wong & Reece 1967, Part II), braking only: theta_t =
  theta_f - t s^2 (theta_f - theta_m) with t = skid_transition (default 0).
  Behind theta_t, j_x is measured from theta_t (theta_0 = theta_t above);
  in front, j_x = r kappa [(theta_f - theta) S - (sin theta_f - sin
  theta)], S = (sin theta_f - sin theta_t)/(theta_f - theta_t), which is
  zero at theta_f and theta_t and positive between them (shear forward).
  Locked wheel: the x factor is +1 in front of theta_t, -1 behind it;
* skid-sinkage: braking (s < 0) adds n1_skid (-s) to the exponent (default 0);
* front bulldozing: F_x -= b R_b(h_b) with h_b = front_bulldozing h and R_b
  the side-face law above (default front_bulldozing = 0).

Soil dicts without the extension keys get the defaults.

Numerical choices
-----------------
* Differences such as ``cos(theta) - cos(theta_f)`` and
  ``sin(theta_f) - sin(theta)`` are evaluated with product formulas
  (2 sin((a+b)/2) sin((a-b)/2), ...) so they keep full relative accuracy
  near theta_f, where the stress singularity (theta_f - theta)^n lives.
* Locked wheel, s = -1 (kappa = inf): for theta < theta_f,
  j_x -> -inf, so the x shear factor is exactly -1; j_y -> inf sign(beta),
  so the y factor is exactly sign(beta) (0 at beta = 0).  At theta = theta_f
  both displacements are 0 and the factors are 0 (a set of measure zero).
  No inf arithmetic is performed.
* quad is given break points at theta_m, at every zero crossing of j_x
  inside (theta_r, theta_f) and at +-acos(1/kappa) (extrema of j_x, only
  when kappa > 1).  Zero crossings: j_x' = -r(1 - kappa cos theta), so for
  kappa <= 1 (driving) j_x >= 0 with no crossing; for kappa > 1 (braking)
  j_x is monotone between theta_r, -acos(1/kappa), acos(1/kappa), theta_f
  and each sub-interval with a strict sign change is bracketed with brentq.
  Braking can have 0, 1 or 2 interior crossings (e.g. two when
  -acos(1/kappa) lies inside (theta_r, theta_f) and j_x(-acos(1/kappa)) < 0
  < j_x(theta_r)).  Across a crossing tau_x is C^1 but its second
  derivative jumps, hence the break points.
* The brief asked for brentq ``rtol=4e-16``; scipy refuses rtol below
  ``4*finfo(float).eps`` (8.9e-16), so that value is used
  (with xtol = 1e-15 r).

F_z monotonicity in h (checked numerically)
-------------------------------------------
Scan: 179 sinkages h/r in [1e-9, 1 - 1e-9] (log-spaced, dense at both ends)
x slips {-1, -0.99, -0.9, -0.5, -0.2, 0, 0.2, 0.5, 0.8, 1} x |beta| in
{0, 0.3, 0.6, 1.05} rad x r in {0.05, 0.2, 0.5} m x b in {0.05, 0.3} m, for
the six presets in ``PRESETS``.  normal_force is NOT monotone in h in
general, because the shear term r b Int tau_x sin(theta) is negative in the
rear region (sin theta < 0) and, when braking, in the front, and at small h
it dominates the sigma term (shear ~ c h, sigma term ~ h^(n + 1/2)):

* sandy loam, clayey soil: strictly increasing over all of (0, r).
* regolith, dry sand, lunar: only at s = -1 (locked wheel), F_z < 0 and
  decreasing for h/r <~ 6e-6 (|F_z| < 4e-6 N); increasing elsewhere.
* snow (n = 1.6, smallest kphi): driving, s >= 0.2, F_z < 0 for h/r up to
  ~0.25 (down to -0.82 N at r = 0.05, b = 0.3, s = 1); s = -0.99 has a tiny
  positive bump (<= 0.007 N) before a dip at h/r ~ 0.01; s = -1 as above.

In every case the non-monotone part lies where F_z < 0.007 N, and F_z is
strictly increasing from there up to h = r, so for any load above ~0.01 N
(in particular the >= 1 N loads of the tests) the root of F_z(h) = W is
unique and ``max_load`` (F_z at h = r (1 - 1e-9)) is the largest load the
wheel carries with h < r.  ``sinkage_for_load`` relies only on the sign
change between h = 1e-12 r (F_z < W) and h = r (1 - 1e-12).
"""

import math
import warnings

from scipy import integrate, optimize

__all__ = [
    "kappa",
    "angles",
    "forces_at_sinkage",
    "normal_force",
    "sinkage_for_load",
    "wheel_forces",
    "max_load",
    "PRESETS",
]

_QUAD_KW = dict(epsabs=0.0, epsrel=1e-13, limit=200)
_BRENT_RTOL = 4.0 * 2.220446049250313e-16  # scipy's minimum (4 eps)


def _regolith_extras():
    return dict(kx0=0.036, kx1=0.043, ky0=0.013, ky1=0.020, rho=1600.0, a0=0.40, a1=0.15, lam=0.9)


def _soil(c, phi_deg, kc, kphi, n):
    d = dict(c=c, phi=math.radians(phi_deg), kc=kc, kphi=kphi, n=n)
    d.update(_regolith_extras())
    return d


#: SPEC §1 soil sets (c in Pa, phi in rad).  The Wong / lunar sets carry the
#: ishigami2006 regolith's kx*, ky*, rho, a0, a1, lam.
PRESETS = {
    "ishigami2006_regolith": _soil(800.0, 37.2, 1.37e3, 8.14e5, 1.0),
    "wong_dry_sand": _soil(1040.0, 28.0, 0.99e3, 1528.43e3, 1.1),
    "wong_sandy_loam": _soil(1720.0, 29.0, 5.27e3, 1515.04e3, 0.7),
    "wong_clayey_soil": _soil(4140.0, 13.0, 13.19e3, 692.15e3, 0.5),
    "wong_snow": _soil(1030.0, 19.7, 4.37e3, 196.72e3, 1.6),
    "lunar_nominal": _soil(170.0, 35.0, 1.4e3, 820e3, 1.0),
}


def _sign(x):
    return (x > 0) - (x < 0)


def kappa(slip):
    """Velocity ratio v_x / (r w); math.inf at slip == -1 (locked wheel)."""
    s = float(slip)
    if s >= 0.0:
        return 1.0 - s
    if s <= -1.0:
        return math.inf
    return 1.0 / (1.0 + s)


def angles(soil, radius, sinkage, slip):
    """(theta_f, theta_r, theta_m) of SPEC §3."""
    r, h = float(radius), float(sinkage)
    theta_f = math.acos(1.0 - h / r)
    theta_r = -math.acos(1.0 - soil["lam"] * h / r)
    theta_m = (soil["a0"] + soil["a1"] * slip) * theta_f
    return theta_f, theta_r, theta_m


def _cos_diff(a, b):
    """cos(a) - cos(b), accurate when a ~ b."""
    return 2.0 * math.sin(0.5 * (b + a)) * math.sin(0.5 * (b - a))


def _sin_diff(b, a):
    """sin(b) - sin(a), accurate when a ~ b."""
    return 2.0 * math.cos(0.5 * (b + a)) * math.sin(0.5 * (b - a))


def _shear_factor(j, k):
    """sign(j) (1 - exp(-|j|/k))."""
    if j == 0.0:
        return 0.0
    return math.copysign(-math.expm1(-abs(j) / k), j)


class _Model:
    """All per-state constants and the integrands of one state."""

    def __init__(self, soil, radius, width, sinkage, slip, slip_angle, gravity, grouser_height=0.0):
        self.r = r = float(radius)
        self.b = b = float(width)
        self.h = float(sinkage)
        self.s = float(slip)
        self.beta = beta = float(slip_angle)
        self.g = float(gravity)
        self.c = float(soil["c"])
        self.phi = phi = float(soil["phi"])
        self.tanphi = math.tan(phi)
        self.n = float(soil["n"]) + float(soil.get("n1", 0.0)) * abs(self.s)
        if self.s < 0:  # skid-sinkage
            self.n += float(soil.get("n1_skid", 0.0)) * (-self.s)
        self.hb = float(soil.get("front_bulldozing", 0.0)) * self.h
        self.rho_s = 1.0 + float(soil.get("lam_s", 1.0)) * float(grouser_height) / r
        self.kbek = soil["kc"] / b + soil["kphi"]
        self.kx = soil["kx0"] + soil["kx1"] * abs(beta)
        self.ky = soil["ky0"] + soil["ky1"] * abs(beta)
        self.rho = float(soil["rho"])
        self.kappa = kappa(self.s)
        self.locked = math.isinf(self.kappa)
        self.tanb = math.tan(beta)
        self.sgnb = _sign(beta)
        self.tf, self.tr, self.tm = angles(soil, r, self.h, self.s)
        self.costf = math.cos(self.tf)
        t = float(soil.get("skid_transition", 0.0)) * self.s**2 if self.s < 0 else 0.0
        # theta_0: where the rear zone's j_x starts (theta_t; theta_f without reversal).
        self.t0 = self.tf - t * (self.tf - self.tm)
        self.zone = self.t0 < self.tf  # a front zone (theta_t, theta_f) exists
        if self.zone:
            self.S = _sin_diff(self.tf, self.t0) / (self.tf - self.t0)
        xc = math.pi / 4.0 - phi / 2.0
        cotxc = 1.0 / math.tan(xc)
        self.D1 = cotxc + math.tan(xc + phi)
        self.D2 = cotxc + cotxc**2 * math.tan(phi)

    # --- stresses -------------------------------------------------------
    def sigma(self, t):
        tf, tm, tr = self.tf, self.tm, self.tr
        if t >= tm:
            te = t
        else:  # rear region: equivalent angle
            te = tf - (t - tr) / (tm - tr) * (tf - tm)
        d = self.r * _cos_diff(te, tf)
        if d <= 0.0:
            return 0.0
        return self.kbek * d**self.n

    def jx(self, t):
        """j_x for finite kappa (rear zone: from theta_0 at radius r_s)."""
        if self.zone and t >= self.t0:
            return self.r * self.kappa * ((self.tf - t) * self.S - _sin_diff(self.tf, t))
        return self.r * (self.rho_s * (self.t0 - t) - self.kappa * _sin_diff(self.t0, t))

    def fx(self, t):
        """Shear factor in x: sign(j_x)(1 - exp(-|j_x|/k_x))."""
        if self.locked:
            if self.zone and t > self.t0:
                return 1.0 if t < self.tf else 0.0
            return -1.0 if t < self.t0 else 0.0
        return _shear_factor(self.jx(t), self.kx)

    def fy(self, t):
        if self.sgnb == 0:
            return 0.0
        if self.locked:
            return float(self.sgnb) if t < self.tf else 0.0
        jy = self.r * self.kappa * (self.tf - t) * self.tanb
        return _shear_factor(jy, self.ky)

    def depth(self, t):
        return self.r * _cos_diff(t, self.tf)

    def bulldozing(self, t):
        hh = self.depth(t)
        return self.D1 * (self.c * hh + 0.5 * self.D2 * self.rho * self.g * hh * hh)

    # --- integrands -------------------------------------------------------
    def tau_x(self, t):
        return self.rho_s * (self.c + self.sigma(t) * self.tanphi) * self.fx(t)

    def tau_y(self, t):
        return self.rho_s * (self.c + self.sigma(t) * self.tanphi) * self.fy(t)

    def ig_fx(self, t):
        return self.tau_x(t) * math.cos(t) - self.sigma(t) * math.sin(t)

    def ig_fz(self, t):
        return self.tau_x(t) * math.sin(t) + self.sigma(t) * math.cos(t)

    def ig_fy(self, t):
        bull = self.sgnb * self.bulldozing(t) * (self.r - self.depth(t) * math.cos(t))
        return self.r * self.b * self.tau_y(t) + bull

    # --- break points ----------------------------------------------------
    def jx_roots(self):
        """Zero crossings of j_x in (theta_r, theta_f) and the extrema
        +-acos(1/kappa) inside it."""
        if self.locked or self.kappa <= self.rho_s:
            return [], []
        tc = math.acos(self.rho_s / self.kappa)
        ext = [x for x in (-tc, tc) if self.tr < x < self.t0]
        nodes = [self.tr] + ext + [self.t0]
        roots = []
        for a, b in zip(nodes[:-1], nodes[1:]):
            if b == self.t0:
                continue  # j_x monotone there and j_x(theta_0) = 0
            ja, jb = self.jx(a), self.jx(b)
            if ja == 0.0 and a > self.tr:
                roots.append(a)
            if ja * jb < 0.0:
                roots.append(
                    optimize.brentq(self.jx, a, b, xtol=1e-17, rtol=_BRENT_RTOL, maxiter=500)
                )
        return roots, ext

    def breakpoints(self):
        roots, ext = self.jx_roots()
        pts = [self.tm, self.t0] + roots + ext
        # Near a locked wheel the shear factors saturate in a layer at theta_f
        # (and below theta_t) that can be far thinner than the patch; quad can
        # step over it, so add geometrically graded points (model-agnostic).
        span = self.tf - self.tm
        pts += [self.tf - span * 10.0 ** (-k) for k in range(1, 13)]
        if self.zone:
            pts += [self.t0 + sgn * span * 10.0 ** (-k) for k in range(1, 13) for sgn in (-1, 1)]
        # quad fails on subintervals near rounding width (a j_x root 1e-15 below
        # theta_f reported an error of 6e-3 and was 5.5e-6 off): points within
        # 1e-12 of the patch from an end or from the previous point are dropped.
        tiny = 1e-12 * (self.tf - self.tr)
        kept = [self.tr]
        for p in sorted(p for p in pts if self.tr + tiny < p < self.tf - tiny):
            if p - kept[-1] > tiny:
                kept.append(p)
        return kept[1:]

    def integrate(self, f, pts):
        if self.tf <= self.tr:
            return 0.0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", integrate.IntegrationWarning)
            val, _ = integrate.quad(f, self.tr, self.tf, points=pts if pts else None, **_QUAD_KW)
        return val


def _model(soil, radius, width, sinkage, slip, slip_angle, gravity, grouser_height=0.0):
    return _Model(soil, radius, width, sinkage, slip, slip_angle, gravity, grouser_height)


def normal_force(
    soil, radius, width, sinkage, slip, slip_angle, gravity=9.80665, grouser_height=0.0
):
    """F_z at a given sinkage (one quad)."""
    m = _model(soil, radius, width, sinkage, slip, slip_angle, gravity, grouser_height)
    return m.r * m.b * m.integrate(m.ig_fz, m.breakpoints())


def forces_at_sinkage(
    soil, radius, width, sinkage, slip, slip_angle, gravity=9.80665, grouser_height=0.0
):
    """Wheel forces at a prescribed sinkage (SPEC §5), one state."""
    m = _model(soil, radius, width, sinkage, slip, slip_angle, gravity, grouser_height)
    pts = m.breakpoints()
    rb = m.r * m.b
    fx = rb * m.integrate(m.ig_fx, pts)
    if m.hb > 0:  # front bulldozing: R_b at depth h_b over the width b, against the motion
        fx -= m.b * m.D1 * (m.c * m.hb + 0.5 * m.D2 * m.rho * m.g * m.hb**2)
    fz = rb * m.integrate(m.ig_fz, pts)
    tq = m.rho_s * m.r * rb * m.integrate(m.tau_x, pts)
    fy = 0.0 if m.sgnb == 0 else m.integrate(m.ig_fy, pts)
    return dict(
        drawbar_pull=fx,
        side_force=fy,
        normal_force=fz,
        torque=tq,
        theta_f=m.tf,
        theta_r=m.tr,
        theta_m=m.tm,
        sinkage=float(sinkage),
    )


def _h_bounds(radius):
    r = float(radius)
    return 1e-12 * r, r * (1.0 - 1e-12)


def sinkage_for_load(
    soil, radius, width, load, slip, slip_angle, gravity=9.80665, grouser_height=0.0
):
    """Solve normal_force(h) = load for 0 < h < r with brentq.

    Raises ValueError if the load exceeds what h < r carries (or is not
    positive)."""
    load = float(load)
    if not load > 0.0:
        raise ValueError(f"load must be positive, got {load}")
    lo, hi = _h_bounds(radius)

    def f(h):
        return (
            normal_force(soil, radius, width, h, slip, slip_angle, gravity, grouser_height) - load
        )

    fhi = f(hi)
    if fhi < 0.0:
        raise ValueError(
            f"load {load} N exceeds what the wheel carries with h < r "
            f"({fhi + load} N at h = r(1 - 1e-12))"
        )
    flo = f(lo)
    if flo > 0.0:
        raise ValueError(f"load {load} N below F_z at h = {lo} m")
    if fhi == 0.0:
        return hi
    return optimize.brentq(f, lo, hi, xtol=1e-15 * float(radius), rtol=_BRENT_RTOL, maxiter=500)


def wheel_forces(soil, radius, width, load, slip, slip_angle, gravity=9.80665, grouser_height=0.0):
    """Sinkage solve, then forces_at_sinkage."""
    h = sinkage_for_load(soil, radius, width, load, slip, slip_angle, gravity, grouser_height)
    return forces_at_sinkage(soil, radius, width, h, slip, slip_angle, gravity, grouser_height)


def max_load(soil, radius, width, slip, slip_angle, gravity=9.80665, grouser_height=0.0):
    """Normal force at h = r (1 - 1e-9) (F_z is monotone in h for the SPEC
    presets, see the module docstring)."""
    return normal_force(
        soil, radius, width, float(radius) * (1.0 - 1e-9), slip, slip_angle, gravity, grouser_height
    )
