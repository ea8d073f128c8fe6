"""The command line's persistent compilation cache (JAX's, on disk, per user).

Each command compiles its solvers once and then runs them briefly, so most
of a cold run is XLA compilation. The command line therefore enables JAX's
persistent compilation cache: a second run loads the compiled executables
instead of compiling them again. Beside it, in ``programs/``, terrajax's own
cache of compiled entry points (`terrajax.set_program_cache`) lets a second
run skip tracing and lowering as well, which JAX's cache cannot (its key is
the lowered program). Each cache keeps to `MAX_CACHE_BYTES`, least recently
used entries deleted first. The library (`import terrajax`) never does either:
process-wide configuration belongs to the application.

Where (first that applies):

1. `--no-cache`, or ``TERRAJAX_NO_CACHE=1`` in the environment: no cache
   (nothing is read from or written to disk);
2. ``TERRAJAX_CACHE_DIR``;
3. a cache folder already configured in this process (by the program that
   calls `terrajax_app.cli.main`, a test harness, or ``JAX_COMPILATION_CACHE_DIR``);
4. ``$XDG_CACHE_HOME/terrajax``, else ``~/.cache/terrajax``.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "ENV_NO_CACHE",
    "ENV_CACHE_DIR",
    "MIN_COMPILE_TIME_S",
    "MAX_CACHE_BYTES",
    "PROGRAMS_SUBDIR",
    "add_missing_access_times",
    "default_cache_dir",
    "resolve_cache_dir",
    "compilation_cache",
    "programs_recorded",
]

ENV_NO_CACHE = "TERRAJAX_NO_CACHE"
ENV_CACHE_DIR = "TERRAJAX_CACHE_DIR"

#: Compilations shorter than this are not written: they cost less to redo
#: than to load, and would only grow the folder. JAX's default (1 s) would
#: leave out many of the project's 0.5-1 s kernels.
MIN_COMPILE_TIME_S = 0.5
#: JAX's own variable for that threshold: where it is set, the user's value stands.
_MIN_TIME_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"


def _min_compile_time() -> float:
    """`MIN_COMPILE_TIME_S`, or the user's `JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS` (s)."""
    raw = os.environ.get(_MIN_TIME_ENV)
    if raw is None:
        return MIN_COMPILE_TIME_S
    try:
        return float(raw)
    except ValueError:
        raise ValueError(f"{_MIN_TIME_ENV}={raw!r}: expected a number of seconds") from None


#: terrajax's own cache of compiled entry points (`terrajax.set_program_cache`),
#: inside the same folder: a second run loads them without tracing.
PROGRAMS_SUBDIR = "programs"

#: Size budget of each of the two caches, bytes: the least recently used
#: entries are deleted beyond it. Every edit or upgrade of terrajax or JAX
#: changes every key, and the report alone compiles ~28 MB of programs.
MAX_CACHE_BYTES = 512 * 2**20

_OPTIONS = (
    "jax_compilation_cache_dir",
    "jax_enable_compilation_cache",
    "jax_persistent_cache_min_compile_time_secs",
    "jax_compilation_cache_max_size",
)


def default_cache_dir(env: Mapping[str, str] = os.environ) -> Path:
    """``$XDG_CACHE_HOME/terrajax``, else ``~/.cache/terrajax``.

    The XDG base-directory rules ignore a relative ``XDG_CACHE_HOME``, so this
    does too.
    """
    base = env.get("XDG_CACHE_HOME", "")
    root = Path(base) if base and os.path.isabs(base) else Path.home() / ".cache"
    return root / "terrajax"


def add_missing_access_times(path: Path) -> int:
    """Give every JAX cache entry in `path` the access-time file its size budget needs.

    With a budget (`jax_compilation_cache_max_size`), JAX's cache reads a
    ``<key>-atime`` file beside every ``<key>-cache`` entry before each write,
    and a missing one makes every write fail (a warning, nothing stored).
    Entries written without a budget (by terrajax before its command line
    set one, or by another program sharing the folder) have none: each gets its
    file's modification time, so it is evicted in the order it was written.
    Never raises: a cache is an optimisation.

    Returns:
        How many access-time files were written.
    """
    written = 0
    try:
        entries = list(path.glob("*-cache"))
    except OSError:
        return 0
    for entry in entries:
        atime = entry.with_name(entry.name[: -len("-cache")] + "-atime")
        try:  # one entry at a time: another process may evict or write meanwhile
            if not atime.exists():
                atime.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
                written += 1
        except OSError:
            continue
    return written


def _truthy(value: str | None) -> bool:
    return (value or "").strip().lower() not in ("", "0", "false", "no", "off")


