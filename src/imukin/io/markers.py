"""Optical marker files: OpenSim/Vicon ``.trc`` (read and write) and ``.c3d`` (read, with ``ezc3d``).

Every reader returns a :class:`MarkerTable`: positions (N, M, 3) in metres with NaN where a marker is
missing, whatever the file's units (kept in ``units``). TRC is read as OpenSim 4.6's TRCFileAdapter
reads it, with every case OpenSim passes silently made an error or a warning that names it;
:func:`write_trc` writes the layout TRCFileAdapter writes (OpenSim reads it back).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from imukin.errors import InputError, names_hint
from imukin.io.files import atomic_write_text, parse_columns, read_text

__all__ = ["MarkerTable", "AnalogData", "MarkerEvent", "read_trc", "write_trc", "read_c3d", "read_markers",
           "UNIT_SCALE", "unit_scale", "units_problem"]

#: Length unit -> units per metre (a file's numbers are divided by it); the spellings OpenSim's ``Units`` accepts.
UNIT_SCALE = {"mm": 1000.0, "millimeters": 1000.0, "cm": 100.0, "centimeters": 100.0, "m": 1.0, "meters": 1.0}
_CANONICAL = {"millimeters": "mm", "centimeters": "cm", "meters": "m"}


def unit_scale(units: str, *, path=None, line: int | None = None, what: str = "Units") -> tuple[str, float]:
    """``"mm"`` -> ("mm", 1000.0): the canonical unit name and units per metre; anything else is an InputError."""
    key = str(units).strip().lower()
    if key not in UNIT_SCALE:
        raise InputError(f"{what} '{units}' is not a length unit imukin reads", path=path, line=line,
                         hint="use mm, cm or m (OpenSim's spellings: mm/millimeters, cm/centimeters, m/meters)")
    return _CANONICAL.get(key, key), UNIT_SCALE[key]


#: median distance [m] of the markers from the lab origin that motion capture can give: a trial outside it
#: was almost surely read in the wrong unit (mm read as m puts a 1 m distance at 1000 m)
PLAUSIBLE_DISTANCE_M = (0.02, 20.0)


def units_problem(table: "MarkerTable") -> str | None:
    """A sentence when the file's Units look inconsistent with its numbers, else None.

    The test: the median distance of the present markers from the origin [m] outside PLAUSIBLE_DISTANCE_M;
    the sentence names the unit that would put it inside (e.g. "Units m, but the numbers look like mm")."""
    p = table.positions_m[~table.missing]
    if p.size == 0:
        return None
    r = float(np.median(np.linalg.norm(p, axis=1)))
    lo, hi = PLAUSIBLE_DISTANCE_M
    if lo <= r <= hi or r == 0.0:
        return None
    in_file = r * UNIT_SCALE[table.units]
    fits = [u for u in ("mm", "cm", "m") if u != table.units and lo <= in_file / UNIT_SCALE[u] <= hi]
    guess = (f"; the numbers look like {fits[0]} (the median would be {in_file / UNIT_SCALE[fits[0]]:.3g} m)"
             if fits else "")
    return (f"Units say {table.units}, but the markers sit a median {r:.4g} m from the origin (expected "
            f"{lo:g}-{hi:g} m){guess}: check the file's Units")


@dataclass(frozen=True, eq=False)
class AnalogData:
    """C3D analog channels: names (C), units (C), rate_hz, values (K, C) as scaled by the file, time_s (K,)."""

    names: list[str]
    units: list[str]
    rate_hz: float
    values: np.ndarray
    time_s: np.ndarray

    def channel(self, name: str) -> np.ndarray:
        """(K,) samples of one channel (InputError with the closest names if absent)."""
        return self.values[:, _index(self.names, name, "analog channel", None)]


@dataclass(frozen=True)
class MarkerEvent:
    """A C3D event: label (e.g. "Foot Strike"), context (e.g. "Left"), time_s on the table's time base
    (0 at the first stored frame), frame (the C3D frame number nearest it), description."""

    label: str
    context: str
    time_s: float
    frame: int
    description: str = ""


@dataclass(frozen=True, eq=False)
class MarkerTable:
    """One trial of marker trajectories.

    time_s (N,) s; names: M marker names in file order; positions_m (N, M, 3) metres, NaN where missing
    (a marker is missing in a frame as a whole: all three coordinates NaN); rate_hz; units: the file's
    original length unit ("mm", "cm", "m"); frame_numbers (N,) int, the file's (TRC ``Frame#``, C3D
    first frame on), gaps kept; source: the file read; residuals (N, M) metres (C3D; NaN where the
    point is invalid) or None; analog: C3D analog channels or None; events: C3D events.
    """

    time_s: np.ndarray
    names: list[str]
    positions_m: np.ndarray
    rate_hz: float
    units: str = "m"
    frame_numbers: np.ndarray | None = None
    source: str | None = None
    residuals: np.ndarray | None = None
    analog: AnalogData | None = None
    events: tuple[MarkerEvent, ...] = field(default_factory=tuple)

    def __post_init__(self):
        t = np.asarray(self.time_s, dtype=float).reshape(-1)
        p = np.asarray(self.positions_m, dtype=float)
        names = [str(n) for n in self.names]
        where = {"path": self.source} if self.source else {}
        if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] != t.shape[0] or p.shape[1] != len(names):
            raise InputError(f"positions_m has shape {p.shape}; expected (N, M, 3) = ({t.shape[0]}, {len(names)}, 3)",
                             **where)
        dups = _duplicates(names)
        if dups:
            raise InputError("duplicate marker names: " + ", ".join(dups), **where,
                             hint="every marker needs its own name")
        if np.isinf(p).any():
            raise InputError("positions_m holds inf (a missing marker is NaN)", **where)
        # a marker is present or missing as a whole, so every consumer sees the same mask
        bad = np.isnan(p).any(axis=2)
        if bad.any() and not np.isnan(p[bad]).all():
            p = p.copy()
            p[bad] = np.nan
        fn = (np.arange(1, t.shape[0] + 1) if self.frame_numbers is None
              else np.asarray(self.frame_numbers).reshape(-1))
        if fn.shape[0] != t.shape[0]:
            raise InputError(f"frame_numbers has {fn.shape[0]} rows, time_s {t.shape[0]}", **where)
        res = self.residuals
        if res is not None:
            res = np.asarray(res, dtype=float)
            if res.shape != p.shape[:2]:
                raise InputError(f"residuals have shape {res.shape}, expected {p.shape[:2]}", **where)
        rate = float(self.rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"rate_hz must be a positive number, got {self.rate_hz!r}", **where)
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "positions_m", p)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "frame_numbers", fn.astype(np.int64))
        object.__setattr__(self, "residuals", res)
        object.__setattr__(self, "rate_hz", rate)
        object.__setattr__(self, "events", tuple(self.events))

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def missing(self) -> np.ndarray:
        """(N, M) bool: True where a marker is missing in a frame."""
        return np.isnan(self.positions_m).any(axis=2)

    def index(self, name: str) -> int:
        """Column of marker ``name`` (InputError naming it and the closest names if absent)."""
        return _index(self.names, name, "marker", self.source)

    def marker(self, name: str) -> np.ndarray:
        """(N, 3) metres of one marker."""
        return self.positions_m[:, self.index(name)]

    def select(self, names) -> "MarkerTable":
        """A table of the markers ``names`` only, in that order."""
        names = [names] if isinstance(names, str) else list(names)
        idx = [self.index(n) for n in names]
        return replace(self, names=names, positions_m=self.positions_m[:, idx],
                       residuals=None if self.residuals is None else self.residuals[:, idx])

    def between(self, t0: float, t1: float) -> "MarkerTable":
        """Frames with t0 <= time_s <= t1 (1e-9 s tolerance); analog samples and events in that range too.

        A range holding no frame is an InputError naming the data's range.
        """
        t0, t1 = float(t0), float(t1)
        where = {"path": self.source} if self.source else {}
        if not t0 <= t1:
            raise InputError(f"time range [{t0:g}, {t1:g}] s is empty (start after end)", **where)
        keep = (self.time_s >= t0 - 1e-9) & (self.time_s <= t1 + 1e-9)
        if not keep.any():
            span = (f"[{self.time_s[0]:g}, {self.time_s[-1]:g}] s" if self.n_frames else "no frames")
            raise InputError(f"time range [{t0:g}, {t1:g}] s holds no frame of the data ({span})", **where,
                             hint="choose a range inside the trial")
        analog = self.analog
        if analog is not None:
            ka = (analog.time_s >= t0 - 1e-9) & (analog.time_s <= t1 + 1e-9)
            analog = replace(analog, values=analog.values[ka], time_s=analog.time_s[ka])
        events = tuple(e for e in self.events if t0 - 1e-9 <= e.time_s <= t1 + 1e-9)
        return replace(self, time_s=self.time_s[keep], positions_m=self.positions_m[keep],
                       frame_numbers=self.frame_numbers[keep],
                       residuals=None if self.residuals is None else self.residuals[keep],
                       analog=analog, events=events)

    def with_positions(self, positions_m: np.ndarray) -> "MarkerTable":
        """A copy with new positions (N, M, 3) metres (e.g. gaps filled) and the same metadata."""
        p = np.asarray(positions_m, dtype=float)
        if p.shape != self.positions_m.shape:
            raise InputError(f"new positions have shape {p.shape}, the table {self.positions_m.shape}")
        return replace(self, positions_m=p)


def _duplicates(names: list[str]) -> list[str]:
    seen, dups = set(), []
    for n in names:
        if n in seen and n not in dups:
            dups.append(n)
        seen.add(n)
    return dups


def _index(names: list[str], name: str, what: str, source) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise InputError(f"no {what} '{name}'", path=source,
                         hint=names_hint(name, names, what + "s", "the file")) from None


# ---------------------------------------------------------------- TRC

_TRC_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
             "OrigDataStartFrame", "OrigNumFrames")


def _tabs(line: str) -> list[str]:
    return [c.strip() for c in line.rstrip("\r\n").split("\t")]


def read_trc(path: str | os.PathLike) -> MarkerTable:
    """Read an OpenSim/Vicon ``.trc`` marker file -> :class:`MarkerTable` (metres).

    Accepted as OpenSim reads them: CRLF, trailing tabs, blank lines between header and data, blank
    cells or NaN for a missing marker (a marker with any blank coordinate is missing as a whole),
    ``Frame#`` gaps (kept in ``frame_numbers``; time is the Time column). Beyond OpenSim: a row shorter
    than the header has its trailing markers missing (OpenSim refuses the row); NumFrames disagreeing
    with the rows and data after a blank line (where OpenSim stops reading) are warnings naming them.
    InputError (file:line, column and marker): not a TRC, Units not mm/cm/m, DataRate not a positive
    number, NumMarkers disagreeing with the names, duplicate names, a non-numeric cell (OpenSim reads
    it as NaN), a row longer than the header, time not increasing.
    """
    path = Path(path)
    lines = read_text(path).splitlines()
    if not lines or not lines[0].strip():
        raise InputError("empty file; not a TRC marker file", path=path)
    first = lines[0].split()
    if first[0].lstrip("\ufeff") != "PathFileType":
        raise InputError(f"not a TRC marker file: line 1 starts with '{first[0][:40]}', not 'PathFileType'",
                         path=path, line=1)
    if len(lines) < 5:
        raise InputError(f"TRC header incomplete: {len(lines)} lines, the header has 5", path=path,
                         hint="line 2: DataRate ... keys, line 3: values, line 4: Frame# Time names, line 5: X1 Y1 Z1 ...")
    keys = [k for k in _tabs(lines[1]) if k]
    vals = [v for v in _tabs(lines[2]) if v]
    if len(keys) != len(vals):
        raise InputError(f"line 2 has {len(keys)} header keys ({', '.join(keys)}) but line 3 has {len(vals)} values",
                         path=path, line=3)
    meta = dict(zip(keys, vals))
    for k in ("DataRate", "Units"):
        if k not in meta:
            raise InputError(f"TRC header has no {k} (line 2 has: {', '.join(keys) or 'nothing'})", path=path, line=2,
                             hint="line 2 should read " + " ".join(_TRC_KEYS))
    try:
        rate = float(meta["DataRate"])
    except ValueError:
        rate = float("nan")
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"DataRate '{meta['DataRate']}' is not a positive number", path=path, line=3)
    units, scale = unit_scale(meta["Units"], path=path, line=3)

    labels = _tabs(lines[3])
    if len(labels) < 2 or labels[0] != "Frame#" or labels[1] != "Time":
        raise InputError(f"line 4 must start with Frame# and Time columns, found "
                         f"{', '.join(repr(x) for x in labels[:2])}", path=path, line=4)
    names = [lab for lab in labels[2:] if lab]
    # markers are taken in order (as OpenSim does): writers differ in where a name sits over its 3 columns
    dups = _duplicates(names)
    if dups:
        where = "; ".join(f"'{d}' as markers " + " and ".join(
            f"{k + 1} (columns {3 + 3 * k}-{5 + 3 * k})" for k, nm in enumerate(names) if nm == d) for d in dups)
        raise InputError(f"duplicate marker names: {where}", path=path, line=4,
                         hint="rename the markers so each is unique (OpenSim cannot tell them apart either)")
    m = len(names)
    if "NumMarkers" in meta:
        try:
            nm = int(float(meta["NumMarkers"]))
        except ValueError:
            raise InputError(f"NumMarkers '{meta['NumMarkers']}' is not a number", path=path, line=3) from None
        if nm != m:
            raise InputError(f"NumMarkers says {nm} but line 4 names {m} markers", path=path, line=3,
                             hint="OpenSim refuses this file too; correct NumMarkers or the marker names")
    xyz = [x for x in _tabs(lines[4]) if x]
    if len(xyz) != 3 * m:
        raise InputError(f"line 5 has {len(xyz)} X/Y/Z labels for the {m} markers named on line 4 "
                         f"(expected {3 * m})", path=path, line=5)

    # data: from line 6 (blank lines before it skipped, as OpenSim does)
    width = 2 + 3 * m
    rows, linenos, blank_at, warned = [], [], None, False
    for j in range(5, len(lines)):
        raw = lines[j]
        if not raw.strip():
            if rows and blank_at is None:
                blank_at = j + 1
            continue
        if blank_at is not None and not warned:
            n_after = sum(1 for ln in lines[j:] if ln.strip())
            warnings.warn(f"{path}:{blank_at}: blank line inside the data; OpenSim's TRCFileAdapter stops reading "
                          f"there (dropping the {n_after} rows after it); imukin reads them", stacklevel=2)
            warned = True
        cells = _tabs(raw)
        if len(cells) > width:
            extra = cells[width:]
            if any(extra):
                raise InputError(f"row has {len(cells)} cells with values, the header has {width} "
                                 f"(Frame#, Time and {m} markers x 3)", path=path, line=j + 1,
                                 hint="a marker name may be missing from line 4, or the row is corrupt")
            cells = cells[:width]
        elif len(cells) < width:
            cells = cells + [""] * (width - len(cells))  # trailing markers missing
        rows.append(cells)
        linenos.append(j + 1)
    col_labels = ["Frame#", "Time"] + [f"{n} {a}" for n in names for a in "XYZ"]
    vals, miss = parse_columns(rows, linenos, list(range(width)), col_labels, path)
    n = len(rows)
    if n == 0:
        raise InputError("TRC file has no data rows", path=path)
    if miss[:, 1].any():
        i = int(np.flatnonzero(miss[:, 1])[0])
        raise InputError("Time cell is blank or NaN", path=path, line=linenos[i])
    t = vals[:, 1]
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.flatnonzero(d <= 0)[0])
        raise InputError(f"time does not increase: {t[i + 1]:g} s after {t[i]:g} s", path=path, line=linenos[i + 1],
                         hint="rows must be in time order without repeats")
    frames = vals[:, 0]
    if miss[:, 0].any() or (frames != np.round(frames)).any():
        i = int(np.flatnonzero(miss[:, 0] | (frames != np.round(np.nan_to_num(frames))))[0])
        raise InputError(f"Frame# '{rows[i][0]}' is not a whole number", path=path, line=linenos[i])
    if "NumFrames" in meta:
        try:
            nf = int(float(meta["NumFrames"]))
        except ValueError:
            nf = None
        if nf != n:
            warnings.warn(f"{path}:3: NumFrames says {meta['NumFrames']} but the file has {n} data rows; "
                          f"the {n} rows are read (OpenSim ignores NumFrames too)", stacklevel=2)
    rate = _time_column_rate(path, meta["DataRate"], rate, t, frames)
    pos = vals[:, 2:].reshape(n, m, 3) / scale
    return MarkerTable(time_s=t, names=names, positions_m=pos, rate_hz=rate, units=units,
                       frame_numbers=frames.astype(np.int64), source=str(path))


#: DataRate and the Time column disagree when they differ by more than this fraction (times written with
#: 4-6 decimals are off by far less)
RATE_MISMATCH = 0.01


def _time_column_rate(path, text: str, rate_hz: float, t: np.ndarray, frames: np.ndarray) -> float:
    """The rate [Hz] the Time column says (median step per ``Frame#`` step, so frame gaps count), with a warning
    naming the file and both rates when it disagrees with the header's DataRate by more than RATE_MISMATCH
    (by the median step and by the whole span); DataRate when they agree.
    The Time column wins, as in OpenSim 4.6: TRCFileAdapter takes each row's time from it and keeps
    DataRate as metadata only (IK and scaling select frames by those times)."""
    df = np.diff(frames)
    if t.size < 2 or (df <= 0).any():
        return rate_hz
    # the span over the frame steps is immune to rounded times (0.017, 0.016, 0.017 ... at 60 Hz), the median
    # step to one odd row (a last frame kept out of step); the rates agree when either does
    from_span = float(frames[-1] - frames[0]) / float(t[-1] - t[0])
    from_time = float(1.0 / np.median(np.diff(t) / df))
    if min(abs(from_span - rate_hz), abs(from_time - rate_hz)) <= RATE_MISMATCH * rate_hz:
        return rate_hz
    warnings.warn(f"{path}:3: DataRate says {text} Hz but the Time column is spaced at {from_time:.6g} Hz "
                  f"({t.size} rows, {t[0]:g}-{t[-1]:g} s); imukin uses the Time column's times and "
                  f"rate, as OpenSim's TRCFileAdapter takes each row's time from it; correct DataRate (or the "
                  f"times)", stacklevel=3)
    return from_time


def _fmt(v: float) -> str:
    """OpenSim's TRC number format: 16 significant digits (``digits10 + 1``), shortest form."""
    return format(v, ".16g")


def _cells(x_m: np.ndarray, scale: float) -> list[str]:
    """Numbers (metres) as the shortest of 15, 16 or 17 significant digits in the file's unit that
    :func:`read_trc` reads back to the same metres (``x * scale`` alone can be 1 ulp off, e.g.
    0.63960638 m -> 639.6063799999999 mm). Exact in m and in the unit the metres were read from;
    metres read from mm and written in cm can be 1 ulp off (no decimal in cm divides back to them)."""
    flat = x_m.ravel()
    v = flat * scale
    out = [format(a, ".15g") for a in v.tolist()]
    back = np.array([float(c) for c in out]) / scale
    for digits in (".16g", ".17g"):
        bad = np.flatnonzero((back != flat) & ~np.isnan(flat))
        if not bad.size:
            return out
        for k in bad.tolist():
            out[k] = format(float(v[k]), digits)
            back[k] = float(out[k]) / scale
    for k in np.flatnonzero((back != flat) & ~np.isnan(flat)).tolist():
        # metres read as y / scale: y is a float next to x * scale, and its 17 digits read back exactly
        for cand in (np.nextafter(v[k], np.inf), np.nextafter(v[k], -np.inf)):
            if float(format(float(cand), ".17g")) / scale == flat[k]:
                out[k] = format(float(cand), ".17g")
                break
    return out


def write_trc(table: MarkerTable, path: str | os.PathLike, *, units: str = "mm", overwrite: bool = False) -> Path:
    """Write ``table`` as a ``.trc`` in ``units`` (mm, cm or m) the way OpenSim's TRCFileAdapter writes it.

    Numbers with the fewest of 15-17 significant digits that read back exactly (OpenSim writes 16), a tab
    after every cell, missing markers as
    blank cells (OpenSim and Vicon read them as missing), ``Frame#`` from ``table.frame_numbers``.
    Atomic; an existing file is kept (InputError) unless ``overwrite``.
    """
    path = Path(path)
    units, scale = unit_scale(units, what="units")
    bad = [nm for nm in table.names if not nm or any(ch in nm for ch in "\t\r\n")]
    if bad:
        raise InputError(f"marker names {bad!r} cannot be written to a TRC (empty, or holding a tab or line break)",
                         path=path, hint="rename them with MarkerTable(..., names=...)")
    n, m = table.positions_m.shape[:2]
    if n == 0:
        raise InputError("no frames to write", path=path)
    rate = _fmt(table.rate_hz)
    first = int(table.frame_numbers[0]) if n else 1
    head = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
            "\t".join(_TRC_KEYS),
            "\t".join([rate, rate, str(n), str(m), units, rate, str(first), str(n)]),
            "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in table.names),
            "\t\t" + "".join(f"X{k}\tY{k}\tZ{k}\t" for k in range(1, m + 1)),
            ""]
    cells = np.array(_cells(table.positions_m.reshape(n, 3 * m), scale), dtype=object).reshape(n, 3 * m)
    cells[np.repeat(table.missing, 3, axis=1)] = ""
    times = _cells(table.time_s, 1.0)
    out = ["\n".join(head) + "\n"]
    for i in range(n):
        out.append(f"{int(table.frame_numbers[i])}\t{times[i]}\t" + "\t".join(cells[i]) + "\t\n")
    return atomic_write_text(path, "".join(out), overwrite=overwrite)


