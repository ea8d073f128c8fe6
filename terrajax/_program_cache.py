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
A process can list the programs it used (`used_programs`) and a later one
load them ahead of its calls on a background thread (`preload_programs`;
`program_cache_stamp` tells whether a saved list belongs to the code and
JAX that run).

References:
    JAX documentation, "Ahead-of-time lowering and compilation" and
    `jax.experimental.serialize_executable`.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import pickle
import re
import sys
import tempfile
import threading
from pathlib import Path

import jax

from ._program_files import load_program, prune_programs
from ._fresh_compile import SALT_OPTION, compile_past_jax_cache, compiled_fresh
from ._program_key import Unkeyable, environment_key, leaf_type, plain, source_hash, tree_key

__all__ = [
    "set_program_cache",
    "program_cache_dir",
    "program_cache_max_bytes",
    "preload_programs",
    "program_cache_stamp",
    "used_programs",
    "ProgramCache",
]

#: The folder in use (None: off). Module state, set by the application.
_DIR: list[Path | None] = [None]
#: Programs of this process by key (every function's: the key names it).
_MEMORY: dict[str, jax.stages.Compiled] = {}
#: Keys of the programs this process has used, in the order of first use.
_USED: dict[str, None] = {}
#: Keys some thread is reading from the folder now, each with the event set when done.
_LOADING: dict[str, threading.Event] = {}
#: What a program key looks like (a SHA-256, hexadecimal).
_KEY = re.compile(r"[0-9a-f]{64}")
_LOCK = threading.Lock()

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
    with _LOCK:  # a preloading thread checks the folder under the same lock
        previous = _DIR[0]
        _MEMORY.clear()
        _USED.clear()
        _DIR[0] = None if path is None else Path(path).expanduser()
        _MAX_BYTES[0] = max_bytes
    return previous


def program_cache_dir() -> Path | None:
    """The folder of the on-disk program cache, or None when it is off."""
    return _DIR[0]


def program_cache_max_bytes() -> int | None:
    """The program cache's size budget, bytes (None: no budget); see `set_program_cache`."""
    return _MAX_BYTES[0]


def used_programs() -> list[str]:
    """Keys of the programs this process has run through the cache, in the order of first use.

    Since the cache was last set (`set_program_cache`). An application can
    save them after a command and hand them to `preload_programs` when the
    command runs again (with `program_cache_stamp`, to tell whether they
    still belong to the code that runs).
    """
    with _LOCK:
        return list(_USED)


def program_cache_stamp(*packages: str) -> str:
    """A string that changes whenever the keys of this process's programs may change.

    It hashes what every key holds beyond the function and its arguments:
    the environment (JAX and jaxlib versions, the float64 mode of the calling
    thread, backend, CPU) and the source of terrajax and of `packages` (an
    application's own packages whose functions are cached). Keys saved under
    one stamp are worth preloading only under the same stamp.
    """
    parts = [environment_key(), source_hash("terrajax"), *map(source_hash, packages)]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def preload_programs(keys) -> threading.Thread:
    """Load the programs of `keys` from the cache folder on a background thread.

    Loading an executable (deserialising and linking its code, about 0.2 s
    per MB) releases the GIL, so it overlaps with the caller's own work; a
    call that needs a program being loaded waits for that load instead of
    reading the file again. Entries that are not keys, and keys without a
    file, are skipped; nothing is compiled, and no error is raised. The
    thread stops after its current file when the cache is set again.

    Args:
        keys: Program keys, e.g. a previous run's `used_programs()`; the
            largest programs are loaded first.

    Returns:
        The started thread; joining it is optional (it is not a daemon, so
        the interpreter waits for it rather than stop it mid-load).
    """
    folder = _DIR[0]
    keys = [k for k in dict.fromkeys(keys) if isinstance(k, str) and _KEY.fullmatch(k)]

    def size(key):
        try:
            return (folder / f"{key}.program").stat().st_size
        except (OSError, TypeError):
            return -1

    def run():
        # Largest first: a caller loads what it needs at once itself, while
        # this thread gets ahead on the programs that take longest to load.
        for key in sorted(keys, key=size, reverse=True):
            with _LOCK:
                if folder is None or _DIR[0] != folder:
                    return
                if key in _MEMORY or key in _LOADING:
                    continue
                done = _LOADING[key] = threading.Event()
            compiled = None
            try:
                compiled = load_program(folder / f"{key}.program")
            finally:
                with _LOCK:
                    if compiled is not None and _DIR[0] == folder:
                        _MEMORY.setdefault(key, compiled)
                    del _LOADING[key]
                done.set()

    thread = threading.Thread(target=run, name="terrajax-preload", daemon=False)
    thread.start()
    return thread


def _release(key: str, mark: threading.Event, compiled) -> None:
    """Ends this thread's load or compile of `key` (`ProgramCache._loaded`)."""
    with _LOCK:
        if _LOADING.get(key) is mark:
            if compiled is not None:
                _MEMORY.setdefault(key, compiled)
            del _LOADING[key]
    mark.set()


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
        compiled, mark = self._loaded(key)
        if compiled is None:
            try:
                lowered = self._jitted.lower(*args, **kwargs)
                fresh, compiled = compiled_fresh(lowered.compile)
                if not fresh:  # from one of JAX's caches: not storable, so compile it
                    salted = {**self._options, SALT_OPTION: f"^terrajax-program-{key}$"}
                    fresh, compiled = compiled_fresh(
                        lambda: compile_past_jax_cache(lowered, salted)
                    )
                if fresh:
                    self._store(key, compiled)
            finally:
                _release(key, mark, compiled)
        with _LOCK:
            _MEMORY[key] = compiled
            _USED.setdefault(key)
        return compiled(*dyn_args, **dyn_kwargs)

    def _path(self, key: str) -> Path:
        return _DIR[0] / f"{key}.program"

    def _loaded(self, key: str):
        """(the program of `key` from memory or the folder, None) or (None, a mark).

        One load or compile per key: one another thread (`preload_programs`, or
        a batch's other parts, `terrajax._threads`) has started is waited for.
        When neither has the program, the key stays marked for the caller,
        which compiles it and then calls `_release` with the mark.
        """
        mine, compiled, keep = threading.Event(), None, False
        try:
            while True:
                with _LOCK:
                    compiled = _MEMORY.get(key)
                    if compiled is not None:
                        return compiled, None
                    loading = _LOADING.setdefault(key, mine)
                if loading is mine:
                    break
                loading.wait()
            compiled = load_program(self._path(key))
            keep = compiled is None
            return compiled, (mine if keep else None)
        finally:
            if not keep:
                _release(key, mine, compiled)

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
            prune_programs(folder, folder / f"{key}.program", _MAX_BYTES[0])
        except OSError:
            return
