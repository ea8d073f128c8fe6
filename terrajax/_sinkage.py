"""Sinkage from load: solve F_z(h) = W, differentiated implicitly.

The solve iterates on y = log h with the residual
log F_z(e^y) - log W, which is close to linear in y (F_z grows like
h^(n + 1/2)). From a closed-form start (Bekker's rigid wheel extended to
the paper's rear region, within ~20 % in F_z) it runs a safeguarded secant
iteration (values only) in two phases:

1. On a coarse F_z: two panels of 8 nodes, [theta_r, theta_m] and
   [theta_m, theta_f], graded at their singular ends (2 of the fine
   quadrature's 8 rows of nodes; `contact_integrals(..., coarse=True)`).
   F_z, unlike the other forces, hardly sees the thin shear layers and
   j_x kinks that the fine panels resolve: on the benchmark's states it
   agrees with the fine quadrature to 8e-7 at the roots (median 1e-8), on
   the contract's random envelope to 1.3e-2 at worst (median 1.5e-7). Two
   or three evaluations reach its root (steps trusted from |r_prev r| <=
   `COARSE_TRUSTED`^2).
2. On the fine quadrature, from the coarse root, whose residual there is the
   coarse quadrature's error. The first step uses the coarse phase's last
   secant slope (relative error 2.5e-5 at most on the benchmark's states) and
   is trusted from |r| <= 0.02 trusted^2 / `COARSE_SLOPE_ERROR` = 2e-6 where
   that slope was measured by the coarse phase's last step; otherwise, and
   after an untrusted step, the secant of the fine evaluations takes over.
   Usually one evaluation. `solve_sinkage` and the reference grade run it
   on the fine F_z (`fine_root`); `wheel_forces` at the default level, in
   batches of more than a block, runs the same steps on evaluations of all
   four forces, and moves them to the root (`terrajax._moved_root`; the
   coarse phase then carries its four forces, `coarse_root(...,
   with_forces=True)`).

A secant step from residuals r_prev, r leaves ~C |r_prev r| with C ~ 0.02
measured, so a phase stops after applying one from |r_prev r| <=
trusted_residual^2 = rtol / 0.5 (a margin of 25 on C). Every step is
safeguarded by a bracket [lo, hi] updated from the evaluated signs (F_z is
continuous, F_z(0) = 0): a step that leaves the bracket bisects instead. The
physical root is the first crossing F_z = W as the wheel sinks from the
surface; with lo starting at the surface, the safeguarded iteration stays in
the bracket that contains it whenever F_z < W below the start. Measured
(session 15, one core, 1024 states, best of 200 calls): one fine F_z 458 ns
per state, one coarse 141, the solve 1019 (three fine evaluations before:
~1530), `wheel_forces` 1862. An earlier coarse predictor (the
fine panels at 4 nodes each) saved an evaluation but no time: a row of 4
nodes costs what a row of 8 does. The coarse F_z's traced copy makes XLA's
compile of `wheel_forces` 3 % longer (1.46-1.52 -> 1.52-1.54 s); it skips
the fine panels' cuts (+9 % when they were traced and left unused).

Derivatives come from the implicit function theorem at the root,
dh = (dW - dF_z/dp dp)/(dF_z/dh), never from unrolling the iterations.
`solve_sinkage` re-attaches its root with `terrajax.solvers.implicit_root`;
`wheel_forces` differentiates the forces and the sinkage together in one
linearisation of the integrals (`terrajax._root_forces`).

Status is checked on the residual: `successful` means |F_z(h) - W| <= rtol W
at the returned h (rtol per level, `residual_tolerance`), evaluated by the
same quadrature as the forces (so a trusted step that fell short would be
reported, never hidden). A load above what the wheel carries at h -> r gives
`RESULTS.load_exceeds_capacity`; a budget exhausted without meeting the
residual gives `RESULTS.max_steps_reached`.

References:
    M. G. Bekker, "Introduction to Terrain-Vehicle Systems", 1969 (rigid
    wheel sinkage); Ishigami et al. (2006).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._contact import DEFAULT_NODES, REFERENCE_NODES, contact_integrals
from ._laws import stress_exponent
from ._params import Soil, Wheel
from ._results import RESULTS
from ._solvers import implicit_root, quadrature_tolerance, safeguarded_secant

__all__ = [
    "solve_sinkage",
    "residual_tolerance",
    "trusted_residual",
    "CoarseRoot",
    "FORCE_KEYS",
    "RATIO_KEYS",
    "solve_params",
    "coarse_root",
    "fine_root",
    "attach_implicit_derivative",
    "COARSE_SLOPE_ERROR",
    "MAX_STEPS",
]

#: The force integrals the coarse phase can carry (`coarse_root(with_forces=True)`).
FORCE_KEYS = ("drawbar_pull", "side_force", "normal_force", "torque")
#: The forces whose ratios to F_z the coarse phase gives slopes of.
RATIO_KEYS = ("drawbar_pull", "side_force", "torque")
#: Deepest sinkage the solve may use, as a fraction of the radius.
MAX_SINKAGE_RATIO = 1.0 - 1e-6
#: Shallowest: the bracket's lower end (F_z is below any load there).
MIN_SINKAGE_RATIO = 1e-12
#: Evaluations per state and phase at most. Ordinary states take 2-3 coarse
#: and 1 fine; a state whose
#: root sits where F_z is steep and the log residual clamped below it (e.g.
#: braking with a high friction angle, F_z < 0 until h ~ r) bisects, ~40.
MAX_STEPS = 64
#: Residual scale of the coarse iterations (`trusted_residual`'s role): a
#: secant step from |r_prev r| <= COARSE_TRUSTED^2 leaves ~C |r_prev r| <= 2e-7.
COARSE_TRUSTED = 3e-3
#: Relative error of the coarse solve's last secant slope as the fine F_z's,
#: at most (measured: 2.5e-5 on the benchmark's states).
COARSE_SLOPE_ERROR = 1e-3


def residual_tolerance(dtype, nodes: int = DEFAULT_NODES) -> float:
    """Relative residual |F_z - W|/W that a successful sinkage solve meets.

    float64: 5e-8 at the default level (contract 1e-7), 2e-11 at the
    reference grade (nodes >= REFERENCE_NODES); float32: 2e-5. See
    `terrajax.solvers.quadrature_tolerance`.
    """
    return quadrature_tolerance(dtype, reference_grade=nodes >= REFERENCE_NODES)


def trusted_residual(dtype, nodes: int = DEFAULT_NODES) -> float:
    """Residual scale t of the fine iteration: a step is trusted from |r_prev r| <= t^2.

    A secant step from residuals r_prev, r leaves about C |r_prev r| (a
    Newton step C r^2); C is ~0.02 measured over the presets, so
    t^2 = rtol / 0.5 keeps a margin of 25x on C.
    """
    return float(np.sqrt(residual_tolerance(dtype, nodes) / 0.5))


def _closed_form_start(soil, wheel, load, slip):
    """Sinkage from the small-angle closed form of the normal-stress integral.

    Bekker's rigid-wheel formula integrates the front law alone; here the
    rear region is included as the paper maps it (its integral is the front
    region's times (theta_m - theta_r)/(theta_f - theta_m)), with
    cos theta - cos theta_f ~ (theta_f^2 - theta^2)/2, theta_f ~ sqrt(2h/r),
    theta_r ~ -sqrt(2 lam h/r), theta_m = a theta_f, a = a0 + a1 s:

        W = b K r^(n+1) 2^-n (2h/r)^(n+1/2) (1 + sqrt(lam))/(1 - a) I(a, n),
        I(a, n) = int_a^1 (1 - t^2)^n dt,

    I by one-point Gauss-Jacobi (exact for n = 1). Shear is left out: the
    result is within about 20 % in F_z of the model's sinkage on every
    preset but snow (Bekker's formula: 30-60 %).
    """
    r, b = wheel.radius, wheel.width
    n = stress_exponent(soil, slip)  # slip- and skid-sinkage (start only: no gradient)
    modulus = soil.kc / b + soil.kphi
    a = soil.a0 + soil.a1 * slip
    v = (n + 1.0) / (n + 2.0)
    # In logs: per state two logs and an exp instead of five powers (x**y is
    # XLA's dearest elementwise op, ~17 ns).
    log_r, log_rest = jnp.log(r), jnp.log(1.0 - a)
    log_coeff = (
        jnp.log(b * modulus * (1.0 + jnp.sqrt(soil.lam)) / (n + 1.0))
        + (n + 1.0) * log_r
        - n * math.log(2.0)
        + n * log_rest
        + n * jnp.log(2.0 - (1.0 - a) * v)
    )
    h0 = 0.5 * r * jnp.exp((jnp.log(load) - log_coeff) / (n + 0.5))
    return jnp.clip(h0, 1e-9 * r, 0.9 * r)


def _log_residual(params, quad_nodes, coarse=False, with_forces=False):
    """y -> log F_z(e^y) - log W at the parameters `params` (elementwise); with
    `with_forces`, y -> (that, the four force integrals)."""
    soil, wheel, log_load, slip, slip_angle, gravity = params
    tiny = jnp.finfo(jnp.result_type(log_load, wheel.radius, soil.n)).tiny

    def residual(y):
        out = contact_integrals(
            soil,
            wheel,
            jnp.exp(y),
            slip,
            slip_angle,
            gravity,
            nodes=quad_nodes,
            normal_only=not with_forces,
            # One row of nodes per state: XLA then fuses the four sums (1.7x faster).
            concatenate_panels=with_forces,
            coarse=coarse,
        )
        r = jnp.log(jnp.maximum(out["normal_force"], tiny)) - log_load
        if not with_forces:
            return r
        return r, {k: jnp.broadcast_to(out[k], jnp.shape(r)) for k in FORCE_KEYS}

    return residual


class CoarseRoot(NamedTuple):
    """The sinkage solve's first phase, per state (module docstring).

    Attributes:
        y: log h at the coarse F_z's root.
        slope: The last secant slope of log F_z in log h, where `measured`.
        measured: Whether that slope was measured by the last step.
        model_slope: n + 1/2, the start's slope.
        lo, hi: The bounds of log h.
        ratio_slopes: With `coarse_root(..., with_forces=True)`, d(F/F_z)/dlog h
            of each of `RATIO_KEYS` on the coarse quadrature: the secant of the
            last two evaluations (NaN before a second one, or where F_z <= 0).
            Ratios, because F/F_z varies slowly where F itself grows like
            F_z ~ h^(n + 1/2): a secant of F across the coarse phase's last
            step (~0.1 in log h) is the slope of the step's middle, up to 10 %
            off at its end (snow); of F/F_z, 5 % there.
        slopes_at: Where those secants are exact to second order: the middle
            of the two evaluations, log h.
    """

    y: jax.Array
    slope: jax.Array
    measured: jax.Array
    model_slope: jax.Array
    lo: jax.Array
    hi: jax.Array
    ratio_slopes: dict | None = None
    slopes_at: jax.Array | None = None


def solve_params(soil, wheel, load, slip, slip_angle, gravity):
    """The solve's parameters (soil, wheel, log W, s, beta, g), without gradient."""
    return jax.lax.stop_gradient((soil, wheel, jnp.log(load), slip, slip_angle, gravity))


def coarse_root(params, load, with_forces: bool = False) -> CoarseRoot:
    """The coarse F_z's root from the closed-form start.

    Args:
        params: `solve_params`' tuple.
        load: W, N (the start's; no gradient).
        with_forces: evaluate all four forces on the coarse panels and return
            their slopes (static).
    """
    soil, wheel, log_load, slip, slip_angle, _ = params
    dtype = jnp.result_type(log_load, slip, slip_angle, wheel.radius, soil.n)
    y_max = jnp.log(MAX_SINKAGE_RATIO * wheel.radius)
    y_min = jnp.log(MIN_SINKAGE_RATIO * wheel.radius)
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in jax.tree_util.tree_leaves(params)))
    start = _closed_form_start(soil, wheel, jax.lax.stop_gradient(load), slip)
    y0 = jnp.broadcast_to(jnp.log(start), shape).astype(dtype)
    y_lo, y_hi = y_min.astype(dtype), y_max.astype(dtype)
    exponent = soil.n + soil.n1 * jnp.abs(slip)
    slope = jnp.broadcast_to(exponent + 0.5, shape).astype(dtype)
    aux_like = {k: jnp.zeros_like(y0) for k in FORCE_KEYS} if with_forces else None
    y_c, _, _, _, slope_c, measured, *pairs = safeguarded_secant(
        _log_residual(params, DEFAULT_NODES, coarse=True, with_forces=with_forces),
        y0,
        slope,
        y_lo,
        y_hi,
        COARSE_TRUSTED,
        MAX_STEPS,
        return_slope=True,
        aux_like=aux_like,
    )
    ratio_slopes = slopes_at = None
    if with_forces:
        y_a, f_a, y_b, f_b = pairs
        usable = (y_b != y_a) & (f_a["normal_force"] > 0) & (f_b["normal_force"] > 0)
        step = jnp.where(usable, y_b - y_a, 1.0)

        def ratio(f, k):
            return f[k] / jnp.where(usable, f["normal_force"], 1.0)

        ratio_slopes = {
            k: jnp.where(usable, (ratio(f_b, k) - ratio(f_a, k)) / step, jnp.nan)
            for k in RATIO_KEYS
        }
        slopes_at = 0.5 * (y_a + y_b)
    return CoarseRoot(y_c, slope_c, measured, slope, y_lo, y_hi, ratio_slopes, slopes_at)