# ---------------------------------------------------------------- C3D

def _param(params: dict, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return default


def _labels(params: dict, group: str, count: int) -> list[str]:
    """LABELS then LABELS2, LABELS3 ... (C3D stores more than 255 labels so), cut to ``count``."""
    out = list(_param(params, group, "LABELS", []) or [])
    k = 2
    while len(out) < count and _param(params, group, f"LABELS{k}") is not None:
        out += list(_param(params, group, f"LABELS{k}"))
        k += 1
    out = [str(s).strip() for s in out[:count]]
    return out + [f"{group.lower()}{i + 1}" for i in range(len(out), count)]


def read_c3d(path: str | os.PathLike) -> MarkerTable:
    """Read the markers of a ``.c3d`` (with ``ezc3d``) -> :class:`MarkerTable` (metres).

    As OpenSim's C3DFileAdapter: markers are the points not listed in POINT:ANGLES/FORCES/MOMENTS/
    POWERS/SCALARS; a point with a negative residual is missing (NaN); time starts at 0 at the first
    stored frame (``frame_numbers`` carry the file's frame numbers). POINT:UNITS gives the scale,
    POINT:RATE the rate. Kept besides: residuals (metres), analog channels (ANALOG:LABELS/UNITS/RATE,
    values as ezc3d scales them) and events (EVENT:LABELS/CONTEXTS/TIMES). InputError: not a readable
    C3D, truncated (fewer frames than its header announces; ezc3d alone reads the part that is there),
    no marker points or no frames, units not mm/cm/m, duplicate marker names.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a regular file", path=path)
    c3d = _load_c3d(path)
    params = c3d["parameters"]
    pts = c3d["points"]  # (4, P, N)
    used = int(np.asarray(_param(params, "POINT", "USED", [0])).reshape(-1)[0])
    n_pts = pts.shape[1] if pts.ndim == 3 else 0
    if used == 0 or n_pts == 0:
        raise InputError("C3D has no marker points (POINT:USED is 0)", path=path,
                         hint="export the trial with its marker trajectories from the capture software")
    announced = _header_frames(path)
    n_read = pts.shape[2] if pts.ndim == 3 else 0
    if announced is not None and n_read < announced:
        # ezc3d reads what is there and shrinks its header to match: the file's own header tells
        raise InputError(f"C3D is truncated: its header announces {announced} frames, the file holds {n_read}",
                         path=path, hint="copy or export the file again")
    labels = _labels(params, "POINT", n_pts)
    not_markers = set()
    for key in ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS"):
        not_markers |= {str(s).strip() for s in (_param(params, "POINT", key, []) or [])}
    idx = [i for i, lab in enumerate(labels) if lab not in not_markers]
    if not idx:
        raise InputError(f"C3D has no marker points: all {n_pts} points are model outputs "
                         "(POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS)", path=path)
    if n_read == 0:
        raise InputError("C3D has marker points but no frames", path=path)
    names = [labels[i] for i in idx]
    dups = _duplicates(names)
    if dups:
        where = "; ".join(f"'{d}' at points " + ", ".join(str(j + 1) for j, nm in zip(idx, names) if nm == d)
                          for d in dups)
        raise InputError(f"duplicate marker names: {where}", path=path,
                         hint="rename the markers in the capture software so each is unique")
    units_param = _param(params, "POINT", "UNITS", [""]) or [""]
    raw_units = str(units_param[0]).strip()
    if not raw_units:
        raise InputError("POINT:UNITS is blank: cannot tell mm from m", path=path,
                         hint="set POINT:UNITS in the capture software's export (usually mm)")
    units, scale = unit_scale(raw_units, path=path, what="POINT:UNITS")
    rate = float(np.asarray(_param(params, "POINT", "RATE", [c3d["point_rate"]])).reshape(-1)[0])
    xyz = np.transpose(pts[:3, idx, :], (2, 1, 0))  # (N, M, 3)
    res = c3d["residuals"]
    res = res[0, idx, :].T if res.size else np.zeros(xyz.shape[:2])
    invalid = (res < 0) | np.isnan(xyz).any(axis=2)
    pos = xyz / scale
    pos[invalid] = np.nan
    resid = np.where(invalid, np.nan, res / scale)
    n = pos.shape[0]
    first = c3d["first_frame"] + 1  # ezc3d counts from 0, the file from 1
    analog = _analog(c3d, params)
    events = _events(params, rate, first)
    return MarkerTable(time_s=np.arange(n) / rate, names=names, positions_m=pos, rate_hz=rate, units=units,
                       frame_numbers=first + np.arange(n), source=str(path), residuals=resid,
                       analog=analog, events=events)


#: parameter groups read_c3d uses (only these cross from the reading process)
_C3D_GROUPS = ("POINT", "ANALOG", "EVENT")


def _ezc3d_payload(path: str) -> dict:
    """What read_c3d needs from ``ezc3d.c3d(path)``, as plain arrays, lists and numbers (picklable)."""
    import ezc3d
    c = ezc3d.c3d(path, extract_forceplat_data=False)
    params = {}
    for g in _C3D_GROUPS:
        if g in c["parameters"]:
            grp = c["parameters"][g]
            params[g] = {k: {"value": grp[k]["value"]} for k in grp if k != "__METADATA__"}
    return {"parameters": params,
            "points": np.asarray(c["data"]["points"], dtype=float),
            "residuals": np.asarray(c["data"]["meta_points"]["residuals"], dtype=float),
            "analogs": np.asarray(c["data"]["analogs"], dtype=float),
            "first_frame": int(c["header"]["points"]["first_frame"]),
            "point_rate": float(c["header"]["points"]["frame_rate"]),
            "analog_rate": float(c["header"]["analogs"]["frame_rate"])}


#: the reading process's time limit: C3D_TIMEOUT_S + 20 s per 100 MB of file (ezc3d reads ~100 MB/s)
C3D_TIMEOUT_S = 30.0


def _limit_memory(file_bytes: int) -> None:
    """Cap the reading process's address space: a corrupt header can ask ezc3d for any amount of memory."""
    try:
        import resource
        with open("/proc/self/statm") as fh:
            now = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        cap = now + int(2e9) + 100 * file_bytes
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        if hard == resource.RLIM_INFINITY or cap < hard:
            resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    except (OSError, ValueError, ImportError):  # no /proc or no resource module: no cap
        pass


def _ezc3d_child(conn, path: str) -> None:
    try:
        _limit_memory(os.path.getsize(path))
        conn.send(("ok", _ezc3d_payload(path)))
    except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent as text
        conn.send(("error", f"{exc}"))
    finally:
        conn.close()


def _load_c3d(path: Path) -> dict:
    """Read with ezc3d in a forked process: ezc3d (C++) crashes (SIGSEGV) or loops forever on some corrupt
    files, which would take the caller down with it. Where fork is unavailable, in this process."""
    import importlib.util
    # ezc3d is imported only in the child: its SWIG module and OpenSim's share SWIG's type table, and with
    # both loaded in one process std::vector<int> arguments fail in whichever module registered second
    if importlib.util.find_spec("ezc3d") is None:  # a runtime dependency; only a broken install lacks it
        raise InputError("reading .c3d needs the ezc3d package", path=path, hint="pip install ezc3d")
    import multiprocessing as mp
    if "fork" not in mp.get_all_start_methods():
        try:
            return _ezc3d_payload(str(path))
        except Exception as exc:  # ezc3d raises RuntimeError/IOError with C++ messages
            raise InputError(f"not a readable C3D file ({exc})", path=path) from None
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_ezc3d_child, args=(child, str(path)), daemon=True)
    timeout_s = C3D_TIMEOUT_S + 20.0 * path.stat().st_size / 1e8  # a loop in ezc3d never ends
    proc.start()
    child.close()
    try:
        if not parent.poll(timeout_s):
            raise InputError(f"not a readable C3D file (ezc3d gave no answer within {timeout_s:.0f} s)", path=path,
                             hint="the file is probably corrupt")
        status, payload = parent.recv()
    except EOFError:
        proc.join(5)
        raise InputError(f"not a readable C3D file (ezc3d crashed on it, exit code {proc.exitcode})", path=path,
                         hint="the file is probably corrupt") from None
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(5)
        parent.close()
    if status != "ok":
        raise InputError(f"not a readable C3D file ({payload})", path=path)
    return payload


