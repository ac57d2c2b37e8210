"""File-level workflows behind the CLI: OpenSense drop-ins and imukin's native commands.

Each function takes paths, validates them, runs the stage and returns a typed
result; the CLI only parses arguments and prints.
"""

from __future__ import annotations

import itertools
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imukin import io
from imukin.calibration import Calibration, CalibrationSettings, calibrate, refine_heading, refine_sensor_headings
from imukin.calibration.placer import world_vertical_rotation
from imukin.errors import ConfigError, InputError, close_names
from imukin.ik import IKResult, IKSettings, OrientationIK
from imukin.ik.estimators import METHODS, EstimatorParams
from imukin.ik.segments import solve_segments
from imukin.ik.solver import missing_data_notes
from imukin.io import read_sto, write_mot, write_sto
from imukin.io.files import check_outputs, output_group
from imukin.io.opensim_xml import closest
from imukin.io.setup import read_ik_setup, read_placer_setup
from imukin.io.storage import MotWriter, StoChunks, StoWriter
from imukin.io.table import ImuTable, SensorData
from imukin.model import load_osim, read_calibration_record, write_calibrated_osim
from imukin.rotation import check_angle_unit, quat_to_matrix, space_fixed_xyz

__all__ = ["read_orientations", "CalibrateRunResult", "IKRunResult", "opensense_calibrate", "opensense_ik",
           "native_calibrate", "native_ik", "ik_output_paths", "native_ik_paths", "read_imu", "fuse_table", "fuse_file",
           "FuseRunResult", "mapping_kind", "read_mapped_trial", "convert_trial", "MarkerIKRunResult",
           "run_marker_ik_setup", "native_marker_ik"]


def read_imu(path, rate_hz: float | None = None) -> ImuTable:
    """Any IMU file imukin reads: .sto, Xsens export (file or folder), APDM / Delsys Trigno / imukin CSV."""
    return read_orientations(path, rate_hz)


def read_orientations(path, rate_hz: float | None = None) -> ImuTable:
    """Orientation table from a .sto, an Xsens export (file or folder), an APDM, Delsys or imukin CSV."""
    p = Path(path)
    if not p.exists():
        raise InputError("IMU data file or folder not found", path=p)
    if p.suffix.lower() == ".sto":
        return read_sto(p)
    if p.is_dir() or p.suffix.lower() == ".txt":
        return io.read_xsens(p, rate_hz=rate_hz)
    if p.suffix.lower() == ".csv":
        head = p.read_text(errors="replace")[:2000]
        if "Sample Rate" in head or "/Orientation/" in head:
            return io.read_apdm(p, rate_hz=rate_hz)
        if "X[s]" in head or "X [s]" in head or "Trigno" in head:
            return io.read_delsys(p, rate_hz=rate_hz)
        return io.read_csv(p, rate_hz=rate_hz)
    raise InputError(f"unknown orientation file type '{p.suffix}'", path=p,
                     hint="use an OpenSim quaternion .sto, an Xsens .txt export, an APDM or Delsys Trigno .csv or imukin's "
                          "CSV layout")


def mapping_kind(path) -> str:
    """"xsens" or "apdm": which OpenSense reader settings an XML holds (XsensDataReaderSettings or
    APDMDataReaderSettings)."""
    import xml.etree.ElementTree as ET
    p = Path(path)
    if not p.is_file():
        raise InputError("mapping file not found", path=p)
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as exc:
        raise InputError(f"not valid XML ({exc})", path=p, line=exc.position[0]) from None
    tags = {root.tag} | {e.tag for e in root}
    if "APDMDataReaderSettings" in tags:
        return "apdm"
    if "XsensDataReaderSettings" in tags:
        return "xsens"
    raise InputError(f"no <XsensDataReaderSettings> or <APDMDataReaderSettings> element (found <{root.tag}>)",
                     path=p, hint="pass an OpenSense IMU mapping file such as myIMUMappings.xml")


def read_mapped_trial(mapping, data=None, rate_hz: float | None = None) -> ImuTable:
    """A raw trial read through an OpenSense mapping XML, sensors named as in the model.

    Xsens: ``data`` is the folder of the .txt exports (default: the XML's <data_folder>, else its own
    folder). APDM: ``data`` is the CSV export (required; APDMDataReaderSettings names no file)."""
    from imukin import io
    kind = mapping_kind(mapping)
    if kind == "apdm":
        if data is None:
            raise InputError("an APDMDataReaderSettings mapping names no data file", path=mapping,
                             hint="give the APDM .csv export (--data-file)")
        return io.read_apdm_trial(mapping, data, rate_hz=rate_hz)
    m = io.read_xsens_mapping(mapping)
    return io.read_xsens_trial(m, Path(data) if data else (m.data_dir or Path(mapping).parent), rate_hz=rate_hz)


def convert_trial(mapping, output, *, data=None, rate_hz=None, overwrite=False) -> list[str]:
    """``imukin opensense convert``: raw Xsens or APDM trial + OpenSense mapping -> orientations .sto."""
    check_outputs([output], overwrite=overwrite)
    table = read_mapped_trial(mapping, data, rate_hz)
    write_sto(table, output, overwrite=overwrite)
    lines = [f"{len(table.names)} sensors x {table.n_frames} frames at {table.rate_hz:g} Hz -> {output}"]
    if table.source.get("unmapped"):
        lines.append(f"sensors in the file but not in the mapping, not converted: {', '.join(table.source['unmapped'])}")
    return lines


@dataclass(frozen=True)
class CalibrateRunResult:
    """What a calibrate command made: the calibration, the model file written, the heading refinement
    (native only, else None) and the summary lines."""

    calibration: Calibration
    output: Path
    refinement: object | None = None
    lines: list[str] = field(default_factory=list)
    movement: object | None = None   # the MovementRefinement of the mountings (refine="movement"), else None


@dataclass(frozen=True)
class IKRunResult:
    """What an ik command made: the solver's result, the .mot (and errors .sto, or None) written,
    frames/s of the solve and the summary lines."""

    """``result`` is None when the trial was solved in chunks (the frames are in the files only)."""
    result: IKResult | None
    mot_path: Path
    errors_path: Path | None
    fps: float
    lines: list[str] = field(default_factory=list)


def _phase(progress, text: str) -> None:
    """Tell a progress reporter what is happening; the CLI's has a ``phase`` method, a plain callback has not."""
    phase = getattr(progress, "phase", None)
    if phase is not None:
        phase(text)


def _capture(fn, *a, **k):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        out = fn(*a, **k)
    for w in rec:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return out


def opensense_calibrate(setup_path, output=None, *, horizontal_heading=False, overwrite=False) -> CalibrateRunResult:
    """``imukin opensense calibrate``: IMUPlacer from its setup file, OpenSense's result by default."""
    st = read_placer_setup(setup_path)
    if st.model_file is None:
        raise ConfigError("<model_file> is empty", path=st.path)
    if st.orientation_file is None:
        raise ConfigError("<orientation_file_for_calibration> is empty", path=st.path)
    out = Path(output) if output else (st.output_model_file or st.model_file.with_name(st.model_file.stem + "_calibrated.osim"))
    check_outputs([out], overwrite=overwrite)
    model = load_osim(st.model_file)
    table = read_orientations(st.orientation_file)
    settings = CalibrationSettings(st.sensor_to_opensim_rad, st.base_imu_label, st.base_heading_axis,
                                   heading="horizontal" if horizontal_heading else "opensense")
    cal = calibrate(model, table, settings)
    write_calibrated_osim(model, cal, out, overwrite=overwrite)
    return CalibrateRunResult(cal, out, None, cal.report_lines())


def ik_output_paths(results_dir: Path, orientations_file: Path) -> tuple[Path, Path]:
    stem = orientations_file.stem
    return results_dir / f"ik_{stem}.mot", results_dir / f"ik_{stem}_orientationErrors.sto"


