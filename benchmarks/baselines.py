"""Straightforward baselines for benchmarking the terrajax single-wheel model.

Two independent implementations of SPEC.md §2-§5 (no ``terrajax`` import,
no JAX):

``numpy_forces_at_sinkage`` / ``numpy_wheel_forces`` (here)
    Vectorised NumPy over N states, composite fixed-node quadrature in theta.
``scipy_wheel_forces_pointwise`` (`benchmarks.baseline_scipy`)
    A per-point Python loop over ``scipy.integrate.quad`` (epsrel=1e-10) and
    ``scipy.optimize.brentq`` -- the "what one would write first" baseline.

Soil is a dict with keys ``c, phi, kc, kphi, n, kx0, kx1, ky0, ky1, rho, a0,
a1, lam`` (SI, radians); values may be scalars or arrays broadcasting with
the state arrays.  All state inputs broadcast together.

Quadrature of the NumPy version
-------------------------------
[theta_r, theta_f] is split into 4 panels at theta_m (normal-stress kink)
and at the zero crossings of j_x (kinks of tau_x: its second derivative
jumps; braking only, at most two, found by vectorised bisection + Newton
inside the monotone brackets delimited by -+acos(1/kappa)).  When a state
has fewer than two crossings, the spare break points go to the middle of the
rear panel and to theta_f - 25 delta, delta = min(k_x/|j_x'(theta_f)|,
k_y/|j_y'(theta_f)|) the width of the shear boundary layer at theta_f
(capped at the middle of the front panel), so that all 4 panels carry
useful nodes.  On each panel
theta = a + (b - a) S(u) with the quintic smoothstep S(u) = 10u^3 - 15u^4 +
6u^5 and ``nodes`` Gauss-Legendre points in u; this removes the endpoint
power singularities (cos theta - cos theta_f)^n at theta_f and at theta_r
(rear law) and clusters nodes in the thin shear boundary layer at theta_f of
nearly locked wheels.  Total integrand evaluations per force evaluation:
4 * nodes per state.

Sinkage solve: F_z(h) = W by a vectorised Illinois (modified regula falsi)
iteration in u = log(h/r) on g = log(max(F_z, 1e-30 W)/W), bracketed by
h/r in [1e-12, 1 - 1e-12] (g is nearly linear in u, so ~8-12 F_z
evaluations).  F_z < 0 at very small h is possible (locked wheel: cohesive
shear term), the clamp keeps the bracket valid.  States whose load exceeds
F_z(h = r(1 - 1e-12)) return NaN and ``ok = False``.

Accuracy (measured against tests/reference.py, quad epsrel=1e-13, on 240
random states: six SPEC presets, slip in [-1, 1] incl. exactly -1 and 0,
|beta| <= 60 deg incl. 0 and negative, r in [0.05, 0.5] m, b in
[0.05, 0.3] m, loads 1 N .. 0.9 max_load; error = max over F_x, F_y, F_z, T/r
of |numpy - reference| / load, torque divided by r):

=====  ==============  ==========  ============
nodes  evals / state   max error   median error
=====  ==============  ==========  ============
16     64              2.2e-7      1.2e-12
18     72              1.6e-8      2.1e-13
20     80              2.1e-9      5.4e-14
22     88              5.4e-11     2.1e-14
=====  ==============  ==========  ============

The default is ``nodes=22`` (88 integrand evaluations per state and force
evaluation), max error 5.4e-11 of the load, sinkage error <= 2.6e-11 r; with
``nodes=20`` the worst case is 2.1e-9.  The worst states are nearly locked
wheels (s ~ -0.95 .. -0.999) with large |beta|, where the shear boundary
layers of j_x and j_y at theta_f have two different thin widths and only
one gets its own panel.  The sinkage solve takes 7 Illinois iterations
(9 F_z evaluations) for the whole batch in the runs above.  Without the boundary-layer panel
(midpoint instead) 24 nodes only reached 2.5e-9.
"""

import math

import numpy as np

__all__ = [
    "NODES_DEFAULT",
    "numpy_forces_at_sinkage",
    "numpy_wheel_forces",
]

#: Gauss-Legendre nodes per panel (4 panels); max error 5.4e-11 of the load
#: on 240 random states against tests/reference.py (see module docstring).
NODES_DEFAULT = 22

_N_PANELS = 4
_LAYER = 25.0  # boundary-layer panel width in units of delta


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def _smoothstep_rule(nodes):
    """Nodes s in [0, 1] and weights for Int_0^1 f(s) ds via s = S(u)."""
    x, w = np.polynomial.legendre.leggauss(int(nodes))
    u = 0.5 * (x + 1.0)
    w = 0.5 * w
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 - u) * (1.0 - u)
    return s, w * ds


