"""What is in a data file: format, sensors, channels, rate, missing data — without needing a rate."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imukin.errors import InputError
from imukin.io.files import is_file, read_text
from imukin.io.table import SensorData
from imukin.io import apdm, markers, storage, xsens
from imukin.io import csv as icsv
from imukin.io.csv import uniform_rate
from imukin.io.table import check_unit_quaternions

__all__ = ["inspect_file", "InspectReport"]

SUPPORTED = ("OpenSim .sto (DataType Quaternion or Vec3), OpenSim .mot, Xsens MT Manager .txt "
             "(or a folder of them), OpenSense XsensDataReaderSettings .xml, APDM .csv, imukin .csv, "
             "marker files .trc and .c3d")


@dataclass
class InspectReport:
    """Summary of one file (or folder of Xsens exports).

    sensors: names (IMU formats) or coordinate labels (.mot); channels:
    {sensor: [channel, ...]}; nan_counts: {sensor: {channel: NaN values}};
    gaps: {sensor: {"count": runs of rows with NaN, "longest": samples}};
    rate_hz / duration_s are None when unknown. Marker files (.trc, .c3d): sensors are the markers,
    ``units`` the file's length unit, ``frames`` [first, last] frame number, and ``markers``
    {marker: {"missing_frames", "percent_missing", "gaps", "longest_gap_frames", "longest_gap_s"}};
    a C3D's analog channels and events are listed in ``notes``.
    """

    path: str
    format: str
    sensors: list[str]
    rate_hz: float | None
    channels: dict[str, list[str]]
    n_rows: int
    nan_counts: dict[str, dict[str, int]]
    gaps: dict[str, dict[str, int]]
    duration_s: float | None
    in_degrees: bool | None = None
    notes: list[str] = field(default_factory=list)
    units: str | None = None
    frames: list[int] | None = None
    markers: dict[str, dict] | None = None

    def lines(self) -> list[str]:
        """Human-readable summary, one item a line."""
        rate = "unknown (pass --rate)" if self.rate_hz is None else f"{self.rate_hz:g} Hz"
        dur = "unknown" if self.duration_s is None else f"{self.duration_s:.3f} s"
        out = [f"{self.path}: {self.format}",
               f"  rows: {self.n_rows}, rate: {rate}, duration: {dur}"]
        if self.in_degrees is not None:
            out.append(f"  inDegrees: {'yes' if self.in_degrees else 'no'}")
        if self.markers is not None:
            out.append(f"  {len(self.sensors)} markers, units {self.units}, frames {self.frames[0]}-{self.frames[1]}")
            width = max([len(s) for s in self.sensors] + [6])
            out.append(f"  {'marker':<{width}}  missing  gaps  longest gap")
            for s in self.sensors:
                d = self.markers[s]
                gap = (f"{d['longest_gap_frames']} frames ({d['longest_gap_s']:.3f} s)" if d["gaps"] else "-")
                out.append(f"  {s:<{width}}  {d['percent_missing']:6.1f}%  {d['gaps']:4d}  {gap}")
        elif "coordinates" in self.channels:
            nan_total = sum(sum(d.values()) for d in self.nan_counts.values())
            out.append(f"  {len(self.sensors)} columns: {', '.join(self.sensors)}")
            out.append(f"  NaN values: {nan_total}")
        else:
            out.append(f"  {len(self.sensors)} sensors")
            for s in self.sensors:
                chans = ", ".join(self.channels.get(s, [])) or "no channels"
                nan = {c: n for c, n in self.nan_counts.get(s, {}).items() if n}
                nan_txt = "no NaN" if not nan else "NaN " + ", ".join(f"{c} {n}" for c, n in nan.items())
                g = self.gaps.get(s, {})
                gap_txt = "" if not g.get("count") else f"; {g['count']} gaps, longest {g['longest']} samples"
                out.append(f"  {s}: {chans}; {nan_txt}{gap_txt}")
        out += [f"  note: {n}" for n in self.notes]
        return out


def _runs(bad: np.ndarray) -> tuple[int, int]:
    """(number of runs of True, longest run) in a 1-D bool array."""
    if not bad.any():
        return 0, 0
    x = np.concatenate([[0], bad.astype(np.int8), [0]])
    d = np.diff(x)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return int(starts.size), int((ends - starts).max())


def _imu_report(path, fmt, time_s, rate, sensors: dict[str, SensorData], notes, duration=None) -> InspectReport:
    n = len(time_s)
    channels, nans, gaps = {}, {}, {}
    for name, s in sensors.items():
        channels[name] = s.channels()
        nans[name] = {c: int(np.isnan(getattr(s, c)).sum()) for c in s.channels()}
        if s.channels():
            bad = np.zeros(n, dtype=bool)
            for c in s.channels():
                bad |= np.isnan(getattr(s, c)).any(axis=1)
            cnt, longest = _runs(bad)
        else:
            cnt, longest = 0, 0
        gaps[name] = {"count": cnt, "longest": longest}
        if s.mag is not None and s.mag_unit != "uT":
            notes.append(f"{name}: magnetometer in {s.mag_unit}")
    if duration is None and rate is not None and n:
        duration = (n - 1) / rate
    return InspectReport(str(path), fmt, list(sensors), rate, channels, n, nans, gaps, duration, notes=notes)


def _sto_datatype(path: Path) -> str:
    for line in read_text(path).splitlines()[:60]:
        s = line.strip()
        if s.lower() == "endheader":
            break
        if s.startswith("DataType="):
            return s.split("=", 1)[1].strip()
    return ""


def _is_xsens_text(path: Path) -> bool:
    head = read_text(path)[:4000].lstrip("\ufeff").lower()
    return head.lstrip().startswith("//") or any(k in head for k in ("packetcounter", "acc_x", "quat_q0",
                                                                     "mat[1][1]", "gyr_x"))


def _inspect(path: Path, rate_hz) -> InspectReport:
    notes: list[str] = []
    if path.is_dir():
        files = xsens.list_files(path)
        names = xsens.sensor_names_of(files, None)
        rel, rate, sensors, src = xsens.load_sensors(files, names, rate_hz)
        return _imu_report(path, f"xsens folder ({len(files)} files)", rel if rate is None else rel / rate,
                           rate, sensors, notes)
    if not path.exists():
        raise InputError("file not found", path=path)
    ext = path.suffix.lower()
    if ext in (".trc", ".c3d"):
        return _marker_report(path, markers.read_markers(path))
    if ext in (".sto", ".mot"):
        dtype = _sto_datatype(path).lower()
        if dtype == "quaternion":
            header, labels, lines, start = storage.split_header(path)
            t, cells = storage.parse_rows(lines, start, labels, path, 4)
            sensors = {name: SensorData(quat=check_unit_quaternions(cells[:, k], path=path, sensor=name))
                       for k, name in enumerate(labels[1:])}
            return _imu_report(path, "opensim-sto quaternion", t, _rate_or_none(header, t), sensors, notes,
                               float(t[-1] - t[0]))
        if dtype == "vec3":
            t, cols, header = storage.read_vec3_sto(path)
            rate = _rate_or_none(header, t)
            sensors = {k: SensorData(acc_m_s2=v) for k, v in cols.items()}
            rep = _imu_report(path, "opensim-sto vec3", t, rate, sensors, notes, float(t[-1] - t[0]))
            rep.channels = {k: ["vec3"] for k in cols}
            rep.nan_counts = {k: {"vec3": int(np.isnan(v).sum())} for k, v in cols.items()}
            return rep
        m = storage.read_mot(path)
        rate = _rate_or_none(m.header, m.time_s)
        nans = {"coordinates": {lab: int(np.isnan(m.values[:, k]).sum()) for k, lab in enumerate(m.labels)}}
        bad = np.isnan(m.values).any(axis=1) if m.values.size else np.zeros(len(m.time_s), bool)
        cnt, longest = _runs(bad)
        fmt = "opensim-mot" if ext == ".mot" else "opensim-sto table"
        return InspectReport(str(path), fmt, list(m.labels), rate, {"coordinates": list(m.labels)},
                             int(m.time_s.shape[0]), nans, {"coordinates": {"count": cnt, "longest": longest}},
                             float(m.time_s[-1] - m.time_s[0]), in_degrees=m.in_degrees, notes=notes)
    if ext == ".xml":
        mp = xsens.read_xsens_mapping(path)
        data_dir = mp.data_dir if mp.data_dir is not None else path.parent
        missing = [s for s in mp.sensors if not is_file(mp.file_for(s, data_dir))]
        if missing:
            alt = data_dir / "IMUData"
            found_alt = alt.is_dir() and all(is_file(mp.file_for(s, alt)) for s in mp.sensors)
            notes.append(f"{len(missing)} of {len(mp.sensors)} files not in {data_dir}"
                         + (f"; all are in {alt}" if found_alt else "") + " (pass the data folder to read them)")
            return InspectReport(str(path), "xsens mapping", list(mp.sensors.values()), mp.rate_hz,
                                 {v: [] for v in mp.sensors.values()}, 0, {}, {}, None, notes=notes)
        files, names = xsens.trial_files(mp, data_dir)
        rel, rate, sensors, src = xsens.load_sensors(files, names, rate_hz)
        if rate is None:
            rate = mp.rate_hz
        return _imu_report(path, f"xsens mapping (trial {mp.trial_prefix}, {len(files)} files)",
                           rel if rate is None else rel / rate, rate, sensors, notes)
    if ext == ".csv":
        text = read_text(path)
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
        head = text[:20000]
        if first.lower().startswith(("test name", "sample rate")) or "/Acceleration/" in head \
                or "/Orientation/" in head:
            t, rate, sensors, src = apdm.load_sensors(path, rate_hz)
            return _imu_report(path, "apdm csv", t - t[0], rate, sensors, notes, float(t[-1] - t[0]))
        body = next((ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")), "")
        if body.lower().startswith(("time,", "time_s,")):
            t, rate, sensors, src = icsv.load_sensors(path, rate_hz)
            if src.get("rate_from") == "time column":
                notes.append("rate derived from the time column")
            return _imu_report(path, "imukin csv", t, rate, sensors, notes, float(t[-1] - t[0]))
    if ext in (".txt", ".csv", "") and _is_xsens_text(path):
        files = [path]
        rel, rate, sensors, src = xsens.load_sensors(files, xsens.sensor_names_of(files, None), rate_hz)
        return _imu_report(path, "xsens txt", rel if rate is None else rel / rate, rate, sensors, notes)
    raise InputError("format not recognised", path=path, hint=f"supported: {SUPPORTED}")


def _marker_report(path: Path, table) -> InspectReport:
    """Markers, rate, units, frames, duration, percent missing and longest gap (frames, s) per marker."""
    n = table.n_frames
    miss = table.missing
    per: dict[str, dict] = {}
    for k, name in enumerate(table.names):
        cnt, longest = _runs(miss[:, k])
        per[name] = {"missing_frames": int(miss[:, k].sum()),
                     "percent_missing": float(100.0 * miss[:, k].mean()) if n else 0.0,
                     "gaps": cnt, "longest_gap_frames": longest, "longest_gap_s": longest / table.rate_hz}
    notes = []
    problem = markers.units_problem(table)
    if problem:
        notes.append(problem)
    if table.analog is not None:
        a = table.analog
        chans = ", ".join(f"{nm} [{u}]" if u else nm for nm, u in zip(a.names, a.units))
        notes.append(f"analog: {len(a.names)} channels at {a.rate_hz:g} Hz: {chans}")
    if table.events:
        notes.append(f"events: {len(table.events)}: " + ", ".join(
            f"{e.context + ' ' if e.context else ''}{e.label} {e.time_s:.3f} s" for e in table.events))
    fmt = "trc markers" if path.suffix.lower() == ".trc" else "c3d markers"
    frames = [int(table.frame_numbers[0]), int(table.frame_numbers[-1])] if n else [0, 0]
    return InspectReport(str(path), fmt, list(table.names), table.rate_hz,
                         {m: ["xyz"] for m in table.names}, n,
                         {m: {"xyz": per[m]["missing_frames"]} for m in table.names},
                         {m: {"count": per[m]["gaps"], "longest": per[m]["longest_gap_frames"]} for m in table.names},
                         float(table.time_s[-1] - table.time_s[0]) if n else 0.0,
                         notes=notes, units=table.units, frames=frames, markers=per)


def _rate_or_none(header, t) -> float | None:
    for key in ("DataRate", "dataRate", "datarate"):
        if key in header:
            try:
                r = float(header[key])
                if np.isfinite(r) and r > 0:
                    return r
            except ValueError:
                pass
    return uniform_rate(np.asarray(t, dtype=float))


def inspect_file(path: str | os.PathLike, rate_hz: float | None = None) -> InspectReport:
    """Inspect a data file or folder; reader warnings (repairs) become ``notes``.

    The rate is reported as None when neither the file nor ``rate_hz`` gives it.
    Unrecognised files raise InputError listing the supported formats.
    """
    path = Path(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rep = _inspect(path, rate_hz)
    for w in caught:
        msg = str(w.message)
        if msg not in rep.notes:
            rep.notes.append(msg)
    return rep