def native_ik_paths(output) -> tuple[Path, Path]:
    """``imukin ik``'s outputs: the .mot and, beside it, ``<stem>_orientationErrors.sto``."""
    out = Path(output)
    return out, out.with_name(out.stem + "_orientationErrors.sto")


def _time_mask(t, time_range, path):
    t0, t1 = time_range
    mask = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    if not mask.any():
        raise ConfigError(f"time range {t0}-{t1} s holds no frames (data span {t[0]:.3f}-{t[-1]:.3f} s)", path=path)
    return mask


def _run_ik(model, table, sensors, R_data, mask, weights, settings, progress, solver="exact"):
    """Solve the masked frames with the exact solver, or with OpenSense's own per-frame IPOPT solve
    (solver="opensense", :class:`imukin.ik.OpenSenseIK`); returns the result and frames/s."""
    import time
    R = R_data @ quat_to_matrix(table.orientations(sensors)[mask])
    if solver == "opensense":
        from imukin.ik.assembler import OpenSenseIK   # lazy: imports cyipopt
        _phase(progress, "preparing OpenSense's solver (IPOPT)")
        ik = OpenSenseIK(model, sensors, weights)
        _phase(progress, "solving with OpenSense's solver")
    else:
        ik = OrientationIK(model, sensors, weights, settings)
        _phase(progress, "loading the IK kernels (compiled and cached on the first run after install, "
                         "or ahead with python -m imukin.apps.precompile)")
        ik.solve(table.time_s[mask][:1], R[:1])  # load the compiled kernels outside the timing
        _phase(progress, "solving")
    t = time.perf_counter()
    res = ik.solve(table.time_s[mask], R, progress=progress)
    return res, mask.sum() / max(time.perf_counter() - t, 1e-9)


def _model_sensors(model, table, path):
    names = table if isinstance(table, list) else table.names
    sensors = sorted((s for s in names if model.has_frame(s)), key=model.frame_index)  # model order, as OpenSense
    skipped = [s for s in names if not model.has_frame(s)]
    if not sensors:
        raise InputError(f"none of the data's sensors ({', '.join(names)}) is a frame of the model",
                         path=path, hint="calibrate the model with this data first")
    return sensors, skipped


def _unmatched(names, valid) -> str:
    """'a (closest: b), c' for data columns that match nothing in the model."""
    out = []
    for n in names:
        c = closest(n, valid)
        out.append(f"{n} (closest valid name: {c})" if c else n)
    return ", ".join(out)


def _write_ik(res: IKResult, mot, err, overwrite, header):
    """The .mot, and the orientation errors unless ``err`` is None (OpenSense's report_errors=false):
    both appear together, or (interrupted) neither."""
    with output_group():
        write_mot(res.to_motion(name=mot.stem), mot, overwrite=overwrite, extra_header=header)
        if err is not None:
            write_mot(res.errors_table(), err, overwrite=overwrite)


@dataclass
class _StreamedIK:
    """What the summary needs from an IK solved chunk by chunk (the frames themselves went to the files)."""
    n_frames: int
    t0: float
    t1: float
    fps: float
    err_rms_rad: float
    err_max_rad: float
    unobserved: list[str]
    notes: list[str]
    chunks: int


def _peek_chunks(path, chunk_frames):
    """(whole table, None, None) when the .sto fits in one chunk of ``chunk_frames`` rows, else (None, chunk
    iterator, the StoChunks reader); (None, None, None) for other formats (read whole) or no chunk size."""
    if chunk_frames is None or Path(path).suffix.lower() != ".sto":
        return None, None, None
    reader = StoChunks(path, chunk_frames)
    it = iter(reader)
    first = next(it)
    second = next(it, None)
    if second is None:
        return first, None, None
    return None, itertools.chain([first, second], it), reader


def _stream_ik(model, names, chunks, sensors, R_data, time_range, weights, settings, mot, err, overwrite, header,
               progress, path, estimate_frames=None) -> _StreamedIK:
    """Exact IK chunk by chunk, each chunk warm-started from the last pose of the one before (so the
    frames equal one solve of the whole trial), rows appended to the .mot and errors files as they come;
    memory O(chunk). Both outputs are checked before either is written, and appear only when complete."""
    import time
    ik = OrientationIK(model, sensors, weights, settings)
    mw = MotWriter(mot, model.coordinate_names, name=mot.stem, extra_header=header, overwrite=overwrite)
    ew = None if err is None else MotWriter(err, sensors, name="OrientationErrors", in_degrees=False,
                                            overwrite=overwrite)
    t0, t1 = time_range
    n = 0
    q = None
    sq, cnt, mx = 0.0, 0, 0.0
    first_t = last_t = np.nan
    solve_s = 0.0
    notes: dict[str, None] = {}
    k = 0
    unobserved: list[str] = []
    times: list[np.ndarray] = []
    valids: list[np.ndarray] = []   # (frames, sensors) bools: the whole trial's missing data, reported once
    unsolved: list[np.ndarray] = []
    with mw, (ew if ew is not None else _Null()):
        span = [np.nan, np.nan]
        for k, chunk in enumerate(chunks, 1):
            span = [chunk.time_s[0] if k == 1 else span[0], chunk.time_s[-1]]
            m = (chunk.time_s >= t0 - 1e-9) & (chunk.time_s <= t1 + 1e-9)
            if not m.any():
                continue
            R = R_data @ quat_to_matrix(chunk.orientations(sensors)[m])
            if n == 0:
                ik.solve(chunk.time_s[m][:1], R[:1])  # load the compiled kernels outside the timing
            valid = np.all(np.isfinite(R), axis=(2, 3))
            if not ik.solvable(valid[:1])[0]:
                q = None  # a gap at the chunk's start: restart from the start pose, as one whole-trial solve does
            times.append(chunk.time_s[m])
            valids.append(valid)
            done = n

            def prog(i, total, _done=done):
                if progress:
                    progress(_done + i, max(estimate_frames() or 0, _done + total))
            t = time.perf_counter()
            res = ik.solve(chunk.time_s[m], R, q0=q, progress=prog if progress else None)
            solve_s += time.perf_counter() - t
            q = res.q[-1].copy() if np.isfinite(res.q[-1]).all() else None
            unsolved.append(res.unsolved if res.unsolved is not None else np.zeros(res.q.shape[0], bool))
            mt = res.to_motion(name=mot.stem)
            mw.write(mt.time_s, mt.values)
            if ew is not None:
                ew.write(res.time_s, res.errors_rad)
            e = res.errors_rad[np.isfinite(res.errors_rad)]
            sq += float(np.sum(e**2))
            cnt += e.size
            mx = max(mx, float(e.max())) if e.size else mx
            if n == 0:
                first_t = float(res.time_s[0])
            last_t = float(res.time_s[-1])
            n += res.q.shape[0]
            unobserved = res.unobserved
            notes.update(dict.fromkeys(x for x in res.notes if not _MISSING_NOTE.match(x)))
        if n == 0:
            raise ConfigError(f"time range {t0}-{t1} s holds no frames (data span {span[0]:.3f}-{span[1]:.3f} s)",
                              path=path)
    _, missing_notes = missing_data_notes(np.concatenate(times), np.concatenate(valids), list(sensors),
                                          np.concatenate(unsolved))
    return _StreamedIK(n, first_t, last_t, n / max(solve_s, 1e-9), np.sqrt(sq / cnt) if cnt else np.nan,
                       mx if cnt else np.nan, list(unobserved), list(notes) + missing_notes, k)