def _header_frames(path: Path) -> int | None:
    """Frames the C3D header announces (last - first + 1), read from the file's own first block; None when
    the 16-bit header cannot hold the count (long trials keep it in POINT:FRAMES) or is unreadable."""
    with open(path, "rb") as fh:
        head = fh.read(512)
        if len(head) < 20 or head[0] < 1:
            return None
        fh.seek(512 * (head[0] - 1) + 3)  # the parameter section's processor-type byte
        proc = fh.read(1)
    big = proc == b"\x56"  # processor type 86: MIPS, big-endian; 84 Intel and 85 DEC are little-endian
    w = np.frombuffer(head[:20], dtype=">u2" if big else "<u2")
    first, last = int(w[3]), int(w[4])
    if last < first or last == 65535:
        return None
    return last - first + 1


def _analog(c3d, params) -> AnalogData | None:
    a = c3d["analogs"]
    if a.ndim != 3 or a.shape[1] == 0 or a.shape[2] == 0:
        return None
    n_ch = a.shape[1]
    names = _labels(params, "ANALOG", n_ch)
    units = [str(u).strip() for u in (_param(params, "ANALOG", "UNITS", []) or [])][:n_ch]
    units += [""] * (n_ch - len(units))
    rate = _param(params, "ANALOG", "RATE")
    rate = float(np.asarray(rate).reshape(-1)[0]) if rate is not None else c3d["analog_rate"]
    values = a[0].T  # (K, C)
    return AnalogData(names=names, units=units, rate_hz=rate, values=values, time_s=np.arange(values.shape[0]) / rate)


