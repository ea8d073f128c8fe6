"""The wheel forces at a solved sinkage, differentiated implicitly in one pass.

`wheel_forces` solves F_z(h; p) = W for h, then integrates the forces at h.
Differentiating the two apart (the root by `implicit_root`, then the forces)
linearises the integrals twice in reverse mode: once for the forces, once
for the F_z residual. Here one `custom_jvp` does both: one linearisation of
all the integrals at (p, h) gives dF/dp dp and dF/dh, and
dF = dF/dp dp + dF/dh dh with dh = (dW - dF_z/dp dp)/(dF_z/dh). Measured:
the gradient of a sweep 0.27 -> 0.16 s of CPU time, 2.5x its forward pass,
compiled in 30 % less time (`benchmarks/bench_grad.py`, under load).

References:
    Implicit function theorem; Blondel et al. (2022), "Efficient and
    modular implicit differentiation" (custom JVP rules at a root).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ._contact import contact_integrals
from ._solvers import zero_tangent

__all__ = ["forces_at_root"]


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def forces_at_root(nodes, soil, wheel, load, slip, slip_angle, gravity, sinkage):
    """(force integrals, sinkage) at the solved `sinkage`, differentiated as a root.

    `sinkage` solves F_z(h; p) = W. Its first-order tangent is ignored and
    replaced by the implicit one, dh = (dW - dF_z/dp dp) / (dF_z/dh), computed
    together with the forces' (one linearisation of all the integrals). Pass
    the sinkage with its own implicit derivative (`solve_sinkage`'s
    `implicit_root`): higher derivatives differentiate this rule, and need h's
    dependence on the parameters inside it. The unused first-order tangent
    is dead code to XLA.

    Args:
        nodes: Gauss-Legendre nodes per panel (static).
        soil, wheel: Parameters.
        load: W, N (enters the derivative only).
        slip, slip_angle, gravity: The state (-, rad, m/s^2).
        sinkage: The root h, m.

    Returns:
        (the `contact_integrals` dict, sinkage).
    """
    del load
    out = contact_integrals(soil, wheel, sinkage, slip, slip_angle, gravity, nodes=nodes)
    return out, sinkage


@forces_at_root.defjvp
def _forces_at_root_jvp(nodes, primals, tangents):
    # One linearisation of all the integrals at (p, h), applied to (dp, 0) and
    # (0, 1): reverse mode then transposes one linear map of the force
    # integrals, instead of the forces' and the F_z residual's separately. On
    # rear and front panels concatenated (`concatenate_panels`), whose tangents
    # are faster: forces computed under jvp, grad or jacfwd (a fit's residuals) are the
    # same sums as a plain call's in another order, equal to rounding.
    # Rematerialising the integrals (`jax.checkpoint`, two `jvp`s) made the
    # reverse pass of a sweep's gradient 0.043 -> 0.030 s but forward mode
    # slower: a 20-log fit batch 0.84 -> 1.02 s and its compile 0.5 s longer
    # (session 12, measured): not kept, fits are forward mode.
    soil, wheel, load, slip, slip_angle, gravity, sinkage = primals
    d_soil, d_wheel, d_load, d_slip, d_angle, d_gravity, _ = tangents

    def at(params, h):
        soil_, wheel_, slip_, angle_, gravity_ = params
        return contact_integrals(
            soil_, wheel_, h, slip_, angle_, gravity_, nodes=nodes, concatenate_panels=True
        )

    params = (soil, wheel, slip, slip_angle, gravity)
    zeros = jax.tree_util.tree_map(zero_tangent, params)
    d_params = (d_soil, d_wheel, d_slip, d_angle, d_gravity)
    out, linear = jax.linearize(at, params, sinkage)
    by_params = linear(d_params, jnp.zeros_like(sinkage))
    by_sinkage = linear(zeros, jnp.ones_like(sinkage))
    d_sinkage = (d_load - by_params["normal_force"]) / by_sinkage["normal_force"]
    d_out = {k: by_params[k] + by_sinkage[k] * d_sinkage for k in out}
    return (out, sinkage), (d_out, d_sinkage)
