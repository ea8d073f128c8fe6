"""The program cache's files: loading an executable, pruning the folder to its budget.

`terrajax._program_cache` keys and stores programs; this module reads them
back (`load_program`) and keeps the folder to its size budget
(`prune_programs`, least recently used first: a load refreshes a file's
time).
"""

from __future__ import annotations

import os
import pickle
import threading
from pathlib import Path

__all__ = ["load_program", "prune_programs"]


def _native_kernels_ready() -> bool:
    """Initialises jaxlib's LAPACK kernels, as lowering `eigh` or `solve` would.

    A loaded executable calls them by address and was never lowered in this
    process; uninitialised, the call crashes the process (measured: a loaded
    `eigh` segfaults). Where the initialiser is not found (another jaxlib),
    nothing is loaded.
    """
    with _LAPACK_LOCK:  # the main thread and a preloading one
        return _initialise_native_kernels()


def _initialise_native_kernels() -> bool:
    if not _LAPACK_READY:
        try:
            from jaxlib import lapack

            lapack._lapack.initialize()
        except Exception:
            return False
        _LAPACK_READY.append(True)
    return True


_LAPACK_READY: list[bool] = []
_LAPACK_LOCK = threading.Lock()


def load_program(path: Path):
    """The executable stored at `path`, or None (absent, unreadable, incompatible)."""
    from jax.experimental import serialize_executable

    if not _native_kernels_ready():
        return None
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


def prune_programs(folder: Path, keep: Path, budget: int | None) -> None:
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
