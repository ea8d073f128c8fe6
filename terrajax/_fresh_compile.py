"""Compiling a program that can be stored: XLA must compile it here and then.

An executable that JAX loaded from its persistent cache serialises without
its compiled functions, so terrajax's program cache (`_program_cache`) stores
a program only when this thread saw XLA compile it (`compiled_fresh`), and
otherwise compiles it once more past JAX's caches (`compile_past_jax_cache`).
Counted per thread, so two threads compiling at once are told apart.
"""

from __future__ import annotations

import threading

import jax

__all__ = ["SALT_OPTION", "compile_past_jax_cache", "compiled_fresh"]

_HITS = threading.local()


def _count_hit(event, **kwargs):
    if event == "/jax/compilation_cache/cache_hits":
        _HITS.hits = getattr(_HITS, "hits", 0) + 1


def _count_compile(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        _HITS.compiles = getattr(_HITS, "compiles", 0) + 1


def compiled_fresh(compile_fn):
    """(fresh, compile_fn()): fresh when XLA compiled it here and then.

    An executable that JAX loaded from its persistent cache serialises
    without its compiled functions (measured: the loaded program fails with
    "Function tan_divide_fusion not found"), and JAX's in-memory cache can
    hand back such an executable later without a new event. So a program is
    stored only when this thread saw a backend compile and no persistent
    cache hit while it was built.
    """
    with _REGISTERING:  # once per process, whichever thread compiles first
        if not _LISTENING:
            jax.monitoring.register_event_listener(_count_hit)
            jax.monitoring.register_event_duration_secs_listener(_count_compile)
            _LISTENING.append(True)
    hits, compiles = getattr(_HITS, "hits", 0), getattr(_HITS, "compiles", 0)
    compiled = compile_fn()
    fresh = getattr(_HITS, "hits", 0) == hits and getattr(_HITS, "compiles", 0) > compiles
    return fresh, compiled


#: A debug option that changes no code (the HLO modules to dump, where dumping
#: is on at all), set to a value unique to a program: its compile then misses
#: JAX's in-memory and persistent caches, which key on the compile options.
SALT_OPTION = "xla_dump_hlo_module_re"


_LISTENING: list[bool] = []
_REGISTERING = threading.Lock()


def compile_past_jax_cache(lowered, options):
    """`lowered.compile()` with JAX's persistent cache off for this one compile.

    Taken only where one of JAX's caches had the program and ours did not
    (ours is keyed by the source, so an edit or upgrade that leaves a
    program's HLO as it was; or a second key for the same HLO): one more XLA
    compile, after which the program is stored here and every later run
    loads it. `options` carry a salt (`SALT_OPTION`) so that JAX's
    in-memory cache misses too. JAX's setting is restored at once.
    """
    from jax.experimental.compilation_cache import compilation_cache

    with _TOGGLE:  # one toggle at a time: each restores what it found
        enabled = jax.config.jax_enable_compilation_cache
        jax.config.update("jax_enable_compilation_cache", False)
        compilation_cache.reset_cache()
        try:
            return lowered.compile(compiler_options=dict(options))
        finally:
            jax.config.update("jax_enable_compilation_cache", enabled)
            compilation_cache.reset_cache()


_TOGGLE = threading.Lock()
