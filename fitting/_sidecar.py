"""The TOML sidecar of a wheel log: where it is, and the wheel it describes.

SPEC §8: ``<log>.toml`` beside ``<log>.csv`` carries the wheel (``radius_m``,
``width_m``, ``grouser_height_m``, ``grouser_count``) and the log's metadata.
Every bad key is reported by file and key (`LogError`), all at once.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._logtypes import LogError

__all__ = ["sidecar_path", "read_sidecar", "wheel_geometry", "grouser_geometry"]


def sidecar_path(path: Path) -> Path:
    """The TOML sidecar of a log's CSV file: the same name, suffix ``.toml``."""
    return path.with_suffix(".toml")


def read_sidecar(path: Path) -> dict[str, Any]:
    """The sidecar's keys ({} when there is none); `LogError` for invalid TOML."""
    side = sidecar_path(path)
    if not side.exists():
        return {}
    try:
        with open(side, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise LogError(side, [(None, None, f"invalid TOML: {e}")]) from e


def wheel_geometry(
    path: Path, sidecar: Mapping[str, Any], radius: float | None, width: float | None
) -> tuple[float, float]:
    """Wheel radius and width (m): the arguments where given, else the sidecar's
    ``radius_m`` and ``width_m``; every missing or bad one is reported."""
    side = sidecar_path(path)
    problems: list[tuple[int | None, str | None, str]] = []
    values = {}
    for arg_name, key, arg in (("radius", "radius_m", radius), ("width", "width_m", width)):
        if arg is not None:
            value, origin = arg, f"argument {arg_name}="
        elif key in sidecar:
            value, origin = sidecar[key], f"{side.name} key {key}"
        else:
            problems.append(
                (
                    None,
                    key,
                    f"wheel {arg_name} not given: pass {arg_name}= (m) or put "
                    f"'{key} = ...' in the sidecar {side}"
                    + ("" if side.exists() else " (which does not exist)"),
                )
            )
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            problems.append((None, key, f"{origin}: expected a number (m), got {value!r}"))
            continue
        value = float(value)
        if not math.isfinite(value) or value <= 0.0:
            problems.append(
                (None, key, f"{origin}: must be a positive finite length (m), got {value!r}")
            )
            continue
        values[arg_name] = value
    if problems:
        raise LogError(path, problems)
    return values["radius"], values["width"]


def grouser_geometry(path: Path, sidecar: Mapping[str, Any], radius: float) -> tuple[float, int]:
    """Sidecar ``grouser_height_m`` (m, in [0, radius)) and ``grouser_count`` (int >= 0)."""
    side = sidecar_path(path)
    problems: list[tuple[int | None, str | None, str]] = []
    height = sidecar.get("grouser_height_m", 0.0)
    count = sidecar.get("grouser_count", 0)
    if (
        isinstance(height, bool)
        or not isinstance(height, (int, float))
        or not math.isfinite(height)
        or not 0.0 <= height < radius
    ):
        problems.append(
            (
                None,
                "grouser_height_m",
                f"{side.name} key grouser_height_m: must be "
                f"a length in [0, radius = {radius}) m, got {height!r}",
            )
        )
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        problems.append(
            (
                None,
                "grouser_count",
                f"{side.name} key grouser_count: must be a whole number >= 0, got {count!r}",
            )
        )
    if problems:
        raise LogError(path, problems)
    return float(height), int(count)
