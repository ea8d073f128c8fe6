"""`jax.jit` with the XLA options of terrajax's compiled entry points.

The options are per compiled function (`jax.jit(..., compiler_options=)`),
never process-wide: a user's own `jax.jit` is untouched.

Why. XLA:CPU (jaxlib 0.10) hands reductions to YNNPACK fusions. A YNN
fusion takes only plain arithmetic from its producers, so in the contact
quadrature every (state, panel, node) array that reaches the node sum
through a polynomial, a log or an exp is written to memory first (9 such
arrays per F_z evaluation); without YNN fusions XLA's own loop fusions
absorb them (4 remain). Measured on 16 384 benchmark states of
`wheel_forces` (2-core CPU, `time.process_time`, candidates alternated in
one process): 19.5 -> 17.8 us of CPU time per state, results equal to
3e-15 of the load, and the compile no slower.

The option exists from jaxlib 0.10 on (it is an experimental flag); with
other versions the entry points compile with XLA's defaults.
"""

from __future__ import annotations

import functools

import jax
import jaxlib

from ._program_cache import ProgramCache

__all__ = ["jit", "COMPILER_OPTIONS"]


def _compiler_options() -> dict[str, str]:
    try:
        major, minor = (int(x) for x in jaxlib.__version__.split(".")[:2])
    except (AttributeError, ValueError):
        return {}
    # The versions this was measured with; a later one may rename the flag.
    return {"xla_cpu_experimental_ynn_fusion_type": ""} if (major, minor) == (0, 10) else {}


#: XLA compile options of every terrajax entry point (see the module docstring).
COMPILER_OPTIONS: dict[str, str] = _compiler_options()


def _top_level_check():
    """A function telling whether JAX is tracing nothing (eager, top level), or None.

    `compiler_options` are allowed on a top-level `jit` only: one staged into
    a caller's `jit` (or `scan`, `vmap`, ...) raises. JAX has no public test
    for "not being traced"; its internal one is used on the versions above
    (where the options apply) and nowhere else.
    """
    if not COMPILER_OPTIONS:
        return None
    try:
        from jax._src.core import trace_ctx

        return trace_ctx.is_top_level
    except (ImportError, AttributeError):  # a renamed internal: plain jax.jit
        return None


_is_top_level = _top_level_check()


class _Jitted:
    """A top-level call compiles with `COMPILER_OPTIONS`; a traced one stages plainly.

    A top-level call goes through the on-disk program cache when the
    application has turned it on (`set_program_cache`): a program compiled
    by an earlier process is loaded without tracing.
    """

    def __init__(self, fun, kwargs):
        self._top = jax.jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)
        self._nested = jax.jit(fun, **kwargs)
        self._programs = ProgramCache(fun, self._top, kwargs, COMPILER_OPTIONS)
        functools.update_wrapper(self, fun)

    def __call__(self, *args, **kwargs):
        if not _is_top_level():
            return self._nested(*args, **kwargs)
        out = self._programs(args, kwargs)
        return self._top(*args, **kwargs) if out is NotImplemented else out

    def __getattr__(self, name):  # lower, trace, eval_shape, _cache_size, ...
        top = self.__dict__.get("_top")  # absent on a copy made without __init__
        if top is None:
            raise AttributeError(name)
        return getattr(top, name)


def jit(fun=None, **kwargs):
    """`jax.jit(fun, **kwargs)`, compiled with terrajax's `COMPILER_OPTIONS`.

    Called at the top level (not under a caller's `jit`, `vmap`, `grad`
    trace), the function compiles with the options; traced, it is staged
    into the caller's computation as a plain `jax.jit` (JAX allows compile
    options on top-level functions only). Usable as `jit(f, static_argnames=...)`
    or as a decorator factory `@jit(static_argnames=...)`.
    """
    if fun is None:
        return lambda f: jit(f, **kwargs)
    if _is_top_level is None:
        return jax.jit(fun, **kwargs)
    return _Jitted(fun, kwargs)
