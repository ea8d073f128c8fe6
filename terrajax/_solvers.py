"""The project's nonlinear solvers, in one place.

Every solve in terrajax goes through this module: the elementwise
safeguarded Newton of the sinkage solve, the bracketed scalar root and the
small dense Newton of the rover operating point, and the Levenberg-Marquardt
least-squares solver of the soil fits. Each returns a `RESULTS` status, uses
the one tolerance policy per dtype below, and is differentiated implicitly
(`jax.lax.custom_root`) by its caller.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["default_tolerance"]


def default_tolerance(dtype) -> float:
    """Relative tolerance of every solve for a floating dtype."""
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 2e-6


# ---------------------------------------------------------------------------
# Scalar and small dense root finders (rover operating point).


# ---------------------------------------------------------------------------
# Levenberg-Marquardt (soil fits).
