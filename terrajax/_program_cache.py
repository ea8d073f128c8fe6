"""An on-disk cache of terrajax's compiled entry points, keyed without tracing.

JAX's persistent compilation cache saves the XLA compile, but its key is the
lowered program: a second process still traces and lowers every entry point
before it can look anything up, and for this project that is most of a warm
run (`terrajax report`, second run: 22 s tracing and 5 s lowering of 40 s,
measured in session 8). This cache stores the compiled executable itself
(`jax.experimental.serialize_executable`) under a key computed from what the
trace depends on, so a hit costs a file read and a load (0.5 s for
`max_slope`, against 7 s to compile or 2.5 s to trace, lower and load from
JAX's cache).

The key holds:
  * the function (module and qualified name; module-level functions only);
  * its static arguments (plain data only: numbers, strings, tuples,
    NamedTuples, frozen dataclasses of those), defaults included;
  * the pytree structure, shapes, dtypes and weak types of the others;
  * a hash of every source file of terrajax and of the function's package,
    so an edited checkout never loads a stale program;
  * the JAX and jaxlib versions, the float64 mode and the configuration that
    changes a trace, the compile options, the backend, and this CPU's model
    and instruction-set flags (a cache folder shared between machines).

A program with host callbacks or side effects (a progress callback) is
never written: its executable refers to this process's Python objects. One
that JAX loaded from its own persistent cache re-serialises without its
compiled code, so it is compiled once more, past JAX's cache, and that is
stored (the case of a program whose source hash changed but whose HLO did
not). Off
unless the application turns it on (`set_program_cache`); the library never
does. Files are written atomically (temporary file, then rename); one that
cannot be read is compiled again and replaced. The folder keeps to a size
budget (`set_program_cache(max_bytes=)`): after each write the least
recently used programs (a load refreshes a file's time) are deleted until
it fits, so an edited or upgraded terrajax, whose keys all change, does not
grow it without bound (the report's programs are ~28 MB per version).

References:
    JAX documentation, "Ahead-of-time lowering and compilation" and
    `jax.experimental.serialize_executable`.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import pickle
import sys
import tempfile
import threading
from pathlib import Path

import jax

from ._program_key import Unkeyable, environment_key, leaf_type, plain, source_hash, tree_key

__all__ = ["set_program_cache", "program_cache_dir", "program_cache_max_bytes", "ProgramCache"]

#: The folder in use (None: off). Module state, set by the application.
_DIR: list[Path | None] = [None]
#: Programs of this process by key (every function's: the key names it).
_MEMORY: dict[str, jax.stages.Compiled] = {}

#: Default size budget of the folder, bytes (about 18 versions of the report's programs).
DEFAULT_MAX_BYTES = 512 * 2**20
_MAX_BYTES: list[int | None] = [DEFAULT_MAX_BYTES]


def set_program_cache(
    path: str | os.PathLike | None, *, max_bytes: int | None = DEFAULT_MAX_BYTES
) -> Path | None:
    """Turns the on-disk cache of compiled entry points on (a folder) or off (None).

    Programs this process has already loaded or compiled are forgotten, so
    the next call of each entry point reads the (new) folder.

    Args:
        path: Folder for the cached programs (created when first written), or
            None to turn the cache off.
        max_bytes: Size budget of the folder's programs, bytes: after each
            write the least recently used ones are deleted until it fits
            (the one just written is kept). None: no budget.

    Returns:
        The previous folder, or None.

    Raises:
        ValueError: `max_bytes` is negative.
    """
    if max_bytes is not None and max_bytes < 0:
        raise ValueError(f"max_bytes={max_bytes!r}: expected a size >= 0 bytes, or None")
    previous = _DIR[0]
    _MEMORY.clear()
    _DIR[0] = None if path is None else Path(path).expanduser()
    _MAX_BYTES[0] = max_bytes
    return previous


def program_cache_dir() -> Path | None:
    """The folder of the on-disk program cache, or None when it is off."""
    return _DIR[0]


def program_cache_max_bytes() -> int | None:
    """The program cache's size budget, bytes (None: no budget); see `set_program_cache`."""
    return _MAX_BYTES[0]