# the per-chunk missing-data lines of IKResult.notes; _stream_ik reports them once, over the whole trial
_MISSING_NOTE = re.compile(r"warning: (no sensor has data on |\S+ has no data on |\d+ of \d+ frame\(s\) not solved)")


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def opensense_ik(setup_path, model_path=None, results_dir=None, *, overwrite=False, progress=None,
                 solver: str = "exact", chunk_frames: int | None = None) -> IKRunResult:
    """``imukin opensense ik``: IMUInverseKinematicsTool from its setup file (missing time range = whole trial).

    solver: "exact" (default) gives the exact minimum of OpenSense's cost, at or below OpenSense's cost on
    every frame, at ~150x OpenSense's speed (:class:`imukin.ik.OrientationIK`, unobserved coordinates at the
    middle of their range); "opensense" reproduces OpenSense's own per-frame IPOPT solve, so the answers are
    OpenSense's, including where it stops short of the minimum and the drift of coordinates no sensor moves
    (:class:`imukin.ik.assembler.OpenSenseIK`, about half OpenSense's speed). Either way the summary says how
    far the two differ (``IKRunResult.lines``).

    chunk_frames: with the exact solver, a .sto longer than this many rows is read, solved and written
    chunk by chunk (memory O(chunk_frames), the same frames as one solve); the outcome's ``result`` is then
    None. None: the whole trial at once.
    """
    if solver not in ("opensense", "exact"):
        raise ConfigError(f"solver must be 'opensense' or 'exact', not {solver!r}")
    st = read_ik_setup(setup_path)
    mpath = Path(model_path) if model_path else st.model_file
    if mpath is None:
        raise ConfigError("no model: <model_file> is empty and --model not given", path=st.path)
    if st.orientations_file is None:
        raise ConfigError("<orientations_file> is empty", path=st.path)
    rdir = Path(results_dir) if results_dir else st.results_directory
    mot, err = ik_output_paths(rdir, st.orientations_file)
    if not st.report_errors:
        err = None
    check_outputs([mot] + ([err] if err is not None else []), overwrite=overwrite,
                  hint="pass --overwrite to replace them, or choose another --results-dir")
    _phase(progress, f"loading {mpath.name}")
    model = load_osim(mpath)
    _phase(progress, f"reading {st.orientations_file.name}")
    table, chunks, reader = _peek_chunks(st.orientations_file, chunk_frames if solver == "exact" else None)
    rdir = Path(results_dir) if results_dir else st.results_directory
    if chunks is not None:
        sensors, skipped = _model_sensors(model, reader.names, st.orientations_file)
        mot, err = ik_output_paths(rdir, st.orientations_file)
        sr = _stream_ik(model, reader.names, chunks, sensors, space_fixed_xyz(st.sensor_to_opensim_rad), st.time_range,
                        st.weights, IKSettings(unobserved="range_center"), mot, err if st.report_errors else None,
                        overwrite, {"imukin_mode": "opensense", "imukin_solver": solver}, progress, st.path,
                        lambda: reader.estimated_frames)
        lines = _streamed_lines(sr, chunk_frames, "exact solver") + _exact_lines()
        if not st.time_range_given:
            lines.append("no <time_range> in the setup: solved the whole trial (OpenSim 4.6 would stop at 2 s)")
        if sr.unobserved:
            lines.append("unobserved (no sensor moves them; held at the middle of their range, where OpenSense's "
                         f"solver drifts them): {', '.join(sr.unobserved)}")
        lines += sr.notes
        if skipped:
            lines.append(f"data columns without a model frame, ignored: {', '.join(skipped)}")
        return IKRunResult(None, mot, err if st.report_errors else None, sr.fps, lines)
    if table is None:
        table = read_orientations(st.orientations_file)
    sensors, skipped = _model_sensors(model, table, st.orientations_file)
    mask = _time_mask(table.time_s, st.time_range, st.path)
    R_data = space_fixed_xyz(st.sensor_to_opensim_rad)
    exact, fps_exact = _run_ik(model, table, sensors, R_data, mask, st.weights,
                               IKSettings(unobserved="range_center"), progress)
    if solver == "opensense":
        res, fps = _run_ik(model, table, sensors, R_data, mask, st.weights, None, progress, solver="opensense")
    else:
        res, fps = exact, fps_exact
    _phase(progress, f"writing {mot.name}")
    _write_ik(res, mot, err, overwrite, {"imukin_mode": "opensense", "imukin_solver": solver})
    lines = [f"{res.q.shape[0]} frames {res.time_s[0]:.3f}-{res.time_s[-1]:.3f} s, {fps:,.0f} frames/s "
             f"({'OpenSense' if solver == 'opensense' else 'exact'} solver)",
             ] + _error_lines(res, st.weights)
    if solver == "opensense":
        lines += _early_stop_lines(res, exact, fps_exact)
    else:
        lines += _exact_lines()
    if not st.time_range_given:
        lines.append("no <time_range> in the setup: solved the whole trial (OpenSim 4.6 would stop at 2 s)")
    if res.unobserved:
        how = ("they drift towards mid-range as in OpenSense" if solver == "opensense"
               else "held at the middle of their range, where OpenSense's solver drifts them")
        lines.append(f"unobserved (no sensor moves them; {how}): {', '.join(res.unobserved)}")
    lines += res.notes
    if skipped:
        lines.append(f"warning: data columns without a model frame, ignored: "
                     f"{_unmatched(skipped, [n.name for n in model.nodes if n.name.endswith('_imu')])}")
    return IKRunResult(res, mot, err, fps, lines)


def _exact_lines() -> list[str]:
    """How the default exact answer relates to OpenSense's (its figures on the OpenSense example, not re-run)."""
    return ["exact minimum of OpenSense's cost on every frame. OpenSense's own solver stops at IPOPT's 1e-4 "
            "tolerance (documented on the OpenSense example's whole trial, not measured on this data: 1005 of 2432 "
            "frames short of the minimum, 0.3 deg RMS and up to 1.2 deg at the knees; docs/benchmarks.md); "
            "--solver opensense reproduces its answers on this data and reports the difference frame by frame"]


def _streamed_lines(sr: _StreamedIK, chunk_frames: int, what: str | None) -> list[str]:
    """The summary lines of the whole-trial path (``what`` None: native ik's, without the max)."""
    return [f"{sr.n_frames} frames {sr.t0:.3f}-{sr.t1:.3f} s, {sr.fps:,.0f} frames/s" + (f" ({what})" if what else ""),
            f"orientation error RMS {np.degrees(sr.err_rms_rad):.3f} deg"
            + (f", max {np.degrees(sr.err_max_rad):.3f} deg" if what else ""),
            f"read, solved and written in {sr.chunks} chunks of up to {chunk_frames:,} frames (--chunk-frames)"]


def _error_lines(res: IKResult, weights: dict[str, float]) -> list[str]:
    """Orientation error RMS / max over the tracked sensors; which weights switched sensors off or matched none."""
    off = [s for s in res.sensor_names if weights.get(s, 1.0) == 0]
    on = [k for k, s in enumerate(res.sensor_names) if s not in off]
    e = res.errors_rad[:, on]
    lines = [f"orientation error RMS {np.degrees(np.sqrt(np.nanmean(e**2))):.3f} deg, max "
             f"{np.degrees(np.nanmax(e)):.3f} deg" + (" (tracked sensors)" if off else "")]
    if off:
        lines.append(f"weight 0, not tracked (as in OpenSense; their errors are still in the errors file): "
                     f"{', '.join(off)}")
    unknown = sorted(set(weights) - set(res.sensor_names))
    if unknown:
        import difflib
        hints = []
        for u in unknown:
            close = difflib.get_close_matches(u, res.sensor_names, n=1)
            hints.append(f"{u} (did you mean {close[0]}?)" if close else u)
        warnings.warn(f"orientation weights name no sensor of the data and are ignored: {', '.join(hints)}",
                      stacklevel=3)
        lines.append(f"orientation weights ignored (no such sensor): {', '.join(hints)}")
    return lines