def _events(params, rate: float, first: int) -> tuple[MarkerEvent, ...]:
    used = _param(params, "EVENT", "USED")
    if used is None:
        return ()
    k = int(np.asarray(used).reshape(-1)[0])
    if k == 0:
        return ()
    times = np.asarray(_param(params, "EVENT", "TIMES", np.zeros((2, 0))), dtype=float).reshape(2, -1)
    labels = list(_param(params, "EVENT", "LABELS", []) or [])
    contexts = list(_param(params, "EVENT", "CONTEXTS", []) or [])
    desc = list(_param(params, "EVENT", "DESCRIPTIONS", []) or [])
    out = []
    for i in range(min(k, times.shape[1])):
        t_file = 60.0 * times[0, i] + times[1, i]  # minutes, seconds from the capture's frame 1
        out.append(MarkerEvent(label=str(labels[i]).strip() if i < len(labels) else "",
                               context=str(contexts[i]).strip() if i < len(contexts) else "",
                               time_s=float(t_file - (first - 1) / rate),
                               frame=int(round(t_file * rate)) + 1,
                               description=str(desc[i]).strip() if i < len(desc) else ""))
    return tuple(sorted(out, key=lambda e: e.time_s))


def read_markers(path: str | os.PathLike) -> MarkerTable:
    """Read a marker file by its extension: ``.trc`` (:func:`read_trc`) or ``.c3d`` (:func:`read_c3d`)."""
    ext = Path(path).suffix.lower()
    if ext == ".trc":
        return read_trc(path)
    if ext == ".c3d":
        return read_c3d(path)
    raise InputError(f"not a marker file ('{ext or 'no extension'}')", path=path, hint="marker files are .trc or .c3d")
