"""Single-wheel test logs: reading and validating (SPEC.md §8); writing: `_logwrite`.

A log is a CSV file with one row per steady-state test and a sidecar TOML
file ``<stem>.toml`` carrying the wheel geometry::

    slip,slip_angle_deg,load_n,drawbar_pull_n,side_force_n,drawbar_pull_std_n
    0.2,0.0,24.3,0.79,-0.42,1.36
    ...

    # <stem>.toml
    radius_m = 0.058
    width_m = 0.05
    name = "CMU K10-mini smooth wheel on sand"   # optional
    grouser_height_m = 0.005                      # optional, default 0 (smooth)
    grouser_count = 16                            # optional, default 0

Columns (SI units; the unit is part of the column name):

* required: ``slip`` (-), ``slip_angle_deg`` (deg), ``load_n`` (N),
  ``drawbar_pull_n`` (N);
* optional: ``side_force_n`` (N), ``torque_nm`` (N·m), ``sinkage_m`` (m) and
  their standard deviations ``drawbar_pull_std_n``, ``side_force_std_n``,
  ``torque_std_nm``, ``sinkage_std_m``;
* any other column is kept in :attr:`LogMeta.extra` and ignored by fits.
  Other ``*_std_n`` / ``*_std_nm`` / ``*_std_m`` columns (e.g. ``load_std_n``)
  are validated like standard deviations and then kept in ``extra``.

Missing values:

* An empty cell in a *required* column is an error.
* An empty cell in an optional measured column (side force, torque,
  sinkage) is not an error: that row's ``has_*`` mask is False and the value
  is stored as 0.0. A column that is absent altogether gives all-False masks.
* An empty cell in a standard-deviation column, an absent std column and a
  std of exactly 0 all mean "no usable std for this row"; the array holds
  0.0 (never NaN) and :func:`residual_scales` falls back for that row.
* Written-out ``nan``/``inf`` values are errors in every known column (use an
  empty cell to say "not measured").

Errors:
    Every problem found in a file is raised as one :class:`LogError` whose
    message names the file, the 1-based line number (header = line 1) and
    the column of every bad cell (first 20 shown, plus a count of the rest).
    Rows are never dropped silently: rows outside the model's domain
    (|slip angle| >= 90 deg) are left out with a :class:`DomainWarning` that
    counts them and names their lines (or kept, or an error, on request).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._logtypes import (
    _ARRAY_FIELDS,
    _KNOWN_COLUMNS,
    _OPTIONAL_VALUES,
    _STD_COLUMNS,
    _STD_SUFFIXES,
    MAX_REPORTED,
    REQUIRED_COLUMNS,
    DomainWarning,
    LogError,
    LogMeta,
    WheelLog,
)
from ._sidecar import grouser_geometry, read_sidecar, sidecar_path, wheel_geometry

__all__ = ["load_log", "out_of_domain_rows", "format_lines", "DOMAIN_MODES"]

# --------------------------------------------------------------------------
# reading


def _parse_float(text: str) -> float | None:
    """Parse a CSV cell; None for non-numeric."""
    if "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


#: Allowed values of `out_of_domain` (load_log, fit_soil).
DOMAIN_MODES = ("drop", "keep", "error")


def out_of_domain_rows(slip_angle) -> tuple[np.ndarray, str]:
    """Rows outside the model's soil-independent domain, and why.

    The model needs |slip angle| < 90 deg (SPEC §2: beta = atan(v_y/v_x));
    slip and load ranges are errors of the file, checked by `load_log`.

    Args:
        slip_angle: Slip angles (rad).

    Returns:
        (bool mask, reason text).
    """
    bad = ~(np.abs(np.asarray(slip_angle, float)) < 0.5 * math.pi)
    return bad, "|slip angle| >= 90 deg is outside the model's domain"


def format_lines(lines: Sequence[int], limit: int = MAX_REPORTED) -> str:
    """'2, 3, 9' or '2, 3, ... and 7 more' for a warning or an error message."""
    shown = ", ".join(str(int(n)) for n in lines[:limit])
    return shown + (f", ... and {len(lines) - limit} more" if len(lines) > limit else "")


def load_log(
    path: str | os.PathLike[str],
    radius: float | None = None,
    width: float | None = None,
    *,
    out_of_domain: str = "drop",
) -> WheelLog:
    """Read and validate a single-wheel log (CSV + sidecar TOML).

    Args:
        path: The CSV file. Its sidecar is the same path with suffix
            ``.toml`` (keys ``radius_m`` (m), ``width_m`` (m), optional
            ``name``); the sidecar may be absent when both geometry arguments
            are given.
        radius: Wheel radius (m); overrides the sidecar's ``radius_m``.
        width: Wheel width (m); overrides the sidecar's ``width_m``.
        out_of_domain: Rows outside the model's domain (|slip angle| >= 90
            deg, where the model is undefined): ``"drop"`` (default) leaves
            them out with a :class:`DomainWarning` that counts them and
            names their lines (recorded in ``meta.dropped``); ``"keep"``
            keeps them (a fit then leaves them out); ``"error"`` raises.

    Returns:
        A 1-D :class:`WheelLog` (all rows real: ``mask`` all True), float64
        numpy arrays in SI units (slip angle in rad); ``meta.lines`` holds
        each row's CSV line.

    Raises:
        LogError: Listing every problem found with file, line (header = 1)
            and column: missing required column, empty file or no data rows,
            wrong number of fields, empty/non-numeric/NaN/inf value in a
            known column, slip outside [-1, 1], non-positive load, negative
            std, duplicate column names, missing or non-positive radius/width;
            with ``out_of_domain="error"`` also rows outside the domain.
        ValueError: Unknown `out_of_domain`.
        FileNotFoundError: ``path`` does not exist.

    Warns:
        DomainWarning: Rows left out (``out_of_domain="drop"``).
    """
    if out_of_domain not in DOMAIN_MODES:
        raise ValueError(f"out_of_domain must be one of {DOMAIN_MODES}, got {out_of_domain!r}")
    log = _read_log(Path(path), radius, width)
    bad, reason = out_of_domain_rows(log.slip_angle)
    if out_of_domain == "keep" or not bad.any():
        return log
    lines = log.meta.lines[bad]
    if out_of_domain == "error":
        deg = np.degrees(log.slip_angle[bad])
        raise LogError(
            path,
            [
                (int(n), "slip_angle_deg", f"slip angle {d:.6g} deg: {reason}")
                for n, d in zip(lines, deg, strict=True)
            ],
        )
    keep = ~bad
    meta = dataclasses.replace(
        log.meta,
        extra={k: v[keep] for k, v in log.meta.extra.items()},
        lines=log.meta.lines[keep],
        dropped=tuple((int(n), reason) for n in lines),
    )
    warnings.warn(
        f"{path}: {int(bad.sum())} of {bad.size} rows left out, {reason} "
        f"(lines {format_lines(lines)}); load_log(..., out_of_domain='keep') "
        "keeps them",
        DomainWarning,
        stacklevel=2,
    )
    return WheelLog(**{f: np.asarray(getattr(log, f))[keep] for f in _ARRAY_FIELDS}, meta=meta)


def _read_log(path: Path, radius: float | None, width: float | None) -> WheelLog:
    """`load_log` without the domain check: every valid row, with its line."""
    sidecar = read_sidecar(path)
    wheel_radius, wheel_width = wheel_geometry(path, sidecar, radius, width)
    grouser_height, grouser_count = grouser_geometry(path, sidecar, wheel_radius)
    name = sidecar.get("name", path.stem)
    if not isinstance(name, str):
        raise LogError(sidecar_path(path), [(None, "name", f"expected a string, got {name!r}")])

    problems: list[tuple[int | None, str | None, str]] = []
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header: list[str] | None = None
        rows: list[tuple[int, list[str]]] = []
        try:
            for record in reader:
                if not record or all(not c.strip() for c in record):
                    continue  # blank line
                if header is None:
                    header = [c.strip() for c in record]
                    header_line = reader.line_num
                else:
                    rows.append((reader.line_num, record))
        except csv.Error as e:
            raise LogError(path, [(reader.line_num, None, f"CSV syntax error: {e}")]) from e

    if header is None:
        raise LogError(path, [(None, None, "empty file: no header and no data rows")])

    seen: dict[str, int] = {}
    for i, col in enumerate(header):
        if col == "":
            problems.append((header_line, None, f"header field {i + 1} is empty"))
        elif col in seen:
            problems.append((header_line, col, "duplicate column name"))
        seen.setdefault(col, i)
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    for c in missing:
        problems.append(
            (header_line, c, f"missing required column; available columns: {', '.join(header)}")
        )
    if problems:
        raise LogError(path, problems)
    if not rows:
        raise LogError(path, [(header_line, None, "no data rows (only a header)")])

    n = len(rows)
    ncol = len(header)
    cells: dict[str, list[str]] = {c: [""] * n for c in header}
    for r, (line, record) in enumerate(rows):
        if len(record) != ncol:
            problems.append(
                (line, None, f"expected {ncol} fields (as in the header), got {len(record)}")
            )
        for c, i in seen.items():
            if i < len(record):
                cells[c][r] = record[i].strip()

    lines = [line for line, _ in rows]
    values: dict[str, np.ndarray] = {}
    present: dict[str, np.ndarray] = {}

    def numeric(col: str, required: bool) -> None:
        out = np.zeros(n)
        has = np.zeros(n, dtype=bool)
        for r, text in enumerate(cells[col]):
            if text == "":
                if required:
                    problems.append((lines[r], col, "missing value (required column)"))
                continue
            v = _parse_float(text)
            if v is None:
                problems.append((lines[r], col, f"non-numeric value {text!r}"))
            elif not math.isfinite(v):
                problems.append(
                    (
                        lines[r],
                        col,
                        f"value {text!r} is not finite"
                        + ("" if required else " (leave the cell empty for 'not measured')"),
                    )
                )
            else:
                out[r] = v
                has[r] = True
        values[col] = out
        present[col] = has

    for col in header:
        if col in REQUIRED_COLUMNS:
            numeric(col, required=True)
        elif col in _OPTIONAL_VALUES or col.endswith(_STD_SUFFIXES):
            numeric(col, required=False)

    # range checks (only on cells that parsed)
    for r in range(n):
        if present["slip"][r] and not -1.0 <= values["slip"][r] <= 1.0:
            problems.append((lines[r], "slip", f"slip {cells['slip'][r]} outside [-1, 1]"))
        if present["load_n"][r] and values["load_n"][r] <= 0.0:
            problems.append((lines[r], "load_n", f"load {cells['load_n'][r]} N is not positive"))
        for col in header:
            if col.endswith(_STD_SUFFIXES) and present[col][r] and values[col][r] < 0.0:
                problems.append((lines[r], col, f"standard deviation {cells[col][r]} is negative"))
    if problems:
        problems.sort(key=lambda p: (p[0] or 0, header.index(p[1]) if p[1] in seen else -1))
        raise LogError(path, problems)

    extra: dict[str, np.ndarray] = {}
    for col in header:
        if col in _KNOWN_COLUMNS:
            continue
        if col in values:  # other *_std_* columns: validated, numeric
            arr = np.where(present[col], values[col], np.nan)
        else:
            arr = _extra_array(cells[col])
        extra[col] = arr

    def opt(col: str) -> tuple[np.ndarray, np.ndarray]:
        if col in values:
            return values[col], present[col]
        return np.zeros(n), np.zeros(n, dtype=bool)

    side_force, has_side_force = opt("side_force_n")
    torque, has_torque = opt("torque_nm")
    sinkage, has_sinkage = opt("sinkage_m")
    stds = {field: opt(col)[0] for col, field in _STD_COLUMNS.items()}

    meta = LogMeta(
        radius=wheel_radius,
        width=wheel_width,
        name=name,
        source=str(path),
        extra=extra,
        lines=np.asarray(lines, dtype=np.int64),
        grouser_height=grouser_height,
        grouser_count=grouser_count,
    )
    return WheelLog(
        slip=values["slip"],
        slip_angle=np.deg2rad(values["slip_angle_deg"]),
        load=values["load_n"],
        drawbar_pull=values["drawbar_pull_n"],
        side_force=side_force,
        torque=torque,
        sinkage=sinkage,
        **stds,
        has_side_force=has_side_force,
        has_torque=has_torque,
        has_sinkage=has_sinkage,
        mask=np.ones(n, dtype=bool),
        meta=meta,
    )


def _extra_array(cells: list[str]) -> np.ndarray:
    out = np.empty(len(cells))
    for i, text in enumerate(cells):
        if text == "":
            out[i] = np.nan
            continue
        v = _parse_float(text)
        if v is None:
            return np.array(cells, dtype=str)
        out[i] = v
    return out