def _early_stop_lines(res: IKResult, exact: IKResult, fps_exact: float, tol: float = 1e-6) -> list[str]:
    """What OpenSense's early stops cost: frames whose cost is above the exact minimum, and by how much."""
    gap = res.cost - exact.cost
    late = np.flatnonzero(gap > tol)
    if late.size == 0:
        return [f"OpenSense's solver reached the minimum on every frame (within {tol:g} of the exact cost)"]
    names = [c for c in res.free if c not in res.unobserved]
    idx = [res.coordinate_names.index(c) for c in names]
    d = np.abs(res.q[late][:, idx] - exact.q[late][:, idx])
    d[:, res.rotational[idx]] = np.degrees(d[:, res.rotational[idx]])
    k = int(np.argmax(d.max(axis=0)))
    return [f"OpenSense's solver stopped short of the minimum on {late.size} of {gap.size} frames "
            f"(cost up to {gap.max():.2g} above it; {names[k]} up to {d[:, k].max():.2f} deg away); "
            f"--solver exact gives the minimum at {fps_exact:,.0f} frames/s"]


#: refinement of the sensor mountings after the static calibration (docs/calibration.md says why this default)
REFINE_MODES = ("movement", "none")
DEFAULT_REFINE = "movement"


def _attach_raw(table, raw, sensors, orientations_path, raw_path):
    """Copy the gyroscope and accelerometer columns of ``raw`` into the orientation ``table`` (same rows)."""
    if raw.time_s.shape != table.time_s.shape or np.abs(raw.time_s - table.time_s).max() > 0.5 / table.rate_hz:
        raise InputError(f"the raw recording has {raw.time_s.size} rows ({raw.time_s[0]:.3f}-{raw.time_s[-1]:.3f} s), "
                         f"the orientations {table.time_s.size} ({table.time_s[0]:.3f}-{table.time_s[-1]:.3f} s): "
                         "they are not the same samples", path=raw_path,
                         hint=f"give the recording {Path(orientations_path).name} was fused from")
    for s in sensors:
        r = raw.sensors.get(s)
        if r is None or r.acc_m_s2 is None or r.gyr_rad_s is None:
            warnings.warn(f"{s} has no gyroscope and accelerometer columns in {Path(raw_path).name}: its heading comes "
                          "from the orientations only", stacklevel=3)
            continue
        table.sensors[s].acc_m_s2, table.sensors[s].gyr_rad_s = r.acc_m_s2, r.gyr_rad_s


def native_calibrate(model_path, orientations_path, output, *, base_imu=None, base_heading="z",
                     sensor_to_opensim_deg=(0.0, 0.0, 0.0), static_window_s=None, heading="horizontal",
                     refine=True, movement_s=None, overwrite=False, rate_hz=None,
                     per_sensor_heading=False, refine_mountings_mode=None,
                     refine_window_s=None, raw_path=None) -> CalibrateRunResult:
    """``imukin calibrate``: static-pose calibration with horizontal heading, refined on the movement.

    per_sensor_heading: for 6D (magnetometer-free) data, first find every sensor's own heading offset from the
    movement (:func:`imukin.calibration.refine_sensor_headings`). refine_mountings_mode: "movement" (refine every
    sensor's mounting on the movement, :func:`imukin.calibration.refine_mountings`) or "none"; None:
    :data:`DEFAULT_REFINE`. refine_window_s: (t0, t1) [s] of the movement it uses (default: after the static
    window). raw_path: the raw recording (gyroscopes, accelerometers) the orientations were fused from; with
    per_sensor_heading, headings across 3-DOF joints come from the joint-centre accelerations
    (docs/calibration.md)."""
    mode = DEFAULT_REFINE if refine_mountings_mode is None else refine_mountings_mode
    six_d_default = per_sensor_heading and refine_mountings_mode is None and mode == "movement"
    if six_d_default:
        # per-sensor (6D) headings: a constant heading error of a near-vertical segment looks exactly like a
        # mounting turned about its long axis, which the refinement absorbs and its bias guard cannot see
        # (docs/calibration.md, "Bias guard"): off unless asked for
        mode = "none"
    if raw_path is not None and not per_sensor_heading:
        raise ConfigError("a raw recording was given but per-sensor headings are off",
                          hint="add --per-sensor-heading, or drop --raw")
    if mode not in REFINE_MODES:
        raise ConfigError(f"refine mode {mode!r} is not one of {', '.join(REFINE_MODES)}")
    if refine_window_s is not None and mode != "movement":
        raise ConfigError("a refinement window was given but the refinement is off",
                          hint="add --refine movement, or drop --refine-window")
    sensor_to_opensim_deg = check_angle_unit(sensor_to_opensim_deg, "deg", what="--sensor-to-opensim")
    check_outputs([output], overwrite=overwrite)
    model = load_osim(model_path)
    table = read_orientations(orientations_path, rate_hz)
    sensors = [s for s in table.names if s.endswith("_imu") and s[:-4] in model.bodies]
    dropped = [s for s in table.names if s not in sensors]
    valid = [f"{b}_imu" for b in model.bodies]
    if not sensors:
        raise InputError("no data column is named <body>_imu for a body of the model: "
                         + _unmatched(dropped, valid), path=orientations_path,
                         hint="name the columns <body>_imu after the model's bodies (or use an Xsens mapping)")
    settings = CalibrationSettings(tuple(np.radians(sensor_to_opensim_deg)), base_imu, base_heading, heading=heading,
                                   static_window_s=tuple(static_window_s) if static_window_s else None)
    ref = None
    pre = []
    if raw_path is not None:
        _attach_raw(table, read_orientations(raw_path, rate_hz), sensors, orientations_path, raw_path)
    if per_sensor_heading:
        import dataclasses
        ps = refine_sensor_headings(model, table, settings, sensors, movement_s=movement_s)
        settings = dataclasses.replace(settings, sensor_heading_rad=ps.sensor_heading_rad)
        pre = ps.report_lines()
    if base_imu and refine:
        t = table.time_s
        start = static_window_s[1] if static_window_s else t[0] + 1.0
        if (t > start).sum() >= 10:
            ref = refine_heading(model, table, settings, sensors, movement_s=movement_s)
            cal = ref.calibration
        else:
            cal = calibrate(model, table, settings, sensors)
            cal.notes.append("no movement after the static pose: heading not refined")
    else:
        cal = calibrate(model, table, settings, sensors)
    mv = None
    if mode == "movement":
        t = table.time_s
        start = static_window_s[1] if static_window_s else t[0] + 1.0
        if refine_window_s is None and (t > start).sum() < 20:
            msg = "no movement after the static pose: sensor mountings not refined (static calibration kept)"
            cal.notes.append(msg)
            if refine_mountings_mode is not None:
                warnings.warn(msg, stacklevel=2)
        else:
            from imukin.calibration.refine import RefineSettings, refine_mountings
            mv = refine_mountings(model, table, cal, sensors, RefineSettings(window_s=refine_window_s),
                                  static_window_s=static_window_s)
            cal = mv.calibration
            if not mv.applied:
                cal.notes.extend(mv.report_lines())
    if six_d_default:
        cal.notes.append("sensor mountings not refined from the movement: per-sensor (6D) headings are on, and the "
                         "refinement would take their heading errors for mountings (--refine movement to force it)")
    write_calibrated_osim(model, cal, output, overwrite=overwrite)
    lines = pre + cal.report_lines()
    if dropped:
        msg = (f"{len(dropped)} data column(s) not calibrated, no body of the model: {_unmatched(dropped, valid)}")
        warnings.warn(msg, stacklevel=2)
        lines.append("warning: " + msg)
    return CalibrateRunResult(cal, Path(output), ref, lines, mv)


