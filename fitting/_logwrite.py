"""Writing single-wheel test logs (CSV + sidecar TOML) that `load_log` reads back."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from ._logtypes import _ARRAY_FIELDS, _OPTIONAL_VALUES, _STD_COLUMNS, WheelLog, WheelLogBatch
from ._sidecar import sidecar_path

__all__ = ["save_log"]


def _fmt(x: float) -> str:
    return repr(float(x))


def _deg_for(rad: float) -> float:
    """Degrees d with np.deg2rad(d) == rad when such a float exists nearby."""
    d = float(np.rad2deg(rad))
    if float(np.deg2rad(d)) == rad:
        return d
    for direction in (np.inf, -np.inf):
        cand = d
        for _ in range(4):
            cand = float(np.nextafter(cand, direction))
            if float(np.deg2rad(cand)) == rad:
                return cand
    return d


def _toml_string(s: str) -> str:
    out = ['"']
    escapes = {
        '"': '\\"',
        "\\": "\\\\",
        "\b": "\\b",
        "\t": "\\t",
        "\n": "\\n",
        "\f": "\\f",
        "\r": "\\r",
    }
    for ch in s:
        if ch in escapes:
            out.append(escapes[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def save_log(path: str | os.PathLike[str], log: WheelLog) -> None:
    """Write a log as CSV plus sidecar ``<stem>.toml`` readable by :func:`load_log`.

    Only real rows (``mask`` True) are written. Optional columns are written
    when at least one real row has a value (masked-out cells are left empty);
    a std column is written when at least one real row has a std > 0. Floats
    are written with ``repr`` so ``load_log(save_log(p, log))`` gives the same
    arrays, geometry, name and extra columns (``source`` becomes ``path``).

    Args:
        path: CSV file to write (m, N, N·m, deg as per the column names); the
            sidecar goes to the same path with suffix ``.toml``. Both are
            overwritten.
        log: A 1-D (unbatched) :class:`WheelLog`.

    Raises:
        ValueError: ``log`` is a batch.
    """
    if isinstance(log, WheelLogBatch):
        raise ValueError("save_log needs a single log, not a batch; save each log separately")
    path = Path(path)
    keep = np.asarray(log.mask, dtype=bool)
    a = {f: np.asarray(getattr(log, f))[keep] for f in _ARRAY_FIELDS}
    n = int(keep.sum())

    columns: list[tuple[str, list[str]]] = [
        ("slip", [_fmt(x) for x in a["slip"]]),
        ("slip_angle_deg", [_fmt(_deg_for(float(x))) for x in a["slip_angle"]]),
        ("load_n", [_fmt(x) for x in a["load"]]),
        ("drawbar_pull_n", [_fmt(x) for x in a["drawbar_pull"]]),
    ]
    for col, field in _OPTIONAL_VALUES.items():
        has = a["has_" + field]
        if has.any():
            columns.append((col, [_fmt(v) if h else "" for v, h in zip(a[field], has)]))
    for col, field in _STD_COLUMNS.items():
        if (a[field] > 0).any():
            columns.append((col, [_fmt(v) for v in a[field]]))
    for col, arr in log.meta.extra.items():
        arr = np.asarray(arr)
        if arr.shape != (n,):
            raise ValueError(
                f"extra column {col!r} has shape {arr.shape}, expected ({n},) (one per real row)"
            )
        if arr.dtype.kind == "f":
            columns.append((col, ["" if np.isnan(v) else _fmt(v) for v in arr]))
        else:
            columns.append((col, [str(v) for v in arr]))

    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow([c for c, _ in columns])
        for r in range(n):
            writer.writerow([vals[r] for _, vals in columns])

    with open(sidecar_path(path), "w", encoding="utf-8") as f:
        f.write(f"radius_m = {_fmt(log.meta.radius)}\n")
        f.write(f"width_m = {_fmt(log.meta.width)}\n")
        if log.meta.grouser_height or log.meta.grouser_count:
            f.write(f"grouser_height_m = {_fmt(log.meta.grouser_height)}\n")
            f.write(f"grouser_count = {int(log.meta.grouser_count)}\n")
        f.write(f"name = {_toml_string(log.meta.name)}\n")