_RULES = {}


def _rule(nodes):
    if nodes not in _RULES:
        _RULES[nodes] = _smoothstep_rule(nodes)
    return _RULES[nodes]


def _soil_arrays(soil, shape):
    return {
        k: np.broadcast_to(np.asarray(soil[k], dtype=float), shape)
        for k in (
            "c",
            "phi",
            "kc",
            "kphi",
            "n",
            "kx0",
            "kx1",
            "ky0",
            "ky1",
            "rho",
            "a0",
            "a1",
            "lam",
        )
    }


def _broadcast(soil, *args):
    arrs = [np.asarray(a, dtype=float) for a in args]
    shape = np.broadcast_shapes(*(a.shape for a in arrs), *(np.shape(soil[k]) for k in soil))
    arrs = [np.broadcast_to(a, shape).ravel() for a in arrs]
    s = {k: v.ravel() for k, v in _soil_arrays(soil, shape).items()}
    return shape, s, arrs


class _State:
    """Per-state constants, flat arrays of shape (N,)."""

    def __init__(self, s, r, b, h, slip, beta, g):
        self.r, self.b, self.h, self.slip, self.beta = r, b, h, slip, beta
        self.g = g
        self.c = s["c"]
        self.tanphi = np.tan(s["phi"])
        self.n = s["n"]
        self.kbek = s["kc"] / b + s["kphi"]
        self.kx = s["kx0"] + s["kx1"] * np.abs(beta)
        self.ky = s["ky0"] + s["ky1"] * np.abs(beta)
        self.rho = s["rho"]
        self.locked = slip <= -1.0
        with np.errstate(divide="ignore"):
            kap = np.where(slip >= 0.0, 1.0 - slip, 1.0 / np.where(self.locked, 1.0, 1.0 + slip))
        self.kappa = np.where(self.locked, 0.0, kap)  # finite placeholder
        self.tanb = np.tan(beta)
        self.sgnb = np.sign(beta)
        self.tf = np.arccos(1.0 - h / r)
        self.tr = -np.arccos(1.0 - s["lam"] * h / r)
        self.tm = (s["a0"] + s["a1"] * slip) * self.tf
        phi = s["phi"]
        xc = np.pi / 4.0 - phi / 2.0
        cotxc = 1.0 / np.tan(xc)
        self.D1 = cotxc + np.tan(xc + phi)
        self.D2 = cotxc + cotxc**2 * np.tan(phi)

    def subset(self, idx):
        new = object.__new__(_State)
        for k, v in self.__dict__.items():
            new.__dict__[k] = v[idx]
        return new

    # j_x and its derivative, flat (N,) or broadcast (N, ...) theta
    def jx(self, t, sl=(Ellipsis,)):
        tf = self.tf[sl]
        return self.r[sl] * (
            (tf - t) - self.kappa[sl] * 2.0 * np.cos(0.5 * (tf + t)) * np.sin(0.5 * (tf - t))
        )

    def djx(self, t):
        return -self.r * (1.0 - self.kappa * np.cos(t))