def _segment_ik(model, table, sensors, R_data, mask, weights, method):
    """Segment-pair joint solving with one of the thesis's estimators (``ik.method``)."""
    import time
    R = R_data @ quat_to_matrix(table.orientations(sensors)[mask])
    t = time.perf_counter()
    seg = solve_segments(model, table.time_s[mask], R, sensors, method, EstimatorParams(learning_rate=0.1))
    fps = mask.sum() / max(time.perf_counter() - t, 1e-9)
    q = seg.q.copy()
    unsolved = [n for i, n in enumerate(model.coordinate_names) if np.all(np.isnan(q[:, i]))]
    q = np.where(np.isnan(q), model.default_q, q)
    ik = OrientationIK(model, sensors, weights, IKSettings())
    valid = np.all(np.isfinite(R), axis=(2, 3))
    ok = ik.solvable(valid)
    q[~ok] = np.nan   # frames without the data to observe every coordinate: NaN, as with the full-body solvers
    cost, err = ik.cost(np.where(ok[:, None], q, model.default_q), R)
    cost[~ok], err[~ok] = np.nan, np.nan
    missing, notes = missing_data_notes(table.time_s[mask], valid, list(sensors), ~ok)
    res = IKResult(table.time_s[mask], q, model.coordinate_names, ik.rotational.copy(), list(sensors), err, cost,
                   np.array([0]), list(seg.solved), unsolved, notes, ~ok, missing)
    lines = [f"method {method}: segment pairs " + ", ".join(sj.name for sj in seg.joints)]
    frozen = sorted({f for sj in seg.joints for f in sj.frozen})
    if frozen:
        lines.append("approximations: " + "; ".join(frozen))
    return res, fps, lines


def native_ik(model_path, orientations_path, output, *, sensor_to_opensim_deg=None, time_s=None, overwrite=False,
              weights=None, progress=None, rate_hz=None, method: str = "exact",
              chunk_frames: int | None = None) -> IKRunResult:
    """``imukin ik``: IK with the data rotation recorded by ``imukin calibrate`` (heading included).

    method: "exact" (the full-body solver), "opensense" (OpenSense's own per-frame IPOPT solve, its answers
    on the same data), or one of the thesis's estimators "euler", "riemannian", "generalized", which solve
    each instrumented segment pair on its own (eq. 3.1).

    chunk_frames: with method "exact", a .sto longer than this many rows is read, solved and written chunk by
    chunk (memory O(chunk_frames), the same frames as one solve; the outcome's ``result`` is then None)."""
    if method not in (*METHODS, "opensense"):
        raise ConfigError(f"unknown IK method {method!r}", hint=f"use one of {', '.join(METHODS)}, opensense")
    if sensor_to_opensim_deg is not None:
        sensor_to_opensim_deg = check_angle_unit(sensor_to_opensim_deg, "deg", what="--sensor-to-opensim")
    out, err = native_ik_paths(output)
    check_outputs([out, err], overwrite=overwrite)
    _phase(progress, f"loading {Path(model_path).name}")
    model = load_osim(model_path)
    rec = read_calibration_record(model_path)
    _phase(progress, f"reading {Path(orientations_path).name}")
    table, chunks, reader = _peek_chunks(orientations_path, chunk_frames if method == "exact" else None)
    if table is None and chunks is None:
        table = read_orientations(orientations_path, rate_hz)
    sensors, skipped = _model_sensors(model, table if chunks is None else reader.names, orientations_path)
    lines = []
    if rec is not None:
        R_data = np.asarray(rec["R_world_to_ground"], float)
        sh = rec.get("sensor_heading_rad") or {}
        if sh:
            R_data = np.stack([R_data @ world_vertical_rotation(rec["sensor_to_opensim_rad"], sh.get(s, 0.0))
                               for s in sensors])
            lines.append(f"per-sensor heading offsets from the calibration record ({len(sh)} sensors)")
        if sensor_to_opensim_deg is not None and not np.allclose(
                space_fixed_xyz(np.radians(sensor_to_opensim_deg)), space_fixed_xyz(rec["sensor_to_opensim_rad"]),
                atol=1e-6):
            raise ConfigError(f"--sensor-to-opensim {tuple(sensor_to_opensim_deg)} deg differs from the "
                              f"{tuple(np.degrees(rec['sensor_to_opensim_rad']).round(4))} deg the model was calibrated with",
                              path=model_path, hint="omit the option, or recalibrate with the new rotation")
        src = (" (its imukin_imu_world frames: the model was re-saved by OpenSim)" if rec.get("from") == "frames"
               else "")
        lines.append(f"data rotation from the calibration record{src} (heading {np.degrees(rec['heading_rad']):+.2f} deg)")
    else:
        R_data = space_fixed_xyz(np.radians(sensor_to_opensim_deg or (0, 0, 0)))
        lines.append("warning: model has no imukin calibration record (not calibrated by imukin calibrate): data "
                     f"rotated by --sensor-to-opensim {' '.join(f'{v:g}' for v in (sensor_to_opensim_deg or (0, 0, 0)))}"
                     " deg only, no heading correction (OpenSense's convention)")
    if chunks is not None:
        out = Path(output)
        err = out.with_name(out.stem + "_orientationErrors.sto")
        sr = _stream_ik(model, reader.names, chunks, sensors, R_data, time_s or (-np.inf, np.inf), weights,
                        IKSettings(), out, err, overwrite, {"imukin_mode": "native"}, progress, orientations_path,
                        lambda: reader.estimated_frames)
        lines += _streamed_lines(sr, chunk_frames, None)
        if sr.unobserved:
            lines.append(f"unobserved (held at default): {', '.join(sr.unobserved)}")
        lines += sr.notes
        if skipped:
            lines.append(f"data columns without a model frame, ignored: {', '.join(skipped)}")
        return IKRunResult(None, out, err, sr.fps, lines)
    mask = _time_mask(table.time_s, time_s or (-np.inf, np.inf), orientations_path)
    if method == "opensense":
        res, fps = _run_ik(model, table, sensors, R_data, mask, weights, None, progress, solver="opensense")
    elif method != "exact":
        res, fps, more = _segment_ik(model, table, sensors, R_data, mask, weights, method)
        lines += more
    else:
        res, fps = _run_ik(model, table, sensors, R_data, mask, weights, IKSettings(), progress)
    _phase(progress, f"writing {out.name}")
    _write_ik(res, out, err, overwrite, {"imukin_mode": "native"})
    lines += [f"{res.q.shape[0]} frames {res.time_s[0]:.3f}-{res.time_s[-1]:.3f} s, {fps:,.0f} frames/s",
              f"orientation error RMS {np.degrees(np.sqrt(np.nanmean(res.errors_rad**2))):.3f} deg"]
    if res.unobserved:
        how = {"exact": "unobserved (held at default)", "opensense": "unobserved (drifting as in OpenSense)"}
        lines.append(f"{how.get(method, 'not solved (held at default)')}: {', '.join(res.unobserved)}")
    lines += res.notes
    if skipped:
        lines.append(f"warning: data columns without a model frame, ignored: "
                     f"{_unmatched(skipped, [n.name for n in model.nodes if n.name.endswith('_imu')])}")
    return IKRunResult(res, out, err, fps, lines)


@dataclass(frozen=True)
class FuseRunResult:
    """What ``fuse_file`` made: the fused table, the .sto written and the summary lines."""

    """``table`` is None when the recording was fused in chunks (the orientations are in the file only)."""
    table: ImuTable | None
    output: Path
    lines: list[str] = field(default_factory=list)


def _fusion_inputs(name, s, path, use_mag):
    """(gyr, acc, mag or None) of one sensor, checked: both present, no missing values."""
    if s.gyr_rad_s is None or s.acc_m_s2 is None:
        raise InputError("has no gyroscope and accelerometer data to fuse", sensor=name,
                         path=path, hint="fusion needs Gyr and Acc columns")
    gyr, acc = s.gyr_rad_s, s.acc_m_s2
    mag = s.mag if (use_mag and s.mag is not None) else None
    for arr, what in ((gyr, "gyroscope"), (acc, "accelerometer"), (mag, "magnetometer")):
        if arr is not None and not np.all(np.isfinite(arr)):
            raise InputError(f"{what} has {int((~np.isfinite(arr)).any(axis=1).sum())} rows with missing values",
                             sensor=name, path=path,
                             hint="fill short gaps with imukin.signal.fill_gaps first")
    return gyr, acc, mag


