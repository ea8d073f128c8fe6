"""Single-wheel test logs: reading, validating, writing, padding (SPEC.md §8).

A log is a CSV file with one row per steady-state test and a sidecar TOML
file ``<stem>.toml`` carrying the wheel geometry::

    slip,slip_angle_deg,load_n,drawbar_pull_n,side_force_n,drawbar_pull_std_n
    0.2,0.0,24.3,0.79,-0.42,1.36
    ...

    # <stem>.toml
    radius_m = 0.058
    width_m = 0.05
    name = "CMU K10-mini smooth wheel on sand"   # optional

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

Pytree design:
    :class:`WheelLog` is a ``NamedTuple``, hence a JAX pytree, whose array
    fields are the leaves (numpy arrays; JAX converts them on entry to
    ``jit``/``vmap``). Its last field ``meta`` holds the static metadata
    (:class:`LogMeta`: radius, width, name, source path, extra columns).
    ``LogMeta`` is registered as a pytree node with *no children* whose aux
    data is the object itself, so metadata is never traced, travels in the
    treedef (jit re-traces if it changes) and survives ``tree_map``. A batch
    made by :func:`pad_logs` stores a tuple of ``LogMeta`` (one per log), so
    the wheel geometry of a batch is static too; to vmap a physics call over
    logs with different wheels, pass ``batch.radius``/``batch.width`` (numpy
    arrays, one per log) as explicit vmapped arguments.

Errors:
    Every problem found in a file is raised as one :class:`LogError` whose
    message names the file, the 1-based line number (header = line 1) and
    the column of every bad cell (first 20 shown, plus a count of the rest).
    Rows are never dropped silently.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

__all__ = [
    "LogError",
    "LogMeta",
    "WheelLog",
    "ResidualScales",
    "load_log",
    "save_log",
    "residual_scales",
    "pad_log",
    "pad_logs",
    "concat_logs",
    "select",
    "builtin_log",
    "builtin_log_names",
]

#: Problems shown in a :class:`LogError` message before "... and N more".
MAX_REPORTED = 20

REQUIRED_COLUMNS = ("slip", "slip_angle_deg", "load_n", "drawbar_pull_n")
# column -> WheelLog field, for optional measured quantities (with has_* mask)
_OPTIONAL_VALUES = {
    "side_force_n": "side_force",
    "torque_nm": "torque",
    "sinkage_m": "sinkage",
}
# column -> WheelLog field, for standard deviations
_STD_COLUMNS = {
    "drawbar_pull_std_n": "drawbar_pull_std",
    "side_force_std_n": "side_force_std",
    "torque_std_nm": "torque_std",
    "sinkage_std_m": "sinkage_std",
}
_STD_SUFFIXES = ("_std_n", "_std_nm", "_std_m")
_KNOWN_COLUMNS = set(REQUIRED_COLUMNS) | set(_OPTIONAL_VALUES) | set(_STD_COLUMNS)

# Finite, harmless values for padding rows (mask False).
_PAD_VALUES = {
    "slip": 0.0,
    "slip_angle": 0.0,
    "load": 1.0,
    "drawbar_pull": 0.0,
    "side_force": 0.0,
    "torque": 0.0,
    "sinkage": 0.0,
    "drawbar_pull_std": 0.0,
    "side_force_std": 0.0,
    "torque_std": 0.0,
    "sinkage_std": 0.0,
}


class LogError(ValueError):
    """A log file (CSV or sidecar TOML) is malformed.

    Attributes:
        path: The file at fault.
        problems: Every problem found, as ``(line, column, message)`` tuples;
            ``line`` is 1-based (header = 1) or ``None`` when it does not
            apply, ``column`` is a column/key name or ``None``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        problems: Sequence[tuple[int | None, str | None, str]],
    ) -> None:
        self.path = str(path)
        self.problems = list(problems)
        super().__init__(self._format())

    def _format(self) -> str:
        n = len(self.problems)
        lines = [f"{self.path}: {n} problem{'s' if n != 1 else ''}:"]
        for line, column, message in self.problems[:MAX_REPORTED]:
            where = []
            if line is not None:
                where.append(f"line {line}")
            if column is not None:
                where.append(f"column {column!r}")
            prefix = ", ".join(where)
            lines.append(f"  {prefix}: {message}" if prefix else f"  {message}")
        if n > MAX_REPORTED:
            lines.append(f"  ... and {n - MAX_REPORTED} more")
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True, eq=False)
class LogMeta:
    """Static (never traced) metadata of one log.

    Attributes:
        radius: Wheel radius (m).
        width: Wheel width (m).
        name: Human-readable name (sidecar ``name``, else the file stem).
        source: Path of the CSV it was read from, or ``None``.
        extra: Columns that are not part of the fit, as numpy arrays of the
            log's real rows (float64 where every cell is numeric or empty,
            empty cells -> NaN; otherwise str arrays). Never padded.
    """

    radius: float
    width: float
    name: str = ""
    source: str | None = None
    extra: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)

    def _key(self) -> tuple[Any, ...]:
        return (self.radius, self.width, self.name, self.source, tuple(self.extra))

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LogMeta):
            return NotImplemented
        if self._key() != other._key():
            return False
        for k, a in self.extra.items():
            b = other.extra[k]
            if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
                return False
            if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                return False
        return True