def _native_kernels_ready() -> bool:
    """Initialises jaxlib's LAPACK kernels, as lowering `eigh` or `solve` would.

    A loaded executable calls them by address and was never lowered in this
    process; uninitialised, the call crashes the process (measured: a loaded
    `eigh` segfaults). Where the initialiser is not found (another jaxlib),
    nothing is loaded.
    """
    if not _LAPACK_READY:
        try:
            from jaxlib import lapack

            lapack._lapack.initialize()
        except Exception:
            return False
        _LAPACK_READY.append(True)
    return True


_LAPACK_READY: list[bool] = []
_HITS = threading.local()


def _count_hit(event, **kwargs):
    if event == "/jax/compilation_cache/cache_hits":
        _HITS.hits = getattr(_HITS, "hits", 0) + 1


def _count_compile(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        _HITS.compiles = getattr(_HITS, "compiles", 0) + 1


def _compiled_fresh(compile_fn):
    """(fresh, compile_fn()): fresh when XLA compiled it here and then.

    An executable that JAX loaded from its persistent cache serialises
    without its compiled functions (measured: the loaded program fails with
    "Function tan_divide_fusion not found"), and JAX's in-memory cache can
    hand back such an executable later without a new event. So a program is
    stored only when this thread saw a backend compile and no persistent
    cache hit while it was built.
    """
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
_SALT_OPTION = "xla_dump_hlo_module_re"


_LISTENING: list[bool] = []


def _compile_past_jax_cache(lowered, options):
    """`lowered.compile()` with JAX's persistent cache off for this one compile.

    Taken only where one of JAX's caches had the program and ours did not
    (ours is keyed by the source, so an edit or upgrade that leaves a
    program's HLO as it was; or a second key for the same HLO): one more XLA
    compile, after which the program is stored here and every later run
    loads it. `options` carry a salt (`_SALT_OPTION`) so that JAX's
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


class ProgramCache:
    """The compiled programs of one jitted function, in memory and on disk.

    Args:
        fun: The Python function: module level, no closure, no ``*args`` or
            ``**kwargs`` (its key is its name and its named parameters).
        jitted: ``jax.jit(fun, **jit_kwargs)`` with the options it compiles with.
        jit_kwargs: The keyword arguments of that `jax.jit` (part of the key;
            its static arguments are inferred from them as `jax.jit` does).
        compiler_options: Part of the key.
    """

    def __init__(self, fun, jitted, jit_kwargs=None, compiler_options=None):
        self._jitted = jitted
        self._options = dict(compiler_options or {})
        self._name = None
        jit_kwargs = dict(jit_kwargs or {})
        qualname = getattr(fun, "__qualname__", "")
        module = sys.modules.get(getattr(fun, "__module__", None) or "")
        if not (
            inspect.isfunction(fun)
            and fun.__closure__ is None
            and "<" not in qualname
            and getattr(module, "__file__", None)
            and module.__name__ != "__main__"
        ):
            return
        self._signature = inspect.signature(fun)
        params = list(self._signature.parameters.values())
        if any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params):
            return
        positional = [
            p.name for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]
        names = jit_kwargs.get("static_argnames") or ()
        nums = jit_kwargs.get("static_argnums") or ()
        names = (names,) if isinstance(names, str) else tuple(names)
        nums = (nums,) if isinstance(nums, int) else tuple(nums)
        # As jax.jit: each of the two is inferred from the other only when it is not given.
        if names and not nums:
            nums = tuple(i for i, n in enumerate(positional) if n in names)
        elif nums and not names:
            names = tuple(positional[i] for i in nums if -len(positional) <= i < len(positional))
        self._static_positions = {i % len(positional) for i in nums} if positional else set()
        self._static_names = set(names)
        self._positional = positional
        try:
            # Hashed now, at import: the code that runs is the code that was imported.
            self._name = "|".join(
                [
                    f"{module.__name__}:{qualname}",
                    plain(self._options),
                    plain(jit_kwargs),
                    source_hash(module.__name__.split(".")[0]),
                ]
            )
        except (Unkeyable, OSError):
            self._name = None

    def __call__(self, args, kwargs):
        """The call's result, or NotImplemented where the cache does not apply."""
        if (
            self._name is None
            or _DIR[0] is None
            or jax.config.jax_disable_jit
            or jax.device_count() != 1
        ):
            return NotImplemented
        try:
            bound = self._signature.bind(*args, **kwargs)
            bound.apply_defaults()
            static = {
                n: v
                for i, (n, v) in enumerate(bound.arguments.items())
                if n in self._static_names
                or (i < len(self._positional) and i in self._static_positions)
            }
            dyn_args = [a for i, a in enumerate(args) if i not in self._static_positions]
            dyn_kwargs = {k: v for k, v in kwargs.items() if k not in self._static_names}
            leaves, tree = jax.tree_util.tree_flatten((dyn_args, dyn_kwargs))
            parts = [
                self._name,
                environment_key(),
                repr(sorted((n, plain(v)) for n, v in static.items())),
                tree_key(tree),
                ",".join(leaf_type(x) for x in leaves),
            ]
        except Exception:  # not keyable (or a call jit will reject): plain jit
            return NotImplemented
        key = hashlib.sha256("\n".join(parts).encode()).hexdigest()
        compiled = _MEMORY.get(key)
        if compiled is None:
            compiled = self._load(key)
        if compiled is None:
            lowered = self._jitted.lower(*args, **kwargs)
            fresh, compiled = _compiled_fresh(lowered.compile)
            if not fresh:  # from one of JAX's caches: not storable, so compile it
                salted = {**self._options, _SALT_OPTION: f"^terrajax-program-{key}$"}
                fresh, compiled = _compiled_fresh(lambda: _compile_past_jax_cache(lowered, salted))
            if fresh:
                self._store(key, compiled)
        _MEMORY[key] = compiled
        return compiled(*dyn_args, **dyn_kwargs)

    def _path(self, key: str) -> Path:
        return _DIR[0] / f"{key}.program"

    def _load(self, key: str):
        from jax.experimental import serialize_executable

        if not _native_kernels_ready():
            return None
        path = self._path(key)
        try:
            with open(path, "rb") as f:
                blob, in_tree, out_tree = pickle.load(f)
            compiled = serialize_executable.deserialize_and_load(blob, in_tree, out_tree)
        except FileNotFoundError:
            return None
        except Exception:  # unreadable or from an incompatible writer: compile again
            return None
        try:
            os.utime(path)  # recently used: the last to be pruned
        except OSError:
            pass
        return compiled

    def _store(self, key: str, compiled) -> None:
        from jax.experimental import serialize_executable

        unloaded = getattr(compiled._executable, "_unloaded_executable", None)
        if unloaded is None or any(
            getattr(unloaded, name, None)
            for name in ("host_callbacks", "ordered_effects", "unordered_effects")
        ):
            return  # refers to this process's Python objects (callbacks, effects)
        try:
            blob = pickle.dumps(serialize_executable.serialize(compiled))
            folder = _DIR[0]
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".program")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(blob)
                os.replace(tmp, folder / f"{key}.program")
            except BaseException:
                os.unlink(tmp)
                raise
        except Exception:  # a cache is an optimisation: the result stands without it
            return
        try:
            _prune(folder, folder / f"{key}.program", _MAX_BYTES[0])
        except OSError:
            return


def _prune(folder: Path, keep: Path, budget: int | None) -> None:
    """Deletes the least recently used programs of `folder` (not `keep`) until it fits `budget`.

    Other writers' temporary files (``.tmp-*``) are neither counted nor deleted.
    """
    if budget is None:
        return
    entries = []
    for path in folder.glob("*.program"):
        if path.name.startswith("."):
            continue
        try:
            st = path.stat()
        except OSError:  # deleted meanwhile (another process pruning)
            continue
        entries.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in entries)
    for _, size, path in sorted(entries):
        if total <= budget:
            break
        if path == keep:
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError:
            continue
        total -= size