def fuse_table(table: ImuTable, method: str = "vqf", params: dict | None = None, *, cutoff_hz: float | None = None,
               use_mag: bool = True, progress=None) -> tuple[ImuTable, list[str]]:
    """Orientations (ENU earth frame, sensor-to-earth) for every sensor of a raw trial.

    Sensors need acc and gyr; mag is used when present and ``use_mag``. ``cutoff_hz`` low-passes the raw
    signals first (zero-phase Butterworth, imukin.signal.lowpass). Existing orientation columns are replaced.
    ``progress(done, total)`` is called after each sensor."""
    from imukin import fusion   # lazy: numba kernels, only for raw-signal input
    params = dict(params or {})
    out = {}
    lines = []
    for k, (name, s) in enumerate(table.sensors.items()):
        first = k == 0 and not method.startswith("vqf")  # numba filters: compiled on the first run after install
        _phase(progress, f"{name}: {method}" + (" (loading the compiled filter; compiled and cached on the first run "
                                                 "after install, or ahead: python -m imukin.apps.precompile)"
                                                 if first else ""))
        gyr, acc, mag = _fusion_inputs(name, s, table.source.get("path"), use_mag)
        if cutoff_hz:
            from imukin.signal import lowpass   # lazy: scipy.signal
            gyr = lowpass(gyr, table.rate_hz, cutoff_hz)
            acc = lowpass(acc, table.rate_hz, cutoff_hz)
            mag = None if mag is None else lowpass(mag, table.rate_hz, cutoff_hz)
        res = fusion.fuse(gyr, acc, mag, rate_hz=table.rate_hz, method=method, **params)
        out[name] = SensorData(quat=res.quat, acc_m_s2=s.acc_m_s2, gyr_rad_s=s.gyr_rad_s, mag=s.mag,
                               mag_unit=s.mag_unit)
        lines.append(f"{name}: {method} {'9D' if mag is not None else '6D'}")
        if progress is not None:
            progress(k + 1, len(table.sensors))
    src = dict(table.source)
    src["fusion"] = {"method": method, "params": params, "cutoff_hz": cutoff_hz, "earth_frame": "ENU"}
    return ImuTable(table.time_s, table.rate_hz, out, src), lines


def _raw_chunks(path, chunk_frames, rate_hz):
    """Chunk iterator of a raw recording whose reader can read in chunks (APDM, imukin CSV), else None."""
    p = Path(path)
    if chunk_frames is None or not p.is_file() or p.suffix.lower() != ".csv":
        return None
    with open(p, "rb") as fh:
        head = fh.read(2000).decode("utf-8", errors="replace")
    if "Sample Rate" in head or "/Orientation/" in head:
        return io.apdm.iter_apdm(p, chunk_frames, rate_hz)
    if "X[s]" in head or "X [s]" in head or "Trigno" in head:
        return None  # Delsys: read whole
    return io.csv.iter_csv(p, chunk_frames, rate_hz)


def fuse_file(input_path, output, *, method="vqf", params=None, rate_hz=None, cutoff_hz=None, use_mag=True,
              overwrite=False, progress=None, chunk_frames: int | None = None) -> FuseRunResult:
    """``imukin fuse``: raw acc/gyr/(mag) -> orientations .sto (sensor-to-ENU-earth quaternions).

    chunk_frames: an APDM or imukin CSV recording longer than this many rows is read, fused and written chunk
    by chunk with an online method and no ``cutoff_hz`` (memory O(chunk_frames); the rows equal a fusion
    of the whole recording; the outcome's ``table`` is then None). Other readers and the offline methods
    read the whole recording."""
    check_outputs([output], overwrite=overwrite)
    from imukin.fusion.chunked import CHUNKABLE   # lazy: numba kernels, only for raw-signal input
    chunks = None
    _phase(progress, f"reading {Path(input_path).name}")
    if chunk_frames is not None and method in CHUNKABLE and not cutoff_hz:
        chunks = _raw_chunks(input_path, chunk_frames, rate_hz)
    table = None
    if chunks is not None:
        first = next(chunks)
        second = next(chunks, None)
        if second is None:
            table = first
        else:
            return _fuse_chunks(first, itertools.chain([second], chunks), output, method, params, use_mag,
                                overwrite, chunk_frames, progress)
    if table is None:
        _phase(progress, f"reading {Path(input_path).name}")
        table = read_imu(input_path, rate_hz)
    fused, lines = fuse_table(table, method, params, cutoff_hz=cutoff_hz, use_mag=use_mag, progress=progress)
    _phase(progress, f"writing {Path(output).name}")
    write_sto(fused, output, overwrite=overwrite)
    lines.append(f"{len(fused.names)} sensors x {fused.n_frames} frames at {fused.rate_hz:g} Hz; orientations are "
                 "in the ENU earth frame (z up): calibrate with --sensor-to-opensim -90 0 0")
    if not use_mag or any(s.mag is None for s in table.sensors.values()):
        lines.append("6D fusion: each sensor's heading drifts on its own; see docs/fusion.md")
    return FuseRunResult(fused, Path(output), lines)


def _fuse_chunks(first: ImuTable, rest, output, method, params, use_mag, overwrite, chunk_frames,
                 progress=None) -> FuseRunResult:
    """Fusion chunk by chunk, each sensor's filter state carried over; rows appended to the .sto as they come."""
    from imukin.fusion.chunked import ChunkedFusion   # lazy: numba kernels, only for raw-signal input
    names = first.names
    path = first.source.get("path")
    fusers = {n: ChunkedFusion(method, first.rate_hz, params) for n in names}
    nine = {}
    n = 0
    k = 0
    with StoWriter(output, names, first.rate_hz, name=first.source.get("name", Path(output).stem),
                   overwrite=overwrite) as w:
        for k, chunk in enumerate(itertools.chain([first], rest), 1):
            _phase(progress, f"chunk {k}: fusing {chunk.n_frames:,} rows from {chunk.time_s[0]:.0f} s ({method})")
            q = np.empty((chunk.n_frames, len(names), 4))
            for j, name in enumerate(names):
                gyr, acc, mag = _fusion_inputs(name, chunk.sensors[name], path, use_mag)
                nine[name] = mag is not None
                q[:, j] = fusers[name].run(gyr, acc, mag)
            w.write(chunk.time_s, q)
            n += chunk.n_frames
    lines = [f"{name}: {method} {'9D' if nine[name] else '6D'}" for name in names]
    lines.append(f"{len(names)} sensors x {n} frames at {first.rate_hz:g} Hz; orientations are "
                 "in the ENU earth frame (z up): calibrate with --sensor-to-opensim -90 0 0")
    lines.append(f"read, fused and written in {k} chunks of up to {chunk_frames:,} rows (--chunk-frames)")
    if not all(nine.values()):
        lines.append("6D fusion: each sensor's heading drifts on its own; see docs/fusion.md")
    return FuseRunResult(None, Path(output), lines)


# ------------------------------------------------------------------------------------------------ marker IK
@dataclass(frozen=True)
class MarkerIKRunResult:
    """What a marker-IK command made: the solver's result, the files written (None: not asked for),
    frames/s of the solve and the summary lines."""

    result: object  # imukin.ik.markers.MarkerIKResult
    mot_path: Path | None
    errors_path: Path | None
    locations_path: Path | None
    fps: float
    lines: list[str] = field(default_factory=list)


def _read_marker_file(path):
    from imukin.io.markers import read_markers   # imukin.io.markers: TRC / C3D readers
    return read_markers(path)


