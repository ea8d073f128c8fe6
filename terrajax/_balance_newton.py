"""The crossing balance: damped Newton on (slip, body slip angle, yaw differential).

Off the straight climb the steady state solves three equations, the force
balance in the slope plane and the yaw moment about the centre of mass
(`terrajax._force_balance.balance_of`), for the body slip s, the body slip
angle beta_v and the yaw differential eta: `solve_balance` iterates with
`terrajax._solvers.dense_newton` (no derivatives), and
`attach_balance_derivative` re-attaches the solution with `implicit_root`.
The operating point (`terrajax._operating_point`), the crossing limit search
and the traversability map call these.

References:
    G. Ishigami, A. Miwa, K. Nagatani, K. Yoshida, "Terramechanics-based
    analysis on slope traversability for a planetary exploration rover",
    ISTS 2006, §4-§5; SPEC.md §6.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._force_balance import balance_of, placeholder_forces, rover_forces, wheel_kinematics
from ._forces import WheelForces
from ._rover import SLIP_MIN, wheel_loads
from ._solvers import dense_newton, implicit_root

__all__ = [
    "BETA_MAX",
    "ETA_MAX",
    "BalanceSolution",
    "attach_balance_derivative",
    "default_guess",
    "placeholder_balance",
    "solve_balance",
]

#: Largest body slip angle of a steady state, rad (70 deg). The paper's
#: side-force data reach 30 deg; the balance may need more (a rover skidding
#: while it crosses), so the wheel model is extrapolated there; beyond 70 deg
#: the motion is a slide down the slope, not a traverse.
BETA_MAX = math.radians(70.0)

#: Iterate bound of the body slip angle, rad (the steady-state bound is BETA_MAX).
_BETA_ITERATE = 1.3

#: Largest yaw differential |eta| (omega_i = omega (1 + eta y_i / max|y|)): at
#: eta = 1 the wheels of one side stand still.
ETA_MAX = 0.9


def placeholder_balance(x, loads) -> BalanceSolution:
    """A not-converged `BalanceSolution` at x (nothing evaluated) to seed a loop carry."""
    false = jnp.zeros(x.shape[:-1], bool)
    return BalanceSolution(
        x=x,
        converged=false,
        within=false,
        held=jnp.zeros(x.shape, bool),
        loads=loads,
        forces=placeholder_forces(loads.shape, x.dtype),
    )


class BalanceSolution(NamedTuple):
    """Crossing balance from `solve_balance` (no derivatives attached).

    Attributes:
        x: (..., 3) (slip, body slip angle in rad, yaw differential) at the
            last iterate.
        converged: Force and yaw balance met (`balance_tolerance`, or the
            dead band).
        within: every wheel's slip <= s_max, |beta_v| <= BETA_MAX and
            |eta| <= ETA_MAX.
        held: (..., 3) components held by the dead band (beta_v = 0).
        loads: (..., N) wheel loads, N.
        forces: `WheelForces` at x (computed in the iteration: no extra call).
    """

    x: jax.Array
    converged: jax.Array
    within: jax.Array
    held: jax.Array
    loads: jax.Array
    forces: WheelForces


def _balance_fn(soil, rover, slope, heading, nodes, state_only=False):
    """x = (slip, beta_v, eta) -> (`balance_of`, wheel forces); loads fixed.

    `state_only`: differentiable in x only (`rover_forces`), for the iteration.
    """
    loads = wheel_loads(rover, slope, heading)

    def f(x):
        forces = rover_forces(
            soil, rover, loads, x[..., 0], x[..., 1], nodes, x[..., 2], state_only=state_only
        )
        return balance_of(rover, forces, slope, heading), forces

    return f, loads


def default_guess(shape, dtype):
    """Start of the crossing Newton iteration: (slip, beta_v, eta) = (0.1, 0, 0)."""
    return jnp.stack(
        [jnp.full(shape, 0.1, dtype), jnp.zeros(shape, dtype), jnp.zeros(shape, dtype)], -1
    )


def solve_balance(
    soil, rover, slope, heading, s_max, nodes, guess=None, active=None, max_steps: int = 30
) -> BalanceSolution:
    """Damped Newton (`dense_newton`) on (slip, body slip angle, yaw differential).

    Three equations: the force balance in the slope plane and the yaw moment
    about the centre of mass (`balance_of`); no derivatives (see
    `attach_balance_derivative`).

    The side force jumps at beta = 0 (the bulldozing term is sign(beta) R_b),
    so a small lateral demand is met at beta = 0 exactly, like static
    friction: the iterate halves towards beta = 0 instead of crossing it and
    snaps to 0 when close, and there a lateral residual within the bulldozing
    band sum R_b(0+) (measured by a probe at beta = 1e-7 rad) counts as
    balanced. Only a start at beta = 0 takes that probe: the band is where
    the lateral demand is below the bulldozing resistance, which a rising
    slope leaves and does not enter, so an iterate started at beta != 0 (a
    continuation up the slope) does not end in it; one that would is not
    converged, and a start at beta = 0 is the next to try. Steps are at most
    0.15 in slip, 0.15 rad in angle and 0.1 in the yaw differential.
    """
    sg = jax.lax.stop_gradient
    soil, rover = sg(soil), sg(rover)
    slope, heading = sg(jnp.asarray(slope)), sg(jnp.asarray(heading))
    dtype = jnp.result_type(slope, heading, rover.mass, soil.c)
    shape = jnp.broadcast_shapes(jnp.shape(slope), jnp.shape(heading))
    if guess is None:
        guess = default_guess(shape, dtype)
    guess = sg(jnp.broadcast_to(guess, shape + (3,))).astype(dtype)
    f, loads = _balance_fn(soil, rover, slope, heading, nodes, state_only=True)
    probe = guess.at[..., 1].set(1e-7)
    lateral_need = jnp.sin(slope) * jnp.sin(heading)

    def hold(x, r, r_probe):
        # Bulldozing band: the lateral traction at beta = 0+ (0 at beta = 0).
        band = jnp.abs(r_probe[..., 1] + lateral_need) * 0.999
        in_band = (x[..., 1] == 0) & (jnp.abs(r[..., 1]) <= band)
        no = jnp.zeros_like(in_band)
        return jnp.stack([no, in_band, no], -1)

    def project(x_old, x_new):
        # Never step across beta = 0 (the side force jumps there): halve
        # towards it, and snap to 0 when close (then the band test applies).
        b_old, b_new = x_old[..., 1], x_new[..., 1]
        b_new = jnp.where(b_new * b_old < 0, 0.5 * b_old, b_new)
        b_new = jnp.where(jnp.abs(b_new) < 1e-9, 0.0, b_new)
        return x_new.at[..., 1].set(b_new)

    res = dense_newton(
        f,
        guess,
        lower=jnp.asarray([SLIP_MIN, -_BETA_ITERATE, -ETA_MAX], dtype),
        upper=jnp.asarray([1.0, _BETA_ITERATE, ETA_MAX], dtype),
        max_step=(0.15, 0.15, 0.1),
        max_steps=max_steps,
        active=active,
        probe=probe,
        # Only starts at beta_v = 0 take the probe pass (a third of a
        # warm-started map row's passes): an iterate from elsewhere that ends
        # at 0 is not held, so it fails and a start at 0 is tried (the map's
        # and the crossing search's first fallback, default_guess).
        probe_where=guess[..., 1] == 0,
        hold=hold,
        project=project,
        fallback_step=(0.05, 0.0, 0.0),
        aux_init=placeholder_forces(loads.shape, dtype),
    )
    x = res.x
    wslip, _ = wheel_kinematics(rover, x[..., 0], x[..., 1], x[..., 2])
    within = (
        (jnp.max(wslip, -1) <= s_max * (1 + 1e-12))
        & (x[..., 0] <= s_max * (1 + 1e-12))
        & (jnp.abs(x[..., 1]) <= BETA_MAX)
        & (jnp.abs(x[..., 2]) < ETA_MAX)
    )
    return BalanceSolution(
        x=x, converged=res.converged, within=within, held=res.held, loads=loads, forces=res.aux
    )


def _balance_x(x, params, consts, *, nodes):
    """`balance_of` at x = (slip, beta_v, eta): the implicit residual."""
    f, _ = _balance_fn(*params, nodes)
    return f(x)[0]


def attach_balance_derivative(soil, rover, slope, heading, nodes, sol: BalanceSolution):
    """(slip, beta_v, eta) of `sol` with the implicit derivative attached where converged."""
    x = jax.lax.stop_gradient(sol.x)
    # Double where: unconverged elements linearise at a harmless point.
    x_safe = jnp.where(sol.converged[..., None], x, jnp.asarray([0.1, 0.0, 0.0], x.dtype))
    x_imp = implicit_root(
        functools.partial(_balance_x, nodes=nodes),
        x_safe,
        (soil, rover, slope, heading),
        held=sol.held,
    )
    x_out = jnp.where(sol.converged[..., None], x_imp, x)
    return x_out[..., 0], x_out[..., 1], x_out[..., 2]