def fine_root(params, coarse: CoarseRoot, nodes):
    """(log h, status, steps) of the fine phase from the coarse root (module docstring)."""
    dtype = jnp.result_type(coarse.y)
    trusted = trusted_residual(dtype, nodes)
    # A secant step on a slope of relative error e leaves ~e |r|: trusted from
    # e |r| <= 0.02 trusted^2 (the margin of `trusted_residual`), where the
    # coarse solve's last step measured its slope.
    first_trusted = jnp.where(coarse.measured, 0.02 * trusted * trusted / COARSE_SLOPE_ERROR, 0.0)
    y_star, converged, pinned, steps = safeguarded_secant(
        _log_residual(params, nodes),
        coarse.y,
        jnp.where(coarse.measured, coarse.slope, coarse.model_slope),
        coarse.lo,
        coarse.hi,
        trusted,
        MAX_STEPS,
        first_trusted,
    )
    status = jnp.where(
        pinned,
        RESULTS.load_exceeds_capacity,
        jnp.where(converged, RESULTS.successful, RESULTS.max_steps_reached),
    )
    return y_star, status.astype(jnp.int32), steps


def attach_implicit_derivative(y_star, soil, wheel, load, slip, slip_angle, gravity, nodes):
    """h = exp(y_star) with the implicit derivative of F_z(h) = W (`implicit_root`)."""
    # The residual is traced only when a derivative is taken (`implicit_root`;
    # `jax.lax.custom_root` traced it and its linearisation on every call:
    # ~40 % of tracing `wheel_forces`). One state, one sinkage: elementwise.
    params = (soil, wheel, jnp.log(load), slip, slip_angle, gravity)
    y = implicit_root(lambda y, p, _: _log_residual(p, nodes)(y), y_star, params, elementwise=True)
    return jnp.exp(y)


def solve_sinkage(
    soil: Soil, wheel: Wheel, load, slip, slip_angle, gravity=9.80665, *, nodes: int = DEFAULT_NODES
):
    """Sinkage h (m) carrying `load`, with status; elementwise, no validation.

    Args:
        soil, wheel: Parameters (fields broadcast with the states).
        load: W, N (> 0).
        slip: s in [-1, 1].
        slip_angle: beta, rad.
        gravity: m/s^2.
        nodes: Gauss-Legendre nodes per panel of the final quadrature.

    Returns:
        (sinkage, status, num_steps): arrays of the broadcast state shape
        (num_steps counts the fine-quadrature evaluations);
        status is `load_exceeds_capacity` or `max_steps_reached` where the
        solve failed, else `successful` pending the residual check that
        `wheel_forces` makes with the final forces.
    """
    params = solve_params(soil, wheel, load, slip, slip_angle, gravity)
    y_star, status, steps = fine_root(params, coarse_root(params, load), nodes)
    h = attach_implicit_derivative(y_star, soil, wheel, load, slip, slip_angle, gravity, nodes)
    return h, status, steps