jax.tree_util.register_pytree_node(
    LogMeta,
    lambda meta: ((), meta),
    lambda meta, _children: meta,
)


class WheelLog(NamedTuple):
    """One single-wheel log (1-D fields, one entry per row) or a batch of logs.

    For a batch from :func:`pad_logs` every array field has shape
    ``(n_logs, length)`` and ``meta`` is a tuple of :class:`LogMeta`.

    Attributes:
        slip: Longitudinal slip (-), in [-1, 1]; -1 = locked wheel.
        slip_angle: Slip angle (rad), converted from ``slip_angle_deg``.
        load: Vertical load (N), > 0.
        drawbar_pull: Drawbar pull (N).
        side_force: Side force (N); 0.0 where ``has_side_force`` is False.
        torque: Driving torque (N·m); 0.0 where ``has_torque`` is False.
        sinkage: Sinkage (m); 0.0 where ``has_sinkage`` is False.
        drawbar_pull_std: Std of drawbar pull (N); 0.0 = unknown.
        side_force_std: Std of side force (N); 0.0 = unknown.
        torque_std: Std of torque (N·m); 0.0 = unknown.
        sinkage_std: Std of sinkage (m); 0.0 = unknown.
        has_side_force: True where the row has a side-force value.
        has_torque: True where the row has a torque value.
        has_sinkage: True where the row has a sinkage value.
        mask: True for real rows, False for padding rows.
        meta: Static metadata (:class:`LogMeta`, or a tuple of them for a
            batch); a pytree node without leaves.
    """

    slip: np.ndarray
    slip_angle: np.ndarray
    load: np.ndarray
    drawbar_pull: np.ndarray
    side_force: np.ndarray
    torque: np.ndarray
    sinkage: np.ndarray
    drawbar_pull_std: np.ndarray
    side_force_std: np.ndarray
    torque_std: np.ndarray
    sinkage_std: np.ndarray
    has_side_force: np.ndarray
    has_torque: np.ndarray
    has_sinkage: np.ndarray
    mask: np.ndarray
    meta: Any

    @property
    def is_batch(self) -> bool:
        """Whether this is a stacked batch of logs (``meta`` is a tuple)."""
        return isinstance(self.meta, tuple)

    @property
    def radius(self) -> float | np.ndarray:
        """Wheel radius (m): a float, or one per log for a batch."""
        if self.is_batch:
            return np.array([m.radius for m in self.meta])
        return self.meta.radius

    @property
    def width(self) -> float | np.ndarray:
        """Wheel width (m): a float, or one per log for a batch."""
        if self.is_batch:
            return np.array([m.width for m in self.meta])
        return self.meta.width

    @property
    def name(self) -> str | tuple[str, ...]:
        """Log name (a tuple of names for a batch)."""
        if self.is_batch:
            return tuple(m.name for m in self.meta)
        return self.meta.name

    @property
    def source(self) -> str | None | tuple[str | None, ...]:
        """Source CSV path (a tuple for a batch)."""
        if self.is_batch:
            return tuple(m.source for m in self.meta)
        return self.meta.source

    @property
    def extra(self) -> Mapping[str, np.ndarray] | tuple[Mapping[str, np.ndarray], ...]:
        """Extra (non-fit) columns of the real rows (a tuple for a batch)."""
        if self.is_batch:
            return tuple(m.extra for m in self.meta)
        return self.meta.extra

    @property
    def n_rows(self) -> int | np.ndarray:
        """Number of real (mask True) rows; one per log for a batch."""
        n = np.sum(np.asarray(self.mask), axis=-1)
        return int(n) if np.ndim(n) == 0 else n