def _marker_frames(time_s: np.ndarray, time_range, path) -> tuple[slice, list[str]]:
    """OpenSim's frame selection: the range clipped to the data, then the rows nearest its two ends."""
    t0, t1 = time_range
    notes = []
    if not t0 < t1:
        raise ConfigError(f"time range {t0:g}-{t1:g} s: the start must come before the end", path=path,
                          hint="fix <time_range> (or --time T0 T1)")
    if t0 > time_s[-1] + 1e-9 or t1 < time_s[0] - 1e-9:
        raise ConfigError(f"time range {t0:g}-{t1:g} s is outside the marker data ({time_s[0]:.3f}-{time_s[-1]:.3f} s)",
                          path=path, hint="fix <time_range> (or --time)")
    if (np.isfinite(t0) and t0 < time_s[0] - 1e-9) or (np.isfinite(t1) and t1 > time_s[-1] + 1e-9):
        notes.append(f"warning: time range {t0:g}-{t1:g} s reaches past the marker data; solved "
                     f"{max(t0, time_s[0]):.3f}-{min(t1, time_s[-1]):.3f} s (OpenSim clips it the same way)")
    a = int(np.argmin(np.abs(time_s - max(t0, time_s[0]))))
    b = int(np.argmin(np.abs(time_s - min(t1, time_s[-1]))))
    return slice(a, b + 1), notes