def resolve_cache_dir(
    no_cache: bool, env: Mapping[str, str] = os.environ, configured: str | None = None
) -> Path | None:
    """The cache folder the command line uses, or None for no cache.

    Args:
        no_cache: The `--no-cache` flag.
        env: Environment variables.
        configured: A cache folder already configured in this process.

    Returns:
        The folder (see the module docstring for the order), or None.
    """
    if no_cache or _truthy(env.get(ENV_NO_CACHE)):
        return None
    if env.get(ENV_CACHE_DIR):
        return Path(env[ENV_CACHE_DIR]).expanduser()
    if configured:
        return Path(configured)
    return default_cache_dir(env)


def _manifest(path: Path, command: str) -> Path:
    return path / PROGRAMS_SUBDIR / f"manifest-{command}.json"


#: The application's packages whose functions terrajax's program cache keys too.
_PACKAGES = ("fitting", "terrajax_app")


def _read_manifest(path: Path, stamp: str) -> list[str]:
    """The program keys a previous run of a command used under `stamp` ([] otherwise).

    A manifest written by other code or another JAX (another stamp) lists
    programs this run would never use: none is preloaded.
    """
    try:
        data = json.loads(path.read_text())
        keys = data["keys"] if data.get("stamp") == stamp else []
        return [k for k in keys if isinstance(k, str)]
    except Exception:  # absent, unreadable or malformed: nothing to preload
        return []


def _write_manifest(path: Path, stamp: str, keys: list[str]) -> None:
    """Write the manifest atomically (a cache is an optimisation: errors are ignored)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps({"stamp": stamp, "keys": keys}))
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass


_recorded = [False]


def programs_recorded() -> bool:
    """Whether the running command's previous run recorded its programs (a warm
    run: `compilation_cache` found its manifest, and is loading what it lists),
    so that its calls should need no compiling. Files pruned from the cache
    since, or other inputs than the previous run's, are compiled after all."""
    return _recorded[0]


@contextmanager
def compilation_cache(no_cache: bool, command: str | None = None) -> Iterator[Path | None]:
    """Enable (or disable) JAX's persistent cache for the duration of one command.

    The previous settings come back afterwards, so that a program calling
    `terrajax_app.cli.main` in-process keeps its own configuration. With a
    cache and a `command`, the programs the command's previous successful
    run used (``programs/manifest-COMMAND.json``, kept only under the same
    `terrajax.program_cache_stamp`: the same code and JAX) are loaded on a
    background thread while the command starts (`terrajax.preload_programs`:
    loading releases the GIL), and a successful run records its own.

    Args:
        no_cache: The `--no-cache` flag.
        command: The command's name, for its list of programs.

    Yields:
        The cache folder in use, or None.
    """
    import jax

    saved = {name: getattr(jax.config, name) for name in _OPTIONS}
    path = resolve_cache_dir(no_cache, os.environ, saved["jax_compilation_cache_dir"])
    if path is not None:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            # A cache is an optimisation: without one the command still works.
            print(
                f"terrajax: warning: compilation cache off, cannot create {path} "
                f"({err.strerror or err})",
                file=sys.stderr,
            )
            path = None
    if path is not None:
        add_missing_access_times(path)
    import terrajax as tj

    saved_programs, preload = tj.program_cache_dir(), None
    saved_budget = tj.program_cache_max_bytes()
    try:
        if path is None:
            jax.config.update("jax_enable_compilation_cache", False)
            tj.set_program_cache(None)
        else:
            jax.config.update("jax_enable_compilation_cache", True)
            jax.config.update("jax_compilation_cache_dir", str(path))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", _min_compile_time())
            jax.config.update("jax_compilation_cache_max_size", MAX_CACHE_BYTES)
            tj.set_program_cache(path / PROGRAMS_SUBDIR, max_bytes=MAX_CACHE_BYTES)
            if command:
                stamp = tj.program_cache_stamp(*_PACKAGES)
                manifest = _manifest(path, command)
                recorded = _read_manifest(manifest, stamp)
                _recorded[0] = bool(recorded)
                preload = tj.preload_programs(recorded)
        yield path
        if preload is not None:
            # In sorted order: with two threads the order of first use varies.
            used = sorted(set(tj.used_programs()))
            if used and used != sorted(set(_read_manifest(manifest, stamp))):
                _write_manifest(manifest, stamp, used)
    finally:
        _recorded[0] = False
        for name, value in saved.items():
            jax.config.update(name, value)
        tj.set_program_cache(saved_programs, max_bytes=saved_budget)
        if preload is not None:
            preload.join()  # it stops after its current file: the cache was set again