_ARRAY_FIELDS = WheelLog._fields[:-1]
_BOOL_FIELDS = ("has_side_force", "has_torque", "has_sinkage", "mask")


# --------------------------------------------------------------------------
# reading


def _sidecar_path(path: Path) -> Path:
    return path.with_suffix(".toml")


def _read_sidecar(path: Path) -> dict[str, Any]:
    side = _sidecar_path(path)
    if not side.exists():
        return {}
    try:
        with open(side, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise LogError(side, [(None, None, f"invalid TOML: {e}")]) from e


def _geometry(
    path: Path, sidecar: Mapping[str, Any], radius: float | None, width: float | None
) -> tuple[float, float]:
    side = _sidecar_path(path)
    problems: list[tuple[int | None, str | None, str]] = []
    values = {}
    for arg_name, key, arg in (("radius", "radius_m", radius), ("width", "width_m", width)):
        if arg is not None:
            value, origin = arg, f"argument {arg_name}="
        elif key in sidecar:
            value, origin = sidecar[key], f"{side.name} key {key}"
        else:
            problems.append(
                (None, key, f"wheel {arg_name} not given: pass {arg_name}= (m) or put "
                 f"'{key} = ...' in the sidecar {side}"
                 + ("" if side.exists() else " (which does not exist)"))
            )
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            problems.append((None, key, f"{origin}: expected a number (m), got {value!r}"))
            continue
        value = float(value)
        if not math.isfinite(value) or value <= 0.0:
            problems.append((None, key, f"{origin}: must be a positive finite length (m), got {value!r}"))
            continue
        values[arg_name] = value
    if problems:
        raise LogError(path, problems)
    return values["radius"], values["width"]


def _parse_float(text: str) -> float | None:
    """Parse a CSV cell; None for non-numeric."""
    if "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def load_log(
    path: str | os.PathLike[str],
    radius: float | None = None,
    width: float | None = None,
) -> WheelLog:
    """Read and validate a single-wheel log (CSV + sidecar TOML).

    Args:
        path: The CSV file. Its sidecar is the same path with suffix
            ``.toml`` (keys ``radius_m`` (m), ``width_m`` (m), optional
            ``name``); the sidecar may be absent when both geometry arguments
            are given.
        radius: Wheel radius (m); overrides the sidecar's ``radius_m``.
        width: Wheel width (m); overrides the sidecar's ``width_m``.

    Returns:
        A 1-D :class:`WheelLog` (all rows real: ``mask`` all True), float64
        numpy arrays in SI units (slip angle in rad).

    Raises:
        LogError: Listing every problem found with file, line (header = 1)
            and column: missing required column, empty file or no data rows,
            wrong number of fields, empty/non-numeric/NaN/inf value in a
            known column, slip outside [-1, 1], non-positive load, negative
            std, duplicate column names, missing or non-positive radius/width.
        FileNotFoundError: ``path`` does not exist.
    """
    path = Path(path)
    sidecar = _read_sidecar(path)
    wheel_radius, wheel_width = _geometry(path, sidecar, radius, width)
    name = sidecar.get("name", path.stem)
    if not isinstance(name, str):
        raise LogError(_sidecar_path(path), [(None, "name", f"expected a string, got {name!r}")])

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
            problems.append((line, None, f"expected {ncol} fields (as in the header), got {len(record)}"))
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
                    (lines[r], col, f"value {text!r} is not finite"
                     + ("" if required else " (leave the cell empty for 'not measured')"))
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
        radius=wheel_radius, width=wheel_width, name=name, source=str(path), extra=extra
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


