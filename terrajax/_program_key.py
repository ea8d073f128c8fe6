"""The key of a compiled entry point in the program cache, computed without tracing.

What a compiled program depends on, as one string per call: the function and
its static arguments as plain data, the pytree structure and array types of
the other arguments, the source of terrajax and of the function's package,
and the environment (JAX, jaxlib, Python and numpy versions, the backend,
this CPU's model and instruction-set flags, the float64 mode, `XLA_FLAGS`
and the JAX settings that change a trace). `terrajax._program_cache` hashes
it; see that module for what is cached and why.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import importlib.util
import os
import platform
import sys
from pathlib import Path

import jax
import jaxlib
import numpy as np

__all__ = [
    "FORMAT",
    "Unkeyable",
    "plain",
    "source_hash",
    "environment_key",
    "tree_key",
    "leaf_type",
]

#: Version of the stored files' layout (files of another are never loaded).
FORMAT = "terrajax-program-2"
_SOURCE_HASHES: dict[str, str] = {}
_ENVIRONMENT: list[str | None] = [None]


class Unkeyable(Exception):
    """A static argument whose value is not plain data: no stable key."""


def plain(x) -> str:
    """A repr of plain data that is the same in every process, else Unkeyable."""
    if x is None or isinstance(x, (bool, int, str, enum.Enum)):
        return repr(x)
    if isinstance(x, float):
        return float.hex(x)
    if isinstance(x, (np.integer, np.floating, np.bool_)):
        return f"{type(x).__name__}({x!r})"
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # NamedTuple
        return f"{type(x).__qualname__}({','.join(plain(v) for v in x)})"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__}({','.join(plain(v) for v in x)})"
    if isinstance(x, dict):
        return "dict(" + ",".join(f"{plain(k)}:{plain(v)}" for k, v in sorted(x.items())) + ")"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = (f"{f.name}={plain(getattr(x, f.name))}" for f in dataclasses.fields(x))
        return f"{type(x).__qualname__}({','.join(fields)})"
    raise Unkeyable(type(x).__name__)


def _package_roots(package: str) -> list[str]:
    """The folders of a top-level package (imported or not: found without importing it)."""
    module = sys.modules.get(package)
    if module is not None:
        return list(getattr(module, "__path__", None) or [os.path.dirname(module.__file__)])
    spec = importlib.util.find_spec(package)
    if spec is None:
        raise ModuleNotFoundError(f"no package {package!r} to hash")
    return list(spec.submodule_search_locations or []) or [os.path.dirname(spec.origin)]


def source_hash(package: str) -> str:
    """sha256 of every .py file of a package (sorted by path)."""
    if package not in _SOURCE_HASHES:
        digest = hashlib.sha256()
        for root in _package_roots(package):
            for path in sorted(Path(root).rglob("*.py")):
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
        _SOURCE_HASHES[package] = digest.hexdigest()
    return _SOURCE_HASHES[package]


def _cpu_fingerprint() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags"))][:2]
    except OSError:
        lines = []
    return platform.machine() + platform.processor() + "".join(lines)


def environment_key() -> str:
    """Everything outside the call that the compiled program depends on."""
    if _ENVIRONMENT[0] is None:
        backend = jax.devices()[0].client
        _ENVIRONMENT[0] = "|".join(
            [
                FORMAT,
                jax.__version__,
                jaxlib.__version__,
                sys.version.split()[0],
                backend.platform,
                backend.platform_version,
                jax.devices()[0].device_kind,
                hashlib.sha256(_cpu_fingerprint().encode()).hexdigest(),
                np.__version__,
                source_hash("terrajax"),
            ]
        )
    # float64 mode through its effect (it can be set per thread by jax.enable_x64).
    x64 = jax.dtypes.canonicalize_dtype(np.float64)
    flags = [os.environ.get(name, "") for name in ("XLA_FLAGS", "LIBTPU_INIT_ARGS")]
    options = [repr(getattr(jax.config, name, None)) for name in _TRACE_OPTIONS]
    return "|".join([_ENVIRONMENT[0], str(x64), *flags, *options])


#: JAX settings that change a trace or its compilation (beside the float64 mode).
_TRACE_OPTIONS = (
    "jax_debug_nans",
    "jax_debug_infs",
    "jax_default_matmul_precision",
    "jax_numpy_dtype_promotion",
    "jax_numpy_rank_promotion",
    "jax_explicit_x64_dtypes",
    "jax_enable_checks",
    "jax_threefry_partitionable",
    "jax_default_prng_impl",
    "jax_optimization_level",
    "jax_memory_fitting_level",
    "jax_use_shardy_partitioner",
)


def tree_key(tree) -> str:
    """The pytree structure with each node's full type name and its data as plain data.

    `str(treedef)` is not a key: it names classes without their module and
    abbreviates long node data (numpy arrays) with "...".
    """
    data = tree.node_data()
    if data is None:
        return "*"
    kind, aux = data
    children = ",".join(tree_key(c) for c in tree.children())
    return f"{kind.__module__}.{kind.__qualname__}[{plain(aux)}]({children})"


def leaf_type(x) -> str:
    if isinstance(x, jax.Array):
        devices = x.devices()
        if len(devices) != 1:
            raise Unkeyable("sharded array")
        weak = "w" if x.weak_type else ""
        return f"{x.dtype}{x.shape}{weak}@{next(iter(devices))}{'c' if x.committed else ''}"
    if isinstance(x, (bool, int, float, complex)):
        return type(x).__name__  # weakly typed: its dtype follows the x64 mode
    if isinstance(x, (np.ndarray, np.generic)):
        return f"np.{x.dtype}{np.shape(x)}"
    raise Unkeyable(type(x).__name__)