def _coordinate_series(path: Path, model, names: list[str], setup_path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Coordinate values [rad, m] of ``names`` from a .mot/.sto (OpenSim's coordinate_file), by coordinate name or
    by its state path (/jointset/J/NAME/value)."""
    table = io.read_mot(path)
    cols = {}
    for k, lab in enumerate(table.labels):
        parts = [p for p in lab.split("/") if p]
        key = parts[-2] if len(parts) >= 2 and parts[-1] == "value" else lab
        cols.setdefault(key, k)
    out = {}
    for n in names:
        if n not in cols:
            near = closest(n, list(cols))
            raise ConfigError(f"coordinate task '{n}' takes its values from_file, but {path.name} has no column "
                              f"'{n}'", path=setup_path, hint=f"closest column: {near}" if near else None)
        v = table.values[:, cols[n]].astype(float)
        c = model.coordinates[model.coord_index(n)]
        if table.in_degrees and c.opensim_motion_type == "rotational":
            v = np.radians(v)
        out[n] = (table.time_s, v)
    return out


def _marker_ik_from_tasks(model, marker_tasks, coordinate_tasks, settings, *, data_names, setup_path,
                          coordinate_file=None):
    """MarkerIK from task lists (setup or task-set file); unknown names are ConfigErrors naming the file line and
    the closest names in the model and the data."""
    from imukin.ik.markers import CoordinateTask, MarkerIK
    weights = {}
    for t in marker_tasks:
        if t.name not in model.marker_names:
            near_m = ", ".join(difflib_close(t.name, model.marker_names)) or _none_close(model.marker_names)
            near_d = ", ".join(difflib_close(t.name, data_names)) or _none_close(data_names)
            raise ConfigError(f"marker task '{t.name}' names no marker of model '{model.name}' (closest in the model: "
                              f"{near_m}; in the marker file: {near_d})", path=setup_path, line=t.line)
        if t.apply:
            weights[t.name] = t.weight
    if not marker_tasks:  # OpenSim without marker tasks: every marker of the file and the model, weight 1
        weights = {m: 1.0 for m in data_names if m in set(model.marker_names)}
    ctasks = []
    applied = [t for t in coordinate_tasks if t.apply]
    for t in coordinate_tasks:
        if t.name not in model.coordinate_names:
            near = ", ".join(difflib_close(t.name, model.coordinate_names)) or _none_close(model.coordinate_names,
                                                                                             "coordinates")
            raise ConfigError(f"coordinate task '{t.name}' names no coordinate of model '{model.name}' (closest: {near})",
                              path=setup_path, line=t.line)
    from_file = [t.name for t in applied if t.value_type == "from_file"]
    series = {}
    if from_file:
        if coordinate_file is None:
            raise ConfigError(f"coordinate task(s) {', '.join(from_file)} take values from_file, but <coordinate_file> "
                              "is empty", path=setup_path)
        series = _coordinate_series(Path(coordinate_file), model, from_file, setup_path)
    for t in applied:
        if t.value_type == "manual_value":
            ctasks.append(CoordinateTask(t.name, t.weight, value=t.value))
        elif t.value_type == "from_file":
            ctasks.append(CoordinateTask(t.name, t.weight, time_s=series[t.name][0], values=series[t.name][1]))
        else:
            ctasks.append(CoordinateTask(t.name, t.weight))
    if not weights and not marker_tasks:
        raise InputError(f"no marker to track: none of the {len(model.marker_names)} markers of model '{model.name}' "
                         f"is in the marker data ({_none_close(data_names)[len('none close; '):]}; the model's: "
                         f"{', '.join(model.marker_names[:5])}{' ...' if len(model.marker_names) > 5 else ''})",
                         path=setup_path, hint="rename the markers (file or model) so they match")
    if not weights:
        raise ConfigError("no marker to track: no applied IKMarkerTask", path=setup_path)
    return MarkerIK(model, weights, ctasks, settings)


def _none_close(valid, what: str = "markers", shown: int = 5) -> str:
    """'none close; 41 markers: a, b, c, d, e ...': when no name is like the unknown one, what there is."""
    valid = list(valid)
    return f"none close; {len(valid)} {what}: " + ", ".join(valid[:shown]) + (" ..." if len(valid) > shown else "")


def difflib_close(name: str, valid, n: int = 3) -> list[str]:
    """Names of ``valid`` like ``name`` (:func:`imukin.errors.close_names`: unrelated names are left out)."""
    return close_names(name, valid, n)


def _solve_markers(ik, table, frames, progress, source):
    import time
    t = table.time_s[frames]
    P = table.positions_m[frames]
    _phase(progress, "loading the marker IK kernels (compiled and cached on the first run)")
    ik.warm_up(table.names, streaming=False)  # the compiled kernels and the set-up for these markers, untimed
    _phase(progress, "solving")
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the notes come back in res.notes and go into the summary
        res = ik.solve(t, P, table.names, progress=progress, source=source)
    return res, len(t) / max(time.perf_counter() - t0, 1e-9)


def _marker_summary(res, fps: float) -> list[str]:
    rms = res.rms_m
    mx = res.max_m
    worst = int(np.nanargmax(mx)) if np.isfinite(mx).any() else None
    lines = [f"{res.n_frames} frames {res.time_s[0]:.3f}-{res.time_s[-1]:.3f} s, {fps:,.0f} frames/s, "
             f"{len(res.marker_names)} markers",
             f"marker error RMS {1e3 * np.nanmean(rms):.2f} mm (mean over frames), max {1e3 * np.nanmax(mx):.2f} mm"
             + (f" (t = {res.time_s[worst]:.3f} s, "
                f"{res.marker_names[int(np.nanargmax(np.where(res.present[worst], res.errors_m[worst], -1)))]})"
                if worst is not None else "")]
    if res.at_limits:
        lines.append("coordinates at a limit of their range: " + ", ".join(
            f"{c} ({n} frame{'s' if n > 1 else ''})" for c, n in res.at_limits.items()))
    else:
        lines.append("no coordinate at a limit of its range")
    if res.unobserved:
        lines.append(f"unobserved (no tracked marker or task moves them; held at default): {', '.join(res.unobserved)}")
    return lines + list(res.notes)


def _write_marker_ik(res, mot, err, loc, overwrite, header):
    with output_group():
        if mot is not None:
            write_mot(res.to_motion(name=mot.stem), mot, overwrite=overwrite, extra_header=header)
        if err is not None:
            write_mot(res.errors_table(), err, overwrite=overwrite)
        if loc is not None:
            write_mot(res.locations_table(), loc, overwrite=overwrite)


#: marker IK solvers: "exact" (the minimum of OpenSim's cost) or "opensim" (OpenSim's own solve, where it stops)
MARKER_IK_SOLVERS = ("exact", "opensim")


def run_marker_ik_setup(setup_path, model=None, results_dir=None, overwrite=False, *, progress=None,
                        solver: str = "exact") -> MarkerIKRunResult:
    """``imukin opensim ik``: OpenSim's InverseKinematicsTool from its setup file.

    Writes ``output_motion_file`` (relative to the setup file, as OpenSim; into ``results_dir`` when given),
    ``<name>_ik_marker_errors.sto`` (report_errors) and ``<name>_ik_model_marker_locations.sto``
    (report_marker_locations) into the results directory. ``model``: a .osim path (or a loaded Model) in
    place of <model_file>. ``solver``: "exact" (default) solves OpenSim's cost to its minimum on every frame
    (:class:`imukin.ik.markers.MarkerIK`, fast); "opensim" reproduces OpenSim's own per-frame solve at the
    setup's ``accuracy`` (:class:`imukin.ik.marker_assembler.OpenSimMarkerIK`), so the answers are
    OpenSim's, including where it stops short of the minimum; either way the summary says how far the two
    differ. ``setup_path`` may be a :class:`imukin.io.marker_setup.MarkerIKSetup` already read (e.g. with its marker
    file replaced)."""
    from imukin.ik.markers import MarkerIKSettings
    from imukin.io.marker_setup import MarkerIKSetup, read_marker_ik_setup
    from imukin.model import Model
    if solver not in MARKER_IK_SOLVERS:
        raise ConfigError(f"solver must be one of {', '.join(MARKER_IK_SOLVERS)}, not {solver!r}")
    st = setup_path if isinstance(setup_path, MarkerIKSetup) else read_marker_ik_setup(setup_path)
    if st.marker_file is None:
        raise ConfigError("<marker_file> is empty", path=st.path)
    rdir = Path(results_dir) if results_dir else st.results_directory
    mot = st.output_motion_file
    lines = []
    if mot is not None and results_dir:
        mot = rdir / mot.name
    if mot is None:
        lines.append("warning: no <output_motion_file> in the setup: no .mot written (OpenSim writes none either)")
    err = rdir / st.errors_file.name if st.report_errors else None
    loc = rdir / st.locations_file.name if st.report_marker_locations else None
    outs = [p for p in (mot, err, loc) if p is not None]
    check_outputs(outs, overwrite=overwrite, hint="pass --overwrite to replace them, or choose another --results-dir")
    if isinstance(model, Model):
        m = model
    else:
        mpath = Path(model) if model else st.model_file
        if mpath is None:
            raise ConfigError("no model: <model_file> is empty and --model not given", path=st.path)
        _phase(progress, f"loading {mpath.name}")
        m = load_osim(mpath)
    _phase(progress, f"reading {st.marker_file.name}")
    table = _read_marker_file(st.marker_file)
    frames, notes = _marker_frames(table.time_s, st.time_range, st.path)
    settings = MarkerIKSettings(constraint_weight=st.constraint_weight, accuracy=st.accuracy)
    ik = _marker_ik_from_tasks(m, st.marker_tasks, st.coordinate_tasks, settings, data_names=table.names,
                               setup_path=st.path, coordinate_file=st.coordinate_file)
    exact, fps_exact = _solve_markers(ik, table, frames, progress, st.marker_file)
    if solver == "opensim":
        from imukin.ik.marker_assembler import OpenSimMarkerIK
        replica = OpenSimMarkerIK(ik.model, ik.marker_weights, ik.tasks, ik.settings)
        res, fps = _solve_markers(replica, table, frames, progress, st.marker_file)
        how = [f"OpenSim solver: {replica.solver_name} at accuracy {st.accuracy:g}, as OpenSim's "
               "InverseKinematicsTool"] + _marker_early_stop_lines(res, exact, fps_exact)
    else:
        res, fps = exact, fps_exact
        how = _marker_exact_lines(st.accuracy)
    _phase(progress, "writing the results")
    _write_marker_ik(res, mot, err, loc, overwrite, {"imukin_mode": "opensim-ik", "imukin_solver": solver})
    lines = _marker_summary(res, fps) + how + notes + lines
    return MarkerIKRunResult(res, mot, err, loc, fps, lines)


def _marker_exact_lines(accuracy: float) -> list[str]:
    """How the default exact answer relates to OpenSim's (figures measured on gait2354 walk1, not re-run)."""
    return [f"exact minimum of OpenSim's cost on every frame. OpenSim's own solver stops at its accuracy "
            f"({accuracy:g} here; documented on gait2354 walk1 at 1e-5, not measured on this data: marker error max "
            "up to 0.135 mm and angles up to 0.12 deg from the minimum; docs/markers.md); --solver opensim reproduces "
            "its answers on this data and reports the difference frame by frame"]


def _marker_early_stop_lines(res, exact, fps_exact: float, tol: float = 1e-12) -> list[str]:
    """What OpenSim's early stops cost: frames whose cost is above the exact minimum, and by how much."""
    gap = res.cost - exact.cost
    late = np.flatnonzero(gap > tol)
    if late.size == 0:
        return [f"OpenSim's solver reached the minimum on every frame (within {tol:g} of the exact cost)"]
    free = [res.coordinate_names.index(c) for c in res.free if c not in res.unobserved]
    d = np.abs(res.q[late][:, free] - exact.q[late][:, free])
    d[:, res.rotational[free]] = np.degrees(d[:, res.rotational[free]])
    k = int(np.nanargmax(np.nanmax(d, axis=0)))
    dm = np.nanmax(np.abs(res.max_m - exact.max_m))
    return [f"OpenSim's solver stopped short of the minimum on {late.size} of {gap.size} frames "
            f"(cost up to {np.nanmax(gap):.2g} above it; {res.coordinate_names[free[k]]} up to "
            f"{np.nanmax(d[:, k]):.3f} {'deg' if res.rotational[free[k]] else 'm'} away; marker error max up to "
            f"{1e3 * dm:.3f} mm apart); --solver exact gives the minimum at {fps_exact:,.0f} frames/s"]


def native_marker_ik(model_path, markers_path, output, *, tasks=None, time_s=None, overwrite=False, progress=None,
                     constraint_weight: float = np.inf) -> MarkerIKRunResult:
    """``imukin ik --markers``: marker IK of a .trc/.c3d trial on a model, OpenSim's cost at its minimum.

    tasks: an IKTaskSet file (or an InverseKinematicsTool setup, whose IKTaskSet is used); without it every
    model marker found in the data is tracked with weight 1 (OpenSim's default). Writes ``output`` (.mot) and
    ``<stem>_marker_errors.sto`` beside it."""
    from imukin.ik.markers import MarkerIKSettings
    from imukin.io.marker_setup import read_ik_task_set
    out = Path(output)
    err = out.with_name(out.stem + "_marker_errors.sto")
    check_outputs([out, err], overwrite=overwrite)
    _phase(progress, f"loading {Path(model_path).name}")
    model = load_osim(model_path)
    mtasks, ctasks = read_ik_task_set(tasks) if tasks else ([], [])
    _phase(progress, f"reading {Path(markers_path).name}")
    table = _read_marker_file(markers_path)
    frames, notes = _marker_frames(table.time_s, time_s or (-np.inf, np.inf), markers_path)
    ik = _marker_ik_from_tasks(model, mtasks, ctasks, MarkerIKSettings(constraint_weight=constraint_weight),
                               data_names=table.names, setup_path=tasks or markers_path)
    res, fps = _solve_markers(ik, table, frames, progress, markers_path)
    _phase(progress, f"writing {out.name}")
    _write_marker_ik(res, out, err, None, overwrite, {"imukin_mode": "native-marker-ik"})
    return MarkerIKRunResult(res, out, err, None, fps, _marker_summary(res, fps) + notes)