# --------------------------------------------------------------------------
# writing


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
    escapes = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n",
               "\f": "\\f", "\r": "\\r"}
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
    if log.is_batch:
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

    with open(_sidecar_path(path), "w", encoding="utf-8") as f:
        f.write(f"radius_m = {_fmt(log.meta.radius)}\n")
        f.write(f"width_m = {_fmt(log.meta.width)}\n")
        f.write(f"name = {_toml_string(log.meta.name)}\n")


# --------------------------------------------------------------------------
# weights


class ResidualScales(NamedTuple):
    """Per-row residual scales (sigmas), same shape as the log's fields.

    Attributes:
        drawbar_pull: Sigma for drawbar-pull residuals (N), > 0.
        side_force: Sigma for side-force residuals (N), > 0.
    """

    drawbar_pull: np.ndarray
    side_force: np.ndarray


def _scale(std: np.ndarray, valid: np.ndarray, floor: np.ndarray) -> np.ndarray:
    usable = (std > 0) & valid
    # fallback per log (last axis): median of that log's usable stds, else 0
    masked = np.where(usable, std, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slice
        med = np.nanmedian(masked, axis=-1, keepdims=True)
    med = np.where(np.isnan(med), 0.0, med)
    s = np.where(usable, std, med)
    return np.sqrt(s**2 + floor**2)


def residual_scales(log: WheelLog, rel_floor: float = 0.02) -> ResidualScales:
    """Per-row sigmas for weighting drawbar-pull and side-force residuals.

    ``sigma = sqrt(s**2 + (rel_floor * load)**2)`` where ``s`` is the row's
    std when it is given and > 0. Rows whose std is 0 or absent fall back to
    the median of the positive stds of the same quantity in the same log
    (over real rows; per log for a batch), or to 0 when the log has none, so
    the sigma is then just the floor. The floor ``rel_floor * load`` keeps
    every sigma positive so no single small or zero std dominates a fit.
    Padding rows get finite sigmas (load 1 N there) and should be masked out
    by the caller via ``log.mask``.

    Args:
        log: A :class:`WheelLog` (single or batch).
        rel_floor: Floor as a fraction of the row's load (-), > 0.

    Returns:
        :class:`ResidualScales` of numpy arrays (N), shaped like ``log.load``.

    Raises:
        ValueError: ``rel_floor`` is not positive.
    """
    if not rel_floor > 0:
        raise ValueError(f"rel_floor must be > 0, got {rel_floor!r}")
    load = np.asarray(log.load, dtype=float)
    floor = rel_floor * np.abs(load)
    mask = np.asarray(log.mask, dtype=bool)
    dp = _scale(np.asarray(log.drawbar_pull_std, dtype=float), mask, floor)
    sf = _scale(
        np.asarray(log.side_force_std, dtype=float),
        mask & np.asarray(log.has_side_force, dtype=bool),
        floor,
    )
    return ResidualScales(drawbar_pull=dp, side_force=sf)


# --------------------------------------------------------------------------
# padding, stacking, selection


def _check_single(log: WheelLog, func: str) -> None:
    if log.is_batch:
        raise ValueError(f"{func} needs single logs, not a batch")


def pad_log(log: WheelLog, length: int) -> WheelLog:
    """Pad one log to ``length`` rows with finite ``mask=False`` rows.

    Padding rows have slip 0, slip angle 0 rad, load 1 N, all other values
    0, all ``has_*`` False. ``meta`` (and its ``extra``) is unchanged.

    Args:
        log: A 1-D :class:`WheelLog`.
        length: Number of rows (-) after padding, >= the log's row count.

    Returns:
        The padded 1-D log.

    Raises:
        ValueError: ``log`` is longer than ``length`` or is a batch.
    """
    _check_single(log, "pad_log")
    n = np.shape(log.mask)[0]
    if length < n:
        raise ValueError(f"log {log.meta.name!r} has {n} rows, more than length={length}")
    k = length - n
    out = {}
    for f in _ARRAY_FIELDS:
        arr = np.asarray(getattr(log, f))
        pad = np.zeros(k, dtype=bool) if f in _BOOL_FIELDS else np.full(k, _PAD_VALUES[f])
        out[f] = np.concatenate([arr, pad])
    return WheelLog(**out, meta=log.meta)


def pad_logs(logs: Sequence[WheelLog], length: int | None = None) -> WheelLog:
    """Pad logs to a common length and stack them into one batched log.

    Args:
        logs: 1-D :class:`WheelLog` objects (at least one).
        length: Rows (-) per log after padding; default: the longest log.

    Returns:
        A batched :class:`WheelLog`: every array field has shape
        ``(len(logs), length)`` (leading axis = log index), ``mask`` False on
        padding rows, ``meta`` a tuple of the logs' :class:`LogMeta`. Suitable
        for ``jax.vmap`` over logs.

    Raises:
        ValueError: ``logs`` is empty, contains a batch, or a log is longer
            than ``length``.
    """
    if not logs:
        raise ValueError("pad_logs needs at least one log")
    for log in logs:
        _check_single(log, "pad_logs")
    if length is None:
        length = max(np.shape(log.mask)[0] for log in logs)
    padded = [pad_log(log, length) for log in logs]
    out = {f: np.stack([np.asarray(getattr(p, f)) for p in padded]) for f in _ARRAY_FIELDS}
    return WheelLog(**out, meta=tuple(p.meta for p in padded))


def _real_rows(log: WheelLog, keep: np.ndarray, meta: LogMeta) -> WheelLog:
    return WheelLog(**{f: np.asarray(getattr(log, f))[keep] for f in _ARRAY_FIELDS}, meta=meta)


def _extra_for_rows(log: WheelLog, keep: np.ndarray) -> dict[str, np.ndarray]:
    """Slice extra columns (which cover the real rows only) by a full-row mask."""
    real = np.asarray(log.mask, dtype=bool)
    sub = keep[real]
    return {k: np.asarray(v)[sub] for k, v in log.meta.extra.items()}


def concat_logs(logs: Sequence[WheelLog], name: str | None = None) -> WheelLog:
    """Concatenate the real rows of logs of the same wheel into one 1-D log.

    Extra columns missing from some logs are filled with NaN (numeric) or
    ``""`` (text) for those logs' rows.

    Args:
        logs: 1-D :class:`WheelLog` objects (at least one) with equal radius
            (m) and width (m).
        name: Name of the result; default: the names joined with ``" + "``.

    Returns:
        A 1-D log (``mask`` all True, ``source`` None unless a single log).

    Raises:
        ValueError: ``logs`` is empty, contains a batch, or wheels differ.
    """
    if not logs:
        raise ValueError("concat_logs needs at least one log")
    for log in logs:
        _check_single(log, "concat_logs")
    r0, w0 = logs[0].meta.radius, logs[0].meta.width
    for log in logs[1:]:
        if (log.meta.radius, log.meta.width) != (r0, w0):
            raise ValueError(
                f"cannot concatenate logs of different wheels: {logs[0].meta.name!r} "
                f"(r={r0} m, b={w0} m) vs {log.meta.name!r} "
                f"(r={log.meta.radius} m, b={log.meta.width} m); use pad_logs instead"
            )
    reals = [np.asarray(log.mask, dtype=bool) for log in logs]
    out = {
        f: np.concatenate([np.asarray(getattr(log, f))[m] for log, m in zip(logs, reals)])
        for f in _ARRAY_FIELDS
    }
    keys: list[str] = []
    for log in logs:
        keys += [k for k in log.meta.extra if k not in keys]
    extra = {}
    for k in keys:
        parts = []
        text = any(k in log.meta.extra and np.asarray(log.meta.extra[k]).dtype.kind != "f"
                   for log in logs)
        for log, m in zip(logs, reals):
            nreal = int(m.sum())
            if k in log.meta.extra:
                arr = np.asarray(log.meta.extra[k])
                parts.append(arr.astype(str) if text else arr)
            else:
                parts.append(np.full(nreal, "") if text else np.full(nreal, np.nan))
        extra[k] = np.concatenate(parts)
    if name is None:
        name = " + ".join(log.meta.name for log in logs)
    source = logs[0].meta.source if len(logs) == 1 else None
    meta = LogMeta(radius=r0, width=w0, name=name, source=source, extra=extra)
    return WheelLog(**out, meta=meta)


def select(
    log: WheelLog,
    *,
    slip_min: float = -1.0,
    slip_max: float = 1.0,
    min_slip_angle: float | None = None,
    max_slip_angle: float | None = None,
    angle_tol: float = float(np.deg2rad(1.0)),
) -> WheelLog:
    """Keep the real rows within a slip and slip-angle window.

    Slip angles are compared by magnitude, ``|slip_angle|``, with tolerance
    ``angle_tol`` because test rigs log nominal angles with jitter (the CMU
    data has up to ±0.6° around its 15° steps, and -0.18° for 0°). Slip
    bounds are exact: the CMU "zero-slip" rows scatter ±0.006 around 0, so
    use e.g. ``slip_min=-0.01`` to keep them in a driving-slip selection.

    Example:
        ``select(log, slip_min=-0.01, max_slip_angle=np.deg2rad(30))``
        keeps driving (and zero) slips at slip angles up to 30°.

    Args:
        log: A 1-D :class:`WheelLog`.
        slip_min: Smallest slip (-) kept, inclusive.
        slip_max: Largest slip (-) kept, inclusive.
        min_slip_angle: Smallest ``|slip_angle|`` (rad) kept, minus
            ``angle_tol``; None = no bound.
        max_slip_angle: Largest ``|slip_angle|`` (rad) kept, plus
            ``angle_tol``; None = no bound.
        angle_tol: Tolerance (rad) on the slip-angle bounds; default 1°.

    Returns:
        A 1-D log with only the selected real rows (padding rows dropped),
        extra columns sliced accordingly. It may have zero rows; check
        ``n_rows`` before fitting.

    Raises:
        ValueError: ``log`` is a batch.
    """
    _check_single(log, "select")
    slip = np.asarray(log.slip)
    ang = np.abs(np.asarray(log.slip_angle))
    keep = np.asarray(log.mask, dtype=bool) & (slip >= slip_min) & (slip <= slip_max)
    if min_slip_angle is not None:
        keep &= ang >= min_slip_angle - angle_tol
    if max_slip_angle is not None:
        keep &= ang <= max_slip_angle + angle_tol
    meta = dataclasses.replace(log.meta, extra=_extra_for_rows(log, keep))
    return _real_rows(log, keep, meta)


# --------------------------------------------------------------------------
# shipped data


def builtin_log_names() -> list[str]:
    """Names accepted by :func:`builtin_log`, e.g. ``"cmu_k10mini/smooth"``."""
    root = resources.files(__package__) / "data"
    names = []
    for d in sorted(root.iterdir(), key=lambda t: t.name):
        if d.is_dir():
            for f in sorted(d.iterdir(), key=lambda t: t.name):
                if f.name.endswith(".csv"):
                    names.append(f"{d.name}/{f.name[:-4]}")
    return names


def builtin_log(name: str) -> Path:
    """Path of a log shipped with the package.

    Args:
        name: ``"<dataset>/<log>"``, e.g. ``"cmu_k10mini/smooth"`` or
            ``"cmu_k10mini/grouser"`` (see :func:`builtin_log_names`).

    Returns:
        Path of the CSV (its sidecar TOML lies next to it); pass it to
        :func:`load_log`.

    Raises:
        ValueError: Unknown name (the message lists the available ones).
    """
    names = builtin_log_names()
    if name.removesuffix(".csv") not in names:
        raise ValueError(f"unknown built-in log {name!r}; available: {', '.join(names)}")
    dataset, log = name.removesuffix(".csv").split("/")
    res = resources.files(__package__) / "data" / dataset / f"{log}.csv"
    return Path(str(res))
