"""Test configuration: float64 everywhere (the library never sets this itself).

The suite is dominated by XLA compilation (every test compiles its own
solvers), so it uses the same fast-compile options as the command-line
application unless XLA_FLAGS is already set; no test asserts a timing.
"""

import os

from terrajax.cli import FAST_COMPILE_FLAGS

os.environ.setdefault("XLA_FLAGS", FAST_COMPILE_FLAGS)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
