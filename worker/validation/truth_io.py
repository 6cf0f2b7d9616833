"""Ground-truth trajectories for validation: monoshot ``truth.csv`` and OptiTrack Motive CSV exports.

Two formats are read into one value type, :class:`Truth` (times in seconds, positions in metres in the
world frame, Y up):

- ``monoshot``: the renderer's ``truth.csv`` with the header ``time_s,x,y,z[,phase]`` (240 Hz, metres;
  ``phase`` is ``hand``, ``flight`` or ``after`` and is used only to report the release heuristic's
  delay, never to find the release).
- ``motive``: a CSV exported by OptiTrack Motive. Its header spans several lines: a first line of take
  metadata as ``key,value`` pairs (``Format Version``, ``Capture Frame Rate``, ``Length Units``, ...),
  a blank line, then rows whose label is ``Type``, ``Name``, ``ID``, a row of ``Rotation``/``Position``
  and the column row ``Frame,Time (Seconds),X,Y,Z,...``. One rigid body's (or marker's) ``Position``
  X/Y/Z columns are picked by name; units come from ``Length Units`` (mm, cm or m). Frames where
  Motive lost the body are empty cells and become NaN.

Mocap frames rarely match ours, so an axis remap ``p_ours = M @ p_file`` can be given as a string
(``"x,y,-z"``, ``"z,y,x"``, 9 numbers ``"1,0,0,0,1,0,0,0,-1"`` or rows ``"1,0,0;0,1,0;0,0,-1"``) or a
(3, 3) array. It is applied after unit conversion.
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from worker.pipeline.errors import TruthError

logger = logging.getLogger(__name__)

TruthFormat = str  # "auto" | "monoshot" | "motive"

_UNIT_SCALE = {
    "meters": 1.0, "meter": 1.0, "metres": 1.0, "metre": 1.0, "m": 1.0,
    "millimeters": 1e-3, "millimeter": 1e-3, "millimetres": 1e-3, "millimetre": 1e-3, "mm": 1e-3,
    "centimeters": 1e-2, "centimeter": 1e-2, "centimetres": 1e-2, "centimetre": 1e-2, "cm": 1e-2,
}
_PHASES = ("hand", "flight", "after")


@dataclass(frozen=True)
class Truth:
    """A ground-truth ball trajectory.

    Attributes:
        times_s: float64 (N,) strictly increasing sample times, seconds (the truth's own time base).
        xyz: float64 (N, 3) ball centre, metres, world frame (Y up); NaN rows where tracking was lost.
        phase: (N,) str array (``hand``/``flight``/``after``) or None when the file has no phase.
        source: where it came from (a path or a description).
        fmt: ``monoshot`` or ``motive``.
        rigid_body: the Motive body whose columns were read (None for monoshot files).
    """

    times_s: np.ndarray
    xyz: np.ndarray
    phase: np.ndarray | None = None
    source: str = ""
    fmt: str = "monoshot"
    rigid_body: str | None = None

    @property
    def rate_hz(self) -> float:
        """Sample rate, Hz: the mean of the ordinary steps (robust to times printed with few
        decimals and to missing rows)."""
        if self.times_s.size < 2 or self.times_s[-1] <= self.times_s[0]:
            return float("nan")
        d = np.diff(self.times_s)
        med = float(np.median(d))
        # The mean of the ordinary steps: rounding of printed times averages out, gaps are left out.
        ordinary = d[(d > 0.5 * med) & (d < 1.5 * med)]
        return float(1.0 / (ordinary.mean() if ordinary.size else med))

    def __len__(self) -> int:
        return int(self.times_s.shape[0])


# --------------------------------------------------------------------------------------------------
# Axis remap


_AXIS = {"x": 0, "y": 1, "z": 2}


def parse_axis_remap(spec: str | Sequence[float] | np.ndarray | None) -> np.ndarray | None:
    """Turn an axis-remap spec into a (3, 3) matrix M with ``p_ours = M @ p_file``.

    Args:
        spec: None; a string of three signed axis names (``"x,y,-z"``: our X is file X, our Y file Y,
            our Z minus file Z; ``"z,y,x"`` swaps X and Z); 9 numbers separated by commas or spaces, row
            major, rows optionally separated by ``;``; or an array-like of shape (3, 3) or (9,).

    Returns:
        float64 (3, 3) or None for None.

    Raises:
        TruthError: when the spec cannot be read or the matrix is singular.
    """
    if spec is None:
        return None
    if isinstance(spec, str):
        text = spec.strip().lower()
        if not text:
            return None
        parts = [p for p in re.split(r"[,;\s]+", text) if p]
        if len(parts) == 3 and all(re.fullmatch(r"[+-]?[xyz]", p) for p in parts):
            m = np.zeros((3, 3))
            for row, p in enumerate(parts):
                sign = -1.0 if p.startswith("-") else 1.0
                m[row, _AXIS[p[-1]]] = sign
        elif len(parts) == 9:
            try:
                m = np.array([float(p) for p in parts]).reshape(3, 3)
            except ValueError as exc:
                raise TruthError(f"axis remap {spec!r}: cannot read the 9 numbers ({exc})") from exc
        else:
            raise TruthError(f"axis remap {spec!r}: give three signed axes like 'x,y,-z' or 9 numbers "
                             "(a row-major 3x3 matrix, e.g. '1,0,0;0,1,0;0,0,-1')")
    else:
        m = np.asarray(spec, dtype=np.float64)
        if m.size != 9:
            raise TruthError(f"axis remap must have 9 entries (a 3x3 matrix), got shape {m.shape}")
        m = m.reshape(3, 3)
    if not np.all(np.isfinite(m)) or abs(float(np.linalg.det(m))) < 1e-9:
        raise TruthError(f"axis remap {spec!r} is singular: each of our axes must come from a "
                         "different file axis")
    if float(np.linalg.det(m)) < 0:
        # Allowed (the study's own frame was mirrored), but worth a line in the log.
        logger.info("axis remap %r mirrors the frame (determinant < 0)", spec)
    return m


# --------------------------------------------------------------------------------------------------
# Loading


def load_truth(path: str | Path, fmt: TruthFormat = "auto", axis_remap: str | Sequence[float] | np.ndarray | None = None,
               rigid_body: str | None = None, length_units: str | None = None) -> Truth:
    """Read a ground-truth trajectory file.

    Args:
        path: a monoshot ``truth.csv`` or a Motive CSV export.
        fmt: ``auto`` (sniffed from the first line), ``monoshot`` or ``motive``.
        axis_remap: see :func:`parse_axis_remap`; applied after conversion to metres.
        rigid_body: Motive only: the rigid body (or marker) name whose Position columns to read; may be
            omitted when the file holds exactly one rigid body.
        length_units: override the file's units (``m``, ``cm``, ``mm``); Motive files state theirs in
            ``Length Units``, monoshot files are metres.

    Returns:
        The :class:`Truth`, samples sorted by time.

    Raises:
        TruthError: the file is missing, empty, of an unknown layout, or its numbers are unusable.
    """
    p = Path(path)
    if not p.is_file():
        raise TruthError(f"truth file not found: {p}")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TruthError(f"{p}: not a text CSV file ({exc.reason})") from exc
    except OSError as exc:
        raise TruthError(f"{p}: cannot read ({exc.strerror})") from exc
    return parse_truth_text(text, source=str(p), fmt=fmt, axis_remap=axis_remap, rigid_body=rigid_body,
                            length_units=length_units)


def parse_truth_text(text: str, source: str = "<text>", fmt: TruthFormat = "auto",
                     axis_remap: str | Sequence[float] | np.ndarray | None = None,
                     rigid_body: str | None = None, length_units: str | None = None) -> Truth:
    """:func:`load_truth` on the text of a file (same arguments; ``source`` names it in messages)."""
    rows = list(csv.reader(text.splitlines()))
    while rows and not any(c.strip() for c in rows[-1]):
        rows.pop()
    if not rows:
        raise TruthError(f"{source}: the file is empty")
    fmt = (fmt or "auto").lower()
    if fmt == "auto":
        fmt = sniff_format(rows, source)
    remap = parse_axis_remap(axis_remap)
    if fmt == "monoshot":
        truth = _parse_monoshot(rows, source, length_units)
    elif fmt == "motive":
        truth = _parse_motive(rows, source, rigid_body, length_units)
    else:
        raise TruthError(f"unknown truth format {fmt!r}: use auto, monoshot or motive")
    if remap is not None:
        xyz = truth.xyz @ remap.T
        truth = Truth(truth.times_s, xyz, truth.phase, truth.source, truth.fmt, truth.rigid_body)
    return truth


def sniff_format(rows: list[list[str]], source: str = "<text>") -> str:
    """``monoshot`` or ``motive`` from the first row of a CSV, else TruthError."""
    first = [c.strip().lower() for c in rows[0]]
    if first[:4] == ["time_s", "x", "y", "z"]:
        return "monoshot"
    if first and first[0] == "format version":
        return "motive"
    # A Motive export whose metadata line was cut off still has the Frame/Time column row.
    for r in rows[:12]:
        cells = [c.strip().lower() for c in r]
        if cells[:2] == ["frame", "time (seconds)"]:
            return "motive"
    raise TruthError(f"{source}: unknown truth layout: expected a monoshot truth.csv (header "
                     "'time_s,x,y,z,phase') or an OptiTrack Motive CSV export (first line 'Format Version,...')")


def _unit_scale(name: str, source: str) -> float:
    key = name.strip().lower()
    if key not in _UNIT_SCALE:
        raise TruthError(f"{source}: unknown length unit {name!r} (use m, cm or mm)")
    return _UNIT_SCALE[key]


def _to_float(cell: str) -> float:
    """A CSV cell as float; empty cells (lost tracking) are NaN."""
    c = cell.strip()
    if not c:
        return math.nan
    return float(c)


def _finish(times: np.ndarray, xyz: np.ndarray, phase: np.ndarray | None, source: str, fmt: str,
            body: str | None) -> Truth:
    """Common checks: enough samples, finite times, sorted, no duplicate times."""
    if times.size < 3:
        raise TruthError(f"{source}: only {times.size} data rows; a trajectory needs many more")
    if not np.all(np.isfinite(times)):
        bad = int(np.flatnonzero(~np.isfinite(times))[0])
        raise TruthError(f"{source}: data row {bad + 1} has no time")
    order = np.argsort(times, kind="stable")
    if np.any(order != np.arange(times.size)):
        logger.info("%s: rows were not in time order; sorted", source)
        times, xyz = times[order], xyz[order]
        phase = phase[order] if phase is not None else None
    if np.any(np.diff(times) <= 0):
        i = int(np.flatnonzero(np.diff(times) <= 0)[0])
        raise TruthError(f"{source}: duplicate time {times[i]:.6f} s (data rows {i + 1} and {i + 2})")
    finite = np.all(np.isfinite(xyz), axis=1)
    if int(finite.sum()) < 3:
        raise TruthError(f"{source}: no usable positions (every row is empty or not a number)")
    return Truth(times, xyz, phase, source, fmt, body)


def _parse_monoshot(rows: list[list[str]], source: str, length_units: str | None) -> Truth:
    header = [c.strip().lower() for c in rows[0]]
    if header[:4] != ["time_s", "x", "y", "z"]:
        raise TruthError(f"{source}: header must start with 'time_s,x,y,z' (got {','.join(rows[0])!r})")
    has_phase = len(header) > 4 and header[4] == "phase"
    scale = _unit_scale(length_units, source) if length_units else 1.0
    data = rows[1:]
    n = len(data)
    times = np.empty(n)
    xyz = np.empty((n, 3))
    phase = np.empty(n, dtype=object) if has_phase else None
    for i, r in enumerate(data):
        line = i + 2
        if len(r) < 4:
            raise TruthError(f"{source}: line {line} has {len(r)} fields, expected time_s,x,y,z")
        try:
            times[i] = _to_float(r[0])
            xyz[i] = [_to_float(r[1]), _to_float(r[2]), _to_float(r[3])]
        except ValueError as exc:
            raise TruthError(f"{source}: line {line}: not a number ({exc})") from exc
        if phase is not None:
            value = r[4].strip().lower() if len(r) > 4 else ""
            if value not in _PHASES:
                raise TruthError(f"{source}: line {line}: phase {value!r} is not one of hand, flight, after")
            phase[i] = value
    ph = phase.astype(str) if phase is not None else None
    return _finish(times, xyz * scale, ph, source, "monoshot", None)


def _motive_metadata(row: list[str]) -> dict[str, str]:
    """The first line of a Motive export: alternating key,value cells."""
    meta: dict[str, str] = {}
    cells = [c.strip() for c in row]
    for i in range(0, len(cells) - 1, 2):
        if cells[i]:
            meta[cells[i]] = cells[i + 1]
    return meta


def _row_label(row: list[str]) -> str:
    """The label of a Motive header row: the first non-empty cell among the first two."""
    for c in row[:2]:
        if c.strip():
            return c.strip().lower()
    return ""


def _parse_motive(rows: list[list[str]], source: str, rigid_body: str | None,
                  length_units: str | None) -> Truth:
    meta = _motive_metadata(rows[0]) if rows[0] and rows[0][0].strip().lower() == "format version" else {}
    # Locate the column row; the Type/Name/ID rows and the Rotation/Position row sit above it.
    col_idx = next((i for i, r in enumerate(rows[:40])
                    if [c.strip().lower() for c in r[:2]] == ["frame", "time (seconds)"]), None)
    if col_idx is None:
        raise TruthError(f"{source}: Motive export without the 'Frame,Time (Seconds),X,Y,Z' column row")
    labelled = {_row_label(r): r for r in rows[:col_idx]}
    for need in ("type", "name"):
        if need not in labelled:
            raise TruthError(f"{source}: Motive export without its '{need.title()}' header row")
    kind_row = rows[col_idx - 1]
    if not any(c.strip().lower() == "position" for c in kind_row):
        raise TruthError(f"{source}: Motive export without the Rotation/Position header row above 'Frame'")
    cols = rows[col_idx]
    width = len(cols)

    def cell(r: list[str], j: int) -> str:
        return r[j].strip() if j < len(r) else ""

    types, names = labelled["type"], labelled["name"]
    # Position columns per (type, name): {axis: column}
    bodies: dict[tuple[str, str], dict[str, int]] = {}
    for j in range(2, width):
        if cell(kind_row, j).lower() != "position":
            continue
        axis = cell(cols, j).lower()
        if axis not in _AXIS:
            continue
        key = (cell(types, j), cell(names, j))
        bodies.setdefault(key, {})[axis] = j
    complete = {k: v for k, v in bodies.items() if len(v) == 3}
    rigid = [k for k in complete if k[0].lower() == "rigid body"]
    if rigid_body is None:
        if len(rigid) == 1:
            chosen = rigid[0]
        elif not rigid:
            raise TruthError(f"{source}: no rigid body with Position X/Y/Z columns; pass --rigid-body with "
                             f"one of: {', '.join(sorted({k[1] for k in complete})) or 'none found'}")
        else:
            raise TruthError(f"{source}: {len(rigid)} rigid bodies; pick one with --rigid-body "
                             f"({', '.join(k[1] for k in rigid)})")
    else:
        # Prefer a rigid body of that name, then a (rigid body) marker of that name.
        want = rigid_body.strip().lower()
        matches = [k for k in complete if k[1].lower() == want]
        matches.sort(key=lambda k: 0 if k[0].lower() == "rigid body" else 1)
        if not matches:
            raise TruthError(f"{source}: no rigid body or marker named {rigid_body!r}; available: "
                             f"{', '.join(sorted({k[1] for k in complete}))}")
        chosen = matches[0]
    jx, jy, jz = (complete[chosen][a] for a in "xyz")

    if length_units:
        scale = _unit_scale(length_units, source)
    elif "Length Units" in meta:
        scale = _unit_scale(meta["Length Units"], source)
    else:
        scale = math.nan  # decided from the data below

    data = [r for r in rows[col_idx + 1:] if any(c.strip() for c in r)]
    n = len(data)
    times = np.empty(n)
    xyz = np.empty((n, 3))
    for i, r in enumerate(data):
        line = col_idx + 2 + i
        try:
            times[i] = _to_float(cell(r, 1))
            xyz[i] = [_to_float(cell(r, jx)), _to_float(cell(r, jy)), _to_float(cell(r, jz))]
        except ValueError as exc:
            raise TruthError(f"{source}: line {line}: not a number ({exc})") from exc
    if math.isnan(scale):
        # No unit in the file: a ball inside a room is within tens of metres, so large numbers are mm.
        finite = np.isfinite(xyz).all(axis=1)
        big = float(np.nanmedian(np.abs(xyz[finite]))) if finite.any() else 0.0
        scale = 1e-3 if big > 50.0 else 1.0
        logger.warning("%s: no 'Length Units' in the Motive header; assuming %s", source,
                       "millimetres" if scale == 1e-3 else "metres")
    return _finish(times, xyz * scale, None, source, "motive", chosen[1])


def regrid(truth: Truth, rel_tol: float = 0.1) -> Truth:
    """The truth on a uniform time grid, NaN rows where samples are missing.

    A mocap export or the renderer may leave rows out (no ball in the volume); the filters need a
    fixed sample period, so missing rows become NaN rows (gaps) instead.

    Raises:
        TruthError: the times do not lie on one grid (within ``rel_tol`` of a sample period).
    """
    t = truth.times_s
    if t.size < 2:
        return truth
    dt = 1.0 / truth.rate_hz
    k = np.rint((t - t[0]) / dt).astype(np.int64)
    off = np.abs((t - t[0]) / dt - k)
    if np.any(off > rel_tol) or np.any(np.diff(k) <= 0):
        bad = int(np.flatnonzero((off > rel_tol) | np.concatenate([[False], np.diff(k) <= 0]))[0])
        raise TruthError(f"{truth.source}: samples are not evenly spaced (a sample at {t[bad]:.5f} s is off "
                         f"the {1.0 / dt:.3f} Hz grid); export every frame, leaving lost frames empty")
    if k[-1] + 1 == t.size:
        return truth
    n = int(k[-1]) + 1
    times = t[0] + np.arange(n) * dt
    times[k] = t  # keep the file's own times where it has them
    xyz = np.full((n, 3), np.nan)
    xyz[k] = truth.xyz
    phase = None
    if truth.phase is not None:
        phase = np.full(n, "", dtype=object)
        phase[k] = truth.phase
        phase = phase.astype(str)
    return Truth(times, xyz, phase, truth.source, truth.fmt, truth.rigid_body)


def write_truth_csv(path: str | Path, truth: Truth) -> None:
    """Write a :class:`Truth` as a monoshot ``truth.csv`` (6 decimals; phase when known)."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "x", "y", "z", "phase"] if truth.phase is not None else ["time_s", "x", "y", "z"])
        for i in range(len(truth)):
            vals = [f"{truth.times_s[i]:.6f}"] + ["" if not np.isfinite(v) else f"{v:.6f}" for v in truth.xyz[i]]
            if truth.phase is not None:
                vals.append(str(truth.phase[i]))
            w.writerow(vals)
