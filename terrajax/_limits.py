"""Slope limits of a rover (paper §4): mobility, trafficability, tip-over, soil failure.

`max_slope` finds, for one heading, the critical slope angles and returns
the smallest with the criterion that binds (a `Limit`):

* tip-over: the smallest alpha with min_i N_i(alpha) = 0, in closed form;
* trafficability: climbing straight up, the alpha with
  sum_i F_x,i(s_max, N_i(alpha)) = m g sin(alpha) (drawbar pull grows with
  slip in this model, so the largest traction is at s_max);
* mobility: the alpha with max_i T_R,i(s*(alpha), N_i(alpha)) / tau_i = 1,
  s*(alpha) the steady slip;
* soil failure: the alpha where the soil beside some wheel fails under its
  inclined load on the slope, max_i V_i / V_ult,i = 1 at the steady state
  (Vesic's bearing capacity with load- and ground-inclination factors, the
  paper's §4.2 redefinition of the crossing limit; `terrajax._bearing`).

Climbing straight up each is a scalar bracketed root in alpha whose residual
contains the steady-slip root. The two nested searches run as one loop with
one batched wheel-force evaluation per pass (the kernel is traced once: its
compile time dominates); the roots are then re-attached with
`terrajax.solvers.implicit_root`, so `jax.grad` of the returned slope with respect to
every soil and rover field is the implicit-function-theorem derivative.
Crossing a slope (heading != 0 or steering), the limit is found by bisection
on the operating-point classification; the mobility and tip-over angles are
then re-attached implicitly too, the trafficability angle is not.

A soil that cannot carry the rover is not a slope limit: when a wheel's
sinkage solve fails at the limit (`load_exceeds_capacity`, or any other
failure) the slope is NaN, the status says why, and the limit code is
trafficability (the terrain does not bear the vehicle).

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations


from ._climb import max_slope_climbing
from ._contact import DEFAULT_NODES
from ._crossing import max_slope_crossing
from ._jit import jit
from ._operating_point import is_straight
from ._params import Soil, check_finite_array
from ._rover import Rover
from ._slope_result import (
    FAILED,
    LIMITS,
    MOBILITY,
    NONE,
    SOIL_FAILURE,
    TIPOVER,
    TRAFFICABILITY,
    Limit,
    MaxSlope,
    classify_limit,
    torque_bound,
)

__all__ = [
    "max_slope_climbing_jit",
    "FAILED",
    "LIMITS",
    "Limit",
    "MOBILITY",
    "NONE",
    "SOIL_FAILURE",
    "TIPOVER",
    "TRAFFICABILITY",
    "MaxSlope",
    "classify_limit",
    "max_slope",
    "torque_bound",
]


max_slope_climbing_jit = jit(max_slope_climbing, latency_bound=True, static_argnames=("nodes",))
_max_slope_crossing_jit = jit(
    max_slope_crossing, latency_bound=True, static_argnames=("nodes", "steps")
)


def max_slope(
    soil: Soil, rover: Rover, heading=0.0, *, s_max=1.0, nodes: int = DEFAULT_NODES
) -> MaxSlope:
    """Largest slope a rover can hold a steady motion on, and what limits it.

    The criteria of the paper's §4 (SPEC §6): mobility (some wheel's
    resistance torque reaches its motor's limit), trafficability (no steady
    state with slip <= s_max), tip-over (some wheel load reaches zero) and
    soil failure (the soil beside a wheel cannot bear its inclined load on
    the slope: Vesic's bearing capacity, §4.2 of the paper).

    Climbing straight up (heading 0 and no steering, known at trace time) the
    mobility and trafficability angles are implicit roots in alpha (bracketed
    false position, re-attached with `implicit_root`, including the
    steady-slip root inside the mobility residual), the tip-over angle is in
    closed form, so `jax.grad(lambda ...: max_slope(...).slope)` is exact
    with respect to every soil and rover field. Crossing, the limit is
    bracketed by bisection (32 halvings of [0, tip-over angle]) on the
    operating point's classification, warm-starting the Newton iteration
    from the last feasible point; its mobility and tip-over angles carry the
    implicit derivative, the trafficability angle carries none (its
    derivative needs the fold of the force balance; it is returned as a
    constant). Simplification: the yaw moment is not balanced.

    Status is the worst of the parts at the limit. Where a wheel's sinkage
    solve fails there (typically `load_exceeds_capacity`: the soil cannot
    carry the rover) the slope is NaN, the limit is "trafficability" and
    `status` names the failure; the slope is never a number the model
    cannot support.

    Compilation: the first 16 top-level calls run a program compiled for
    latency (about 2x faster to compile, 4-5x slower to run), later ones a
    program compiled for speed; `terrajax.set_compile_mode` fixes either.

    Args:
        soil: `Soil`.
        rover: `Rover`.
        heading: psi, rad, from the uphill direction (scalar).
        s_max: Largest admissible slip (default 1.0).
        nodes: Quadrature nodes per panel (static).

    Returns:
        `MaxSlope`; `.slope` (rad), `.limit` ("mobility", "trafficability",
        "tipover", "soil_failure"), `.status`, `.operating_point` there,
        `.torque_bound`, the critical angle of each criterion
        (`.soil_failure_slope` ...).

    References:
        Ishigami et al. (2006), §4, Table 2; SPEC.md §6.
    """
    check_finite_array("heading", heading)
    if is_straight(rover, heading):
        return max_slope_climbing_jit(soil, rover, s_max, nodes)
    return _max_slope_crossing_jit(soil, rover, heading, s_max, nodes)
