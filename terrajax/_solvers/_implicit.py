"""Implicit differentiation of a root: the derivative re-attached at the solution."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


__all__ = ["implicit_root", "known_value", "zero_tangent"]


def zero_tangent(x):
    """A zero tangent for `x` (float0 for integer and boolean inputs, as JAX expects)."""
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, dtype=jax.dtypes.float0)


def implicit_root(residual, root, params, consts=(), *, held=None, elementwise=False):
    """Re-attaches d(root)/d(params) at `root`, a root of residual(., params, consts).

    Implicit function theorem: d x = -(dr/dx)^-1 (dr/dp) dp at the root.
    Unlike `jax.lax.custom_root`, which traces the residual and its
    linearisation on every call, the residual here is traced only when a
    derivative is taken (a `jax.custom_jvp` whose primal is the identity):
    a forward solve pays nothing for being differentiable. The rule is
    linear in the tangents, so reverse mode (`grad`) transposes it.

    Args:
        residual: (x, params, consts) -> r, same shape as x. It must not close
            over traced values (pass them in `params` or `consts`).
        root: The root (its own derivative is ignored).
        params: Pytree differentiated through.
        consts: Pytree of non-differentiated arrays (their tangents are ignored).
        held: Optional bool mask like `root` (vector case): components held
            constant (see `dense_newton`); their derivative is zero and the
            others are differentiated with them fixed.
        elementwise: True when every element of `root` is its own scalar root
            (a diagonal Jacobian); otherwise the last axis is the unknown
            vector of a small dense system, batched over the leading axes.

    Returns:
        `root` with the implicit derivative attached; singular elements
        (dr/dx = 0, for example masked ones) get a zero derivative.
    """
    root = jax.lax.stop_gradient(root)
    held = jnp.zeros(jnp.shape(root), bool) if held is None else held
    return _implicit(residual, elementwise, root, params, (consts, held))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _implicit(residual, elementwise, root, params, consts):
    del residual, elementwise, params, consts
    return root


@_implicit.defjvp
def _implicit_jvp(residual, elementwise, primals, tangents):
    # One linearisation of the residual at (root, params), applied to the
    # parameter tangent and to the unit root tangents: the residual (with
    # every solve and kernel inside it) is evaluated once, not once for
    # dr/dp and again for dr/dx (measured: max_slope's gradient compiles in
    # less time, benchmarks/bench_limits.py).
    root, params, (consts, held) = primals
    dparams = tangents[1]
    # The root again through this rule: differentiating the rule (second and
    # higher derivatives) then sees the root move with the parameters. The
    # primal input `root` carries no derivative (it is stop_gradient-ed).
    root = _implicit(residual, elementwise, root, params, (consts, held))
    _, linear = jax.linearize(lambda x, p: residual(x, p, consts), root, params)
    zeros = jax.tree_util.tree_map(zero_tangent, params)
    rhs = linear(jnp.zeros_like(root), dparams)
    if elementwise:
        d = linear(jnp.ones_like(root), zeros)
        ok = d != 0
        return root, jnp.where(ok, -rhs / jnp.where(ok, d, 1.0), 0.0)
    n = root.shape[-1]
    eye = jnp.eye(n, dtype=root.dtype)
    units = jnp.broadcast_to(eye.reshape((n,) + (1,) * (root.ndim - 1) + (n,)), (n,) + root.shape)
    cols = jax.vmap(lambda t: linear(t, zeros))(units)
    jac = jnp.moveaxis(cols, 0, -1)  # jac[..., i, j] = d r_i / d x_j
    # Held components: identity rows and columns, zero right-hand side.
    mask = held[..., :, None] | held[..., None, :]
    jac = jnp.where(mask, eye, jac)
    rhs = jnp.where(held, 0.0, rhs)
    ok = jnp.abs(jnp.linalg.det(jac)) > 1e-300
    sol = jnp.linalg.solve(jnp.where(ok[..., None, None], jac, eye), rhs[..., None])[..., 0]
    return root, jnp.where(ok[..., None], -sol, 0.0)


def known_value(fn, value, *args):
    """fn(*args), whose value is already known (`value`): fn is traced only for derivatives.

    A solver's last iteration has evaluated the function at the solution, but
    without derivatives (its inputs were `stop_gradient`-ed); evaluating it
    again to attach them would put a second copy of fn in every compiled
    program. Here the value is returned as it is, and differentiating gives
    the JVP of fn at `args` (linear in the tangents, so `grad` transposes it).

    Args:
        fn: (*args) -> pytree like `value`. It must not close over traced
            values (pass them in `args`).
        value: fn(*args), computed elsewhere (its own derivative is ignored).
        *args: fn's arguments, differentiated through.

    Returns:
        `value`, with the derivative of fn(*args) attached.
    """
    return _known(fn, jax.lax.stop_gradient(value), args)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _known(fn, value, args):
    del fn, args
    return value


@_known.defjvp
def _known_jvp(fn, primals, tangents):
    value, args = primals
    _, dout = jax.jvp(lambda a: fn(*a), (args,), (tangents[1],))
    return value, dout