def _jx_crossings(st):
    """Two break points per state: j_x zero crossings (braking) or, where
    absent, NaN."""
    tr, tf = st.tr, st.tf
    brake = (~st.locked) & (st.kappa > 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        tc = np.where(
            brake, np.arccos(np.minimum(1.0, 1.0 / np.where(brake, st.kappa, 1.0))), np.inf
        )
    # crossing A: j_x increasing on (max(tr, -tc), tc), exists iff tc < tf
    # and j_x(left) < 0.
    la = np.maximum(tr, -tc)
    ra = np.minimum(tc, tf)
    has_a = brake & (tc < tf) & (st.jx(la) < 0.0)
    # crossing B: j_x decreasing on (tr, -tc), exists iff -tc > tr and
    # j_x(tr) > 0 > j_x(-tc).
    lb = tr
    rb = np.where(brake & (-tc > tr), -tc, tr)
    has_b = brake & (-tc > tr) & (st.jx(lb) > 0.0) & (st.jx(rb) < 0.0)

    def solve(lo, hi, has, increasing):
        lo = np.where(has, lo, 0.0)
        hi = np.where(has, hi, 0.0)
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            pos = st.jx(mid) > 0.0
            up = pos if increasing else ~pos  # root lies left of mid
            hi = np.where(up, mid, hi)
            lo = np.where(up, lo, mid)
        x = 0.5 * (lo + hi)
        for _ in range(2):  # polish (derivative nonzero away from +-tc)
            d = st.djx(x)
            step = np.where(d != 0.0, st.jx(x) / np.where(d != 0.0, d, 1.0), 0.0)
            x = np.clip(x - step, lo, hi)
        return np.where(has, x, np.nan)

    return solve(la, ra, has_a, True), solve(lb, rb, has_b, False)


def _panels(st):
    """Break points (N, 5), sorted, from theta_r to theta_f."""
    za, zb = _jx_crossings(st)
    tr, tm, tf = st.tr, st.tm, st.tf
    # Spare break points.  Rear: midpoint of the rear panel.  Front: the
    # start of the shear boundary layer at theta_f, whose width is
    # delta = min(k_x/|j_x'(theta_f)|, k_y/|j_y'(theta_f)|) (thin for nearly
    # locked wheels, kappa >> 1): the panel [theta_f - _LAYER delta,
    # theta_f], capped at half the front panel.
    with np.errstate(divide="ignore", invalid="ignore"):
        djx = np.abs(st.r * (1.0 - st.kappa * np.cos(tf)))
        djy = np.abs(st.r * st.kappa * st.tanb)
        dx = np.where(st.locked | (djx == 0.0), np.inf, st.kx / djx)
        dy = np.where(st.locked | (djy == 0.0), np.inf, st.ky / djy)
    layer = np.minimum(0.5 * (tf - tm), _LAYER * np.minimum(dx, dy))
    z1 = np.where(np.isnan(zb), 0.5 * (tr + tm), zb)
    z2 = np.where(np.isnan(za), tf - layer, za)
    # if both exist keep them; if only one exists, it replaces one midpoint
    pts = np.stack([tr, tm, z1, z2, tf], axis=-1)
    return np.sort(pts, axis=-1)


def _integrands(st, nodes, want=("fx", "fy", "fz", "tq")):
    """Return dict of integrals Int_{theta_r}^{theta_f} (...) dtheta."""
    s_nodes, s_w = _rule(nodes)
    pts = _panels(st)  # (N, 5)
    a = pts[:, :-1, None]  # (N, 4, 1)
    w_pan = (pts[:, 1:] - pts[:, :-1])[:, :, None]
    t = a + w_pan * s_nodes  # (N, 4, M)
    w = w_pan * s_w  # (N, 4, M)
    e = (slice(None), None, None)
    tf, tm, tr = st.tf[e], st.tm[e], st.tr[e]
    r = st.r[e]

    # normal stress (rear: equivalent angle)
    with np.errstate(invalid="ignore", divide="ignore"):
        te = np.where(t >= tm, t, tf - (t - tr) / (tm - tr) * (tf - tm))
    d = r * 2.0 * np.sin(0.5 * (tf + te)) * np.sin(0.5 * (tf - te))
    sig = st.kbek[e] * np.maximum(d, 0.0) ** st.n[e]
    strength = st.c[e] + sig * st.tanphi[e]

    # x shear factor
    jx = st.jx(t, e)
    fx = np.sign(jx) * -np.expm1(-np.abs(jx) / st.kx[e])
    fx = np.where(st.locked[e], np.where(t < tf, -1.0, 0.0), fx)
    tau_x = strength * fx
    cos_t, sin_t = np.cos(t), np.sin(t)
    out = {}
    if "fx" in want:
        out["fx"] = np.sum(w * (tau_x * cos_t - sig * sin_t), axis=(1, 2))
    if "fz" in want:
        out["fz"] = np.sum(w * (tau_x * sin_t + sig * cos_t), axis=(1, 2))
    if "tq" in want:
        out["tq"] = np.sum(w * tau_x, axis=(1, 2))
    if "fy" in want:
        jy = r * st.kappa[e] * (tf - t) * st.tanb[e]
        fy = np.sign(jy) * -np.expm1(-np.abs(jy) / st.ky[e])
        fy = np.where(st.locked[e], np.where(t < tf, st.sgnb[e], 0.0), fy)
        depth = r * 2.0 * np.sin(0.5 * (tf + t)) * np.sin(0.5 * (tf - t))
        rbull = st.D1[e] * (st.c[e] * depth + 0.5 * st.D2[e] * st.rho[e] * st.g[e] * depth * depth)
        ig = r * st.b[e] * strength * fy + st.sgnb[e] * rbull * (r - depth * cos_t)
        out["fy"] = np.sum(w * ig, axis=(1, 2))
    return out


def _forces(st, nodes):
    I = _integrands(st, nodes)
    rb = st.r * st.b
    return dict(
        drawbar_pull=rb * I["fx"],
        side_force=I["fy"],
        normal_force=rb * I["fz"],
        torque=st.r * rb * I["tq"],
        theta_f=st.tf,
        theta_r=st.tr,
        theta_m=st.tm,
        sinkage=st.h,
    )


# ---------------------------------------------------------------------------
# public NumPy API
# ---------------------------------------------------------------------------
def numpy_forces_at_sinkage(
    soil, radius, width, sinkage, slip, slip_angle, gravity=9.80665, nodes=NODES_DEFAULT
):
    """Vectorised forces at prescribed sinkage; inputs broadcast."""
    shape, s, (r, b, h, sl, be, g) = _broadcast(
        soil, radius, width, sinkage, slip, slip_angle, gravity
    )
    st = _State(s, r, b, h, sl, be, g)
    out = _forces(st, nodes)
    return {k: v.reshape(shape) for k, v in out.items()}


def _fz_at(st_base, idx, h, nodes):
    st = st_base.subset(idx)
    st.h = h
    st.tf = np.arccos(1.0 - h / st.r)
    st.tr = -np.arccos(1.0 - st.lam * h / st.r)
    st.tm = (st.a0 + st.a1 * st.slip) * st.tf
    I = _integrands(st, nodes, want=("fz",))
    return st.r * st.b * I["fz"]


def numpy_wheel_forces(
    soil,
    radius,
    width,
    load,
    slip,
    slip_angle,
    gravity=9.80665,
    nodes=NODES_DEFAULT,
    tol=1e-14,
    maxiter=60,
):
    """Vectorised sinkage solve F_z(h) = load, then forces.

    Returns the dict of ``numpy_forces_at_sinkage`` plus ``ok`` (bool) and
    ``iterations``; states whose load exceeds what h < r carries are NaN
    with ok = False."""
    shape, s, (r, b, W, sl, be, g) = _broadcast(
        soil, radius, width, load, slip, slip_angle, gravity
    )
    N = r.size
    st = _State(s, r, b, np.full(N, 0.5) * r, sl, be, g)
    st.lam, st.a0, st.a1 = s["lam"], s["a0"], s["a1"]
    floor = 1e-30

    def G(idx, u):
        fz = _fz_at(st, idx, r[idx] * np.exp(u), nodes)
        return np.log(np.maximum(fz, floor * W[idx]) / W[idx])

    all_idx = np.arange(N)
    ua = np.full(N, math.log(1e-12))
    ub = np.full(N, math.log1p(-1e-12))
    ga = G(all_idx, ua)
    gb = G(all_idx, ub)
    ok = (gb >= 0.0) & (ga <= 0.0) & (W > 0.0)
    u = np.where(ok, ub, np.nan)
    done = ~ok | (gb == 0.0)
    iters = 0
    side = np.zeros(N)  # Illinois bookkeeping
    while iters < maxiter and not done.all():
        iters += 1
        idx = np.nonzero(~done)[0]
        a, b_, fa, fb = ua[idx], ub[idx], ga[idx], gb[idx]
        c = (a * fb - b_ * fa) / (fb - fa)
        c = np.where(
            np.isfinite(c) & (c > np.minimum(a, b_)) & (c < np.maximum(a, b_)), c, 0.5 * (a + b_)
        )
        fc = G(idx, c)
        # keep the bracket: replace the end with the same sign as fc
        same_b = np.sign(fc) == np.sign(fb)
        # Illinois: halve the retained end's value if it is kept twice
        keep_a = same_b
        fa_new = np.where(keep_a & (side[idx] == -1), 0.5 * fa, fa)
        fb_new = np.where(~keep_a & (side[idx] == 1), 0.5 * fb, fb)
        ua[idx] = np.where(keep_a, a, c)
        ub[idx] = np.where(keep_a, c, b_)
        ga[idx] = np.where(keep_a, fa_new, fc)
        gb[idx] = np.where(keep_a, fc, fb_new)
        side[idx] = np.where(keep_a, -1, 1)
        u[idx] = c
        conv = (np.abs(fc) <= tol) | (np.abs(ub[idx] - ua[idx]) <= 1e-16)
        done[idx] = conv
    h = r * np.exp(u)
    st2 = _State(s, r, b, np.where(ok, h, 0.5 * r), sl, be, g)
    out = _forces(st2, nodes)
    out = {k: np.where(ok, v, np.nan).reshape(shape) for k, v in out.items()}
    out["ok"] = ok.reshape(shape)
    out["iterations"] = iters
    return out
