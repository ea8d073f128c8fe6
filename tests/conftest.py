"""Test configuration: float64 everywhere (the library never sets this itself)."""

import jax

jax.config.update("jax_enable_x64", True)
