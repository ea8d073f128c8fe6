"""`tj.solvers.safeguarded_secant`'s two-phase options on a toy equation.

f(y) = y + y^3 / 10 - c, increasing, with the root y* and the slope
f'(y*) = 1 + 0.3 y*^2 known to rounding (numpy's cubic roots).
"""

import jax
import jax.numpy as jnp
import numpy as np

import terrajax as tj

C = np.array([0.5, -1.0, 2.0, 3.5])


def f(y):
    return y + 0.1 * y**3 - jnp.asarray(C, y.dtype)


def roots():
    return np.array([np.real(np.roots([0.1, 0.0, 1.0, -c])[-1]) for c in C])


def solve(y0, slope0, first_trusted=0.0):
    lo, hi = jnp.full(C.shape, -10.0), jnp.full(C.shape, 10.0)
    return jax.jit(
        lambda y0, s0: tj.solvers.safeguarded_secant(
            f, y0, s0, lo, hi, 1e-4, 32, first_trusted, return_slope=True
        )
    )(jnp.asarray(y0), jnp.asarray(slope0))


def test_returns_the_measured_slope_at_the_root():
    y_star = roots()
    y, converged, pinned, steps, slope, measured = solve(np.zeros(4), np.ones(4))
    assert converged.all() and not pinned.any() and measured.all()
    np.testing.assert_allclose(y, y_star, atol=1e-9)
    # The last secant spans the last two iterates, within ~1e-4 of the root.
    np.testing.assert_allclose(slope, 1 + 0.3 * y_star**2, rtol=1e-3)
    # The default call keeps the four-tuple.
    lo, hi = jnp.full(4, -10.0), jnp.full(4, 10.0)
    assert len(tj.solvers.safeguarded_secant(f, jnp.zeros(4), jnp.ones(4), lo, hi, 1e-4, 32)) == 4


def test_first_step_trusted_on_a_known_slope():
    # From 1e-3 off the root with the exact slope there, one step leaves ~C r^2
    # (C = |f''/2f'| < 0.3 here): trusted below first_trusted, verified otherwise.
    y_star = roots()
    y0 = y_star + 1e-3
    exact = 1 + 0.3 * y0**2
    y, converged, _, steps, _, measured = solve(y0, exact, first_trusted=1e-2)
    assert converged.all() and (np.asarray(steps) == 1).all() and not measured.any()
    np.testing.assert_allclose(y, y_star, atol=1e-6)
    _, converged, _, steps, _, _ = solve(y0, exact)
    assert converged.all() and (np.asarray(steps) >= 2).all()


def test_a_state_does_not_depend_on_its_batch():
    # Done states freeze their iterate, slope and flags while others go on.
    y0 = np.array([0.4, -8.0, 0.4, 9.0])
    out = solve(y0, np.ones(4))
    alone = solve(np.full(4, 0.4), np.ones(4))
    for a, b in zip(out, alone):
        np.testing.assert_array_equal(np.asarray(a)[[0, 2]], np.asarray(b)[[0, 2]])
