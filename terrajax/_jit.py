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

Vector width. XLA:CPU prefers 256-bit vectors by default (wider ones can
lower the clock on some CPUs); `xla_cpu_prefer_vector_width=512` lets LLVM
use AVX-512 where the CPU has it (elsewhere it is the widest available). The
kernel is arithmetic-bound, so on this AVX-512 machine (session 14, one
core, best of 100 calls of 4096 states): one F_z 689 -> 573 ns/state,
`wheel_forces` 2719 -> 2361; `tj.wheel_forces` on 131 072 states, both
cores, 1.81-1.83 -> 1.49-1.52 us/state; results equal to 1e-13 of the load.

The options exist from jaxlib 0.10 on (the YNN one is an experimental flag);
with other versions the entry points compile with XLA's defaults.

Latency-bound entry points. The slope-limit and operating-point solvers run
on a few states per call, so a first call is almost all compilation
(`max_slope` climbing: 5.7 s to compile, 0.04 s to run). Declared with
`jit(..., latency_bound=True)`, such an entry point compiles its first
`LATENCY_CALLS` top-level calls, where no array argument has more than
`LATENCY_MAX_ELEMENTS` elements, with `LATENCY_OPTIONS` instead: XLA's
classic loop emitters and LLVM at -O0, with YNN fusions left on
(`_NO_YNN`). Measured on the 2-core CPU (a 37-slope crossing
`operating_point`): compile 9.5 -> 3.3 s, run 34 -> 158 ms,
results equal to ~1e-16 relative there (the same IEEE operations, less
optimised code). Not everywhere: in `wheel_forces`' composed sinkage solve
the -O0 program rounds one fine residual ~1e-9 differently in a few braking
states (session 19, benchmarks/README.md), so a sinkage can stop elsewhere
inside the solve's residual tolerance: 4-6 of 4096 states up to 5.3e-9
relative apart, within the default level's contract (1e-7 of the load).
Classic emitters at -O1 would agree to 1e-15 but compile 3.1 s against
2.0 s there; the latency tier keeps -O0, since its point is the compile.
Calls after those run a program compiled for throughput, so a loop of
many top-level calls pays the slower code for at most `LATENCY_CALLS` of
them, then one full compile (the tiers of a JIT). `set_compile_mode` fixes
either tier ("latency", "throughput") instead of this "auto" rule. Since
session 11 `wheel_forces` and `sweep` are latency-bound too (a sweep by the
size of its grid, `work=`), since session 12 `traversability_map` (by its
cell count). `fitting.fit_soil` is not, although it would
compile 1.7 s faster in the report: on a rugged cost surface (the CMU
braking log) the -O0 program's rounding sends the fit to another basin, so
a fit would depend on how many fits its process had run.
"""

from __future__ import annotations

import functools
import os

import jax
import jaxlib

from ._program_cache import ProgramCache

__all__ = [
    "jit",
    "is_top_level",
    "COMPILER_OPTIONS",
    "LATENCY_OPTIONS",
    "LATENCY_CALLS",
    "LATENCY_MAX_ELEMENTS",
    "set_compile_mode",
    "compile_mode",
]


def _compiler_options() -> dict[str, str]:
    try:
        major, minor = (int(x) for x in jaxlib.__version__.split(".")[:2])
    except (AttributeError, ValueError):
        return {}
    # The versions this was measured with; a later one may rename the flag.
    if (major, minor) != (0, 10):
        return {}
    if _classic_at_o0(os.environ.get("XLA_FLAGS", "")):
        return dict(_WIDE_VECTORS)  # see `_NO_YNN`
    return {**_NO_YNN, **_WIDE_VECTORS}


_WIDE_VECTORS = {"xla_cpu_prefer_vector_width": "512"}
#: YNN fusions off (module docstring), except with XLA's classic loop emitters
#: at -O0: there XLA's own reductions gave wrong sums in the wheel-force program
#: (session 16: the forces of a block 1.7e-6 of the load away from the same
#: integrals compiled alone, in one of 2000 random states, after an unrelated
#: change of the contact angles; with YNN fusions, or either flag alone, they
#: agree to 3e-14). Hence not in `LATENCY_OPTIONS`, nor where XLA_FLAGS asks
#: for that pair (the test suite's flags).
_NO_YNN = {"xla_cpu_experimental_ynn_fusion_type": ""}


def _classic_at_o0(flags: str) -> bool:
    """Whether an XLA_FLAGS value selects the classic loop emitters at -O0 (the
    last setting of each flag wins, as in XLA's parser)."""
    values = {}
    for flag in flags.split():
        name, _, value = flag.lstrip("-").partition("=")
        values[name] = value.strip().lower()
    return (
        values.get("xla_cpu_use_fusion_emitters") in ("false", "0")
        and values.get("xla_backend_optimization_level") == "0"
    )


#: XLA compile options of every terrajax entry point (see the module docstring).
COMPILER_OPTIONS: dict[str, str] = _compiler_options()

#: Options of a latency-bound entry point's first calls (module docstring); the
#: same version gate (these are XLA debug options), without `_NO_YNN`.
LATENCY_OPTIONS: dict = (
    {**_WIDE_VECTORS, "xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 0}
    if COMPILER_OPTIONS
    else {}
)

#: Top-level calls of a latency-bound entry point compiled for latency ("auto" mode).
LATENCY_CALLS = 16
#: ... and only while its largest array argument has at most this many elements:
#: a large batch's run outweighs the longer compile (a 1e5-slope operating
#: point would run ~4.6x longer at -O0).
LATENCY_MAX_ELEMENTS = 4096

_MODES = ("auto", "latency", "throughput")
_mode = ["auto"]


def set_compile_mode(mode: str) -> str:
    """How latency-bound entry points (`max_slope`, `wheel_forces`, `sweep`, ...) compile.

    Args:
        mode: "auto" (the default: the first `LATENCY_CALLS` top-level calls
            of each entry point run a program compiled for latency, unless
            an array argument has more than `LATENCY_MAX_ELEMENTS` elements;
            other calls one compiled for throughput), "latency" or "throughput"
            (always that tier). Other entry points always compile for
            throughput.

    Returns:
        The previous mode (to restore it).

    Raises:
        ValueError: an unknown mode.
    """
    if mode not in _MODES:
        raise ValueError(f"compile mode {mode!r}: expected one of {', '.join(map(repr, _MODES))}")
    previous, _mode[0] = _mode[0], mode
    return previous


def compile_mode() -> str:
    """The current `set_compile_mode` mode."""
    return _mode[0]


def _trace_probe():
    """JAX's internal test for "tracing nothing" (eager, top level), or None.

    JAX has no public one. A renamed internal gives None: then callers take
    their traced path (plain `jax.jit`, no batch parts).
    """
    try:
        from jax._src.core import trace_ctx

        return trace_ctx.is_top_level
    except (ImportError, AttributeError):
        return None


def _top_level_check():
    """The probe where the compile options apply, else None.

    `compiler_options` are allowed on a top-level `jit` only: one staged into
    a caller's `jit` (or `scan`, `vmap`, ...) raises. The probe is used for
    them on the versions above (where the options apply) and nowhere else.
    """
    return _trace_probe() if COMPILER_OPTIONS else None


_is_top_level = _top_level_check()
_probe = _trace_probe()


def is_top_level() -> bool:
    """Whether JAX is tracing nothing in this thread (an eager call), whatever the
    compile options; False where this JAX cannot tell (then callers take their
    traced path)."""
    return _probe is not None and bool(_probe())


def _largest_array(args, kwargs) -> int:
    """Elements of the largest array among the call's arguments (0 if none)."""
    sizes = [int(getattr(x, "size", 1)) for x in jax.tree_util.tree_leaves((args, kwargs))]
    return max(sizes, default=0)


class _Jitted:
    """A top-level call compiles with `COMPILER_OPTIONS`; a traced one stages plainly.

    A top-level call goes through the on-disk program cache when the
    application has turned it on (`set_program_cache`): a program compiled
    by an earlier process is loaded without tracing. A latency-bound entry
    point keeps a second tier compiled with `LATENCY_OPTIONS` (`_tier`).
    """

    def __init__(self, fun, kwargs, latency_bound=False, work=None, latency_options=None):
        self._top = jax.jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)
        self._nested = jax.jit(fun, **kwargs)
        self._programs = ProgramCache(fun, self._top, kwargs, COMPILER_OPTIONS)
        self._fast = None
        fast_options = {**LATENCY_OPTIONS, **(latency_options or {})} if LATENCY_OPTIONS else {}
        if latency_bound and fast_options != COMPILER_OPTIONS:
            fast = jax.jit(fun, compiler_options=fast_options, **kwargs)
            self._fast = (fast, ProgramCache(fun, fast, kwargs, fast_options))
        self._calls = 0
        self._work = _largest_array if work is None else work
        functools.update_wrapper(self, fun)

    def _tier(self, args=(), kwargs=None):
        """(jitted, program cache) a top-level call with these arguments uses."""
        mode = _mode[0]
        if self._fast is not None and (
            mode == "latency"
            or (
                mode == "auto"
                and self._calls < LATENCY_CALLS
                and self._work(args, kwargs) <= LATENCY_MAX_ELEMENTS
            )
        ):
            return self._fast
        return self._top, self._programs

    def __call__(self, *args, **kwargs):
        if not _is_top_level():
            return self._nested(*args, **kwargs)
        top, programs = self._tier(args, kwargs)
        self._calls += 1
        out = programs(args, kwargs)
        return top(*args, **kwargs) if out is NotImplemented else out

    def _cache_size(self):
        """Compiled programs held, both tiers together."""
        fast = self._fast[0]._cache_size() if self._fast is not None else 0
        return self._top._cache_size() + fast

    def __getattr__(self, name):  # lower, trace, eval_shape, ...
        # Ahead-of-time use (`lower(...).compile()`) is not counted as calls: it
        # gets the throughput tier, unless the mode pins the latency one.
        if self.__dict__.get("_top") is None:  # a copy made without __init__
            raise AttributeError(name)
        fast = self._fast is not None and _mode[0] == "latency"
        return getattr(self._fast[0] if fast else self._top, name)


def jit(fun=None, *, latency_bound: bool = False, work=None, latency_options=None, **kwargs):
    """`jax.jit(fun, **kwargs)`, compiled with terrajax's `COMPILER_OPTIONS`.

    Called at the top level (not under a caller's `jit`, `vmap`, `grad`
    trace), the function compiles with the options; traced, it is staged
    into the caller's computation as a plain `jax.jit` (JAX allows compile
    options on top-level functions only). Usable as `jit(f, static_argnames=...)`
    or as a decorator factory `@jit(static_argnames=...)`.

    Args:
        fun: The function.
        latency_bound: A solver run on a few states per call, whose first
            calls should compile fast (`LATENCY_OPTIONS`, `set_compile_mode`).
        work: `(args, kwargs) -> int`, the elements a call works on, compared
            with `LATENCY_MAX_ELEMENTS` (default: its largest array argument;
            a grid given by its axes passes the product of their lengths).
        latency_options: XLA options that replace some of `LATENCY_OPTIONS`
            for this entry point's latency tier (a solver whose run at -O0
            outweighs the compile saved, e.g. the map's scan, takes LLVM -O1).
        **kwargs: `jax.jit` arguments.
    """
    if fun is None:
        return lambda f: jit(
            f, latency_bound=latency_bound, work=work, latency_options=latency_options, **kwargs
        )
    if _is_top_level is None:
        return jax.jit(fun, **kwargs)
    return _Jitted(fun, kwargs, latency_bound, work, latency_options)
