"""OpenSim's ScaleTool: scale a generic model to a subject from a static marker trial, then place its markers.

:func:`run_scale_setup` runs a Scale setup file as OpenSim 4.6 does:

1. GenericModelMaker: load ``model_file``, replace its markers by ``marker_set_file``'s, rename the model to
   the tool's name.
2. ModelScaler, in ``scaling_order``: *measurements* (each marker pair's model distance in the default pose,
   the experimental distance averaged over the frames of ``time_range``, their ratio averaged over the
   pairs, set on the listed bodies' axes) and *manualScale* (the ScaleSet's factors); then
   :func:`imukin.model.scale.scale_model_tree` (geometry, masses to the subject mass).
3. MarkerPlacer: average the static trial over ``time_range``, solve the static pose by marker IK with the
   IKTaskSet, move every non-fixed marker onto its experimental position expressed in its body.

Where OpenSim is silent, imukin says so: a NaN marker in some frames of a measurement gives a warning naming
measurement, marker and frames, and the distance from the frames that have both markers (OpenSim leaves the
body at scale 1); a marker movement above ``max_marker_movement`` is a warning (as OpenSim's log); a
measurement ratio far from 1 (mm data labelled m) is an error naming the unit problem; names of bodies and
markers the model or the data lack are errors with the closest names.
"""

from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imukin.errors import ConfigError, InputError, ModelError, names_hint
from imukin.io.files import atomic_write_text, check_outputs, output_group
from imukin.io.opensim_xml import closest
from imukin.io.scale_setup import ScaleSetup, read_scale_setup
from imukin.model import Marker, Model, load_marker_set, load_osim
from imukin.model.scale import model_from_tree, osim_text, scale_model_tree, scale_set_entries, write_scale_set

__all__ = ["MeasurementResult", "PlacementResult", "ScaleRunResult", "measurement_scale_factors",
           "average_markers", "place_markers", "relocate_markers", "run_scale_setup", "model_with_markers_tree"]

#: A measured scale factor outside this range is a unit problem or a wrong marker, not a subject.
PLAUSIBLE_SCALE = (0.2, 5.0)


@dataclass
class MeasurementResult:
    """One measurement: the factor (mean of the pairs' ratios) and per pair (marker 1, marker 2, model
    distance [m], experimental distance [m], frames used)."""
    name: str
    factor: float
    pairs: list[tuple[str, str, float, float, int]]
    bodies: dict[str, tuple[str, ...]]


@dataclass
class PlacementResult:
    """MarkerPlacer: static pose q (n,) [rad, m] at ``time_s``, markers moved {name: distance [m]},
    IK marker errors (RMS, max [m], worst marker), the solver that gave the pose."""
    time_s: float
    q: np.ndarray
    coordinate_names: list[str]
    moved_m: dict[str, float]
    rms_error_m: float
    max_error_m: float
    worst_marker: str
    solver: str = ""


@dataclass
class ScaleRunResult:
    """What :func:`run_scale_setup` did: factors (3,) per frame name, measurements, placement, files."""
    setup: ScaleSetup
    scales: dict[str, np.ndarray]
    measurements: list[MeasurementResult]
    model_tree: ET.Element | None
    placement: PlacementResult | None
    written: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    body_names: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        p = self.placement
        return {
            "setup": str(self.setup.path),
            "scales": {b: [float(v) for v in self.scales.get(b, np.ones(3))] for b in self.body_names},
            "measurements": [{"name": m.name, "factor": m.factor, "bodies": list(m.bodies),
                              "pairs": [{"markers": [a, b], "model_m": dm, "data_m": de, "frames": n}
                                        for a, b, dm, de, n in m.pairs]} for m in self.measurements],
            "placement": None if p is None else {
                "time_s": p.time_s, "markers_moved": len(p.moved_m),
                "max_movement_m": max(p.moved_m.values(), default=0.0),
                "ik_rms_error_m": p.rms_error_m, "ik_max_error_m": p.max_error_m, "worst_marker": p.worst_marker,
                "solver": p.solver},
            "written": [str(w) for w in self.written],
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        lines = [f"scaled {self.setup.name or 'model'} ({self.setup.path.name})"]
        for m in self.measurements:
            frames = min((p[4] for p in m.pairs), default=0)
            lines.append(f"  measurement {m.name}: {m.factor:.6f} from {len(m.pairs)} marker pair"
                         f"{'s' if len(m.pairs) != 1 else ''} ({frames} frames) -> {', '.join(m.bodies) or 'no body'}")
        lines.append("  scale factors (X Y Z):")
        for b in self.body_names:
            s = self.scales.get(b, np.ones(3))
            lines.append(f"    {b:<16s} " + " ".join(f"{v:.6f}" for v in s))
        p = self.placement
        if p is not None:
            mx = max(p.moved_m.items(), key=lambda kv: kv[1], default=("-", 0.0))
            lines.append(f"markers placed: {len(p.moved_m)} moved, max movement {mx[1] * 1000:.1f} mm ({mx[0]}); "
                         f"static-pose IK RMS {p.rms_error_m * 1000:.2f} mm, max {p.max_error_m * 1000:.2f} mm "
                         f"({p.worst_marker})")
            lines.append(f"static pose solver: {p.solver}")
        if self.warnings:
            lines.append(f"{len(self.warnings)} warning{'s' if len(self.warnings) > 1 else ''} (above)")
        for w in self.written:
            lines.append(f"wrote {w}")
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ markers
def _read_markers(path: Path):
    """The marker file as a MarkerTable (time_s, names, positions_m (N, M, 3) [m], units)."""
    if not path.is_file():
        raise InputError("marker file not found", path=path)
    from imukin.io.markers import read_markers   # imported when used: marker files are optional here
    return read_markers(path)


def _frame_range(time_s: np.ndarray, t0: float, t1: float) -> tuple[int, int]:
    """OpenSim's ``MarkerData::findFrameRange``: the last frame at or before t0, the first at or after t1."""
    n = len(time_s)
    start = 0
    for i in range(n - 1, -1, -1):
        if time_s[i] <= t0:
            start = i
            break
    end = n - 1
    for i in range(start, n):
        if time_s[i] >= t1:
            end = i
            break
    return start, end


def _check_range(table, tr, what: str, path, warn=None) -> tuple[float, float]:
    if tr is None:
        raise ConfigError(f"{what}: <time_range> is not set", path=path, hint="give the static trial's time range")
    t = np.asarray(table.time_s, float)
    if tr[1] < t[0] or tr[0] > t[-1]:
        raise InputError(f"{what}: <time_range> {tr[0]:g}-{tr[1]:g} s lies outside the marker data "
                         f"({t[0]:g}-{t[-1]:g} s)", path=getattr(table, "source", None) or path,
                         hint="set a time range inside the trial")
    if warn is not None and (tr[0] < t[0] or tr[1] > t[-1]):
        warn(f"{what}: <time_range> {tr[0]:g}-{tr[1]:g} s reaches past the marker data ({t[0]:g}-{t[-1]:g} s): "
             "averaged over the frames inside it (as OpenSim)")
    return tr


def _marker_index(table, name: str, what: str) -> int:
    names = list(table.names)
    if name in names:
        return names.index(name)
    raise InputError(f"{what}: marker '{name}' is not in the marker file",
                     path=getattr(table, "source", None), hint=names_hint(name, names))


def _model_marker(model: Model, name: str, what: str, path, line=None) -> Marker:
    if name in model.marker_names:
        return model.marker(name)
    raise ConfigError(f"{what}: marker '{name}' is not in the model's marker set", path=path, line=line,
                      hint=names_hint(name, model.marker_names, owner="the model"))


def average_markers(table, t0: float, t1: float) -> np.ndarray:
    """Positions (M, 3) [m] averaged over the frames ``MarkerData::averageFrames`` uses (the last frame at or
    before t0 to the first at or after t1), NaN frames skipped (NaN where a marker has none)."""
    a, b = _frame_range(np.asarray(table.time_s, float), t0, t1)
    x = np.asarray(table.positions_m, float)[a:b + 1]
    ok = ~np.isnan(x).any(axis=2)
    n = ok.sum(axis=0)
    s = np.where(ok[:, :, None], x, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = s / n[:, None]
    out[n == 0] = np.nan
    return out


# ------------------------------------------------------------------------------------------- measurements
def measurement_scale_factors(model: Model, setup: ScaleSetup, table, warn) -> list[MeasurementResult]:
    """ModelScaler's measurement factors: per applied measurement, the mean over its marker pairs of
    (experimental distance averaged over the frames of time_range) / (model distance in the default pose)."""
    sc = setup.scaler
    path = setup.path
    tr = _check_range(table, sc.time_range_s, "ModelScaler", path, warn)
    a, b = _frame_range(np.asarray(table.time_s, float), *tr)
    X = np.asarray(table.positions_m, float)[a:b + 1]
    times = np.asarray(table.time_s, float)[a:b + 1]
    q0 = model.default_q[None, :]
    out = []
    for m in sc.measurements:
        if not m.apply:
            continue
        where = f"measurement '{m.name}'"
        if not m.pairs:
            warn(f"{where} has no marker pairs; not used (as OpenSim)")
            continue
        ratios, pairs = [], []
        for k, (n1, n2) in enumerate(m.pairs):
            for n in (n1, n2):
                _model_marker(model, n, where, path, m.pair_line(k))
            i1, i2 = _marker_index(table, n1, where), _marker_index(table, n2, where)
            pm = model.marker_positions(q0, [n1, n2])[0]
            dm = float(np.linalg.norm(pm[0] - pm[1]))
            d = np.linalg.norm(X[:, i2] - X[:, i1], axis=1)
            ok = np.isfinite(d)
            if not ok.any():
                raise InputError(f"{where}: markers {n1} and {n2} are never both present in {tr[0]:g}-{tr[1]:g} s",
                                 path=getattr(table, "source", None), hint="fill the gaps or choose another range")
            if not ok.all():
                bad = [k for k in range(len(d)) if not ok[k]]
                fn = getattr(table, "frame_numbers", None)
                labels = [int(fn[a + k]) for k in bad] if fn is not None else [a + k + 1 for k in bad]
                miss = [n for n, i in ((n1, i1), (n2, i2)) if np.isnan(X[:, i]).any()]
                warn(f"{where}: marker {' and '.join(miss)} missing in {len(bad)} of {len(d)} frames "
                     f"({_ranges(labels)}; {times[bad[0]]:g}-{times[bad[-1]]:g} s): distance {n1}-{n2} from the "
                     f"{int(ok.sum())} frames that have both (OpenSim would leave the bodies at scale 1)")
            de = float(d[ok].mean())
            if dm <= 0:
                raise ModelError(f"{where}: model markers {n1} and {n2} coincide in the default pose", path=path)
            r = de / dm
            if not (PLAUSIBLE_SCALE[0] <= r <= PLAUSIBLE_SCALE[1]):
                unit = ""
                for k, u in ((1000.0, "mm data read as m"), (0.001, "m data read as mm"), (10.0, "cm/mm"),
                             (100.0, "cm data read as m"), (0.01, "m data read as cm")):
                    if 0.5 <= r / k <= 2.0:
                        unit = f": a unit problem ({u}?)"
                        break
                raise InputError(f"{where}: distance {n1}-{n2} is {de:.6g} m in the data and {dm:.6g} m in the "
                                 f"model, a ratio of {r:.4g}{unit}", path=getattr(table, "source", None),
                                 hint=f"check the Units line of the marker file (says {getattr(table, 'units', '?')!r})")
            ratios.append(r)
            pairs.append((n1, n2, dm, de, int(ok.sum())))
        out.append(MeasurementResult(m.name, float(sum(ratios) / len(ratios)), pairs, dict(m.bodies)))
    return out


def _ranges(frames: list[int]) -> str:
    """[3, 4, 5, 9] -> 'frames 3-5, 9'."""
    parts, start = [], None
    for i, f in enumerate(frames):
        if start is None:
            start = f
        if i + 1 == len(frames) or frames[i + 1] != f + 1:
            parts.append(f"{start}" if start == f else f"{start}-{f}")
            start = None
    shown = ", ".join(parts[:6]) + (", ..." if len(parts) > 6 else "")
    return f"frame{'s' if len(frames) > 1 else ''} {shown}"


def _check_bodies(names, model: Model, what: str, path, warn, line=None) -> list[str]:
    """Names in the model; a near miss (a typo) is an error, a name unlike any body a warning (ignored, as
    OpenSim ignores it; e.g. gait2392's patella in a gait2354 setup)."""
    frames = ["ground"] + list(model.bodies)
    keep = []
    for n in names:
        if n in frames:
            keep.append(n)
            continue
        near = closest(n, frames)
        if near:
            raise ConfigError(f"{what}: body '{n}' is not in model '{model.name}'", path=path,
                              line=line(n) if callable(line) else line, hint=f"closest: {near}")
        warn(f"{what}: body '{n}' is not in model '{model.name}' (nothing like it); ignored, as OpenSim does")
    return keep


def compute_scales(model: Model, setup: ScaleSetup, table, warn) -> tuple[dict[str, np.ndarray], list[MeasurementResult]]:
    """Per-frame factors (3,) from the measurements and manual scales in ``scaling_order`` (ModelScaler)."""
    sc = setup.scaler
    scales = {b: np.ones(3) for b in ["ground"] + list(model.bodies)}
    results: list[MeasurementResult] = []
    known = {}
    for m in sc.measurements:
        if m.apply:
            known[m.name] = set(_check_bodies(list(m.bodies), model, f"measurement '{m.name}'", setup.path, warn,
                                              m.body_line))
            if m.bodies and not known[m.name]:
                # a body unlike any in the model is ignored beside real ones (gait2392's patella in a gait2354
                # setup); a measurement left with no body at all can only be a setup for another model
                raise ConfigError(f"measurement '{m.name}' scales no body of model '{model.name}' (its bodies: "
                                  f"{', '.join(m.bodies)})", path=setup.path, line=m.body_line(next(iter(m.bodies))),
                                  hint=f"name bodies of the model ({len(model.bodies)}: "
                                       f"{', '.join(list(model.bodies)[:6])}, ...) or set <apply> false")
    manual = [s for s in sc.manual_scales if s.apply]
    at = {s.segment: s.line for s in manual}
    keep = set(_check_bodies([s.segment for s in manual], model, "ScaleSet", setup.path, warn, at.get))
    for s in manual:
        if s.segment not in keep:
            raise ConfigError(f"ScaleSet: a manual scale for body '{s.segment}', which model '{model.name}' does "
                              "not have", path=setup.path, line=s.line,
                              hint=f"name a body of the model ({', '.join(list(model.bodies)[:6])}, ...) or remove "
                                   "it (OpenSim would ignore it without a word)")
    for step in sc.scaling_order:
        if step == "measurements":
            if not any(m.apply for m in sc.measurements):
                continue
            if table is None:
                raise ConfigError("ModelScaler: <marker_file> is not set but measurements are used", path=setup.path)
            results = measurement_scale_factors(model, setup, table, warn)
            for r in results:
                r.bodies = {b: ax for b, ax in r.bodies.items() if b in known.get(r.name, ())}
                for body, axes in r.bodies.items():
                    for ax in axes:
                        scales[body]["XYZ".index(ax)] = r.factor
        else:
            for s in manual:
                if s.segment in keep:
                    scales[s.segment] = np.array(s.scales, float)
    return scales, results


# ----------------------------------------------------------------------------------------------- the model
def model_with_markers_tree(root: ET.Element, markers: list[Marker]) -> ET.Element:
    """A copy of an .osim tree whose MarkerSet holds ``markers`` (OpenSim 4 layout)."""
    import copy
    out = copy.deepcopy(root)
    mel = out.find("Model")
    ms = mel.find("MarkerSet")
    if ms is None:
        ms = ET.SubElement(mel, "MarkerSet", name="markerset")
    for c in list(ms):
        ms.remove(c)
    _fill_marker_set(ms, markers)
    return out


def _fill_marker_set(ms: ET.Element, markers: list[Marker]) -> None:
    """A MarkerSet element's objects (OpenSim 4 layout: parent frame socket, location [m], fixed) and groups."""
    objs = ET.SubElement(ms, "objects")
    for m in markers:
        e = ET.SubElement(objs, "Marker", name=m.name)
        ET.SubElement(e, "socket_parent_frame").text = m.frame
        ET.SubElement(e, "location").text = " ".join(repr(float(v)) for v in m.location_m)
        ET.SubElement(e, "fixed").text = "true" if m.fixed else "false"
    ET.SubElement(ms, "groups")


# ------------------------------------------------------------------------------------------ marker placer
#: MarkerPlacer's solvers: "opensim" (OpenSim's own Assembler solve, where it stops) or "exact" (the minimum)
PLACER_SOLVERS = ("opensim", "exact")

#: the accuracy OpenSim's MarkerPlacer solves its static pose to (AssemblySolver's default; it sets none)
PLACER_ACCURACY = 1e-4


def _static_pose(model: Model, weights: dict[str, float], ctasks: dict[str, tuple[float, float]], time_s: float,
                 target: np.ndarray, names: list[str], solver: str = "opensim") -> tuple[np.ndarray, str]:
    """MarkerPlacer's static pose (n,) [rad, m] and the solver's name. OpenSim's cost (Simbody's Markers goal
    plus QValue goals, locked and coupled coordinates strict) from the default pose, as MarkerPlacer's
    ``assemble``: solver "opensim" runs OpenSim's own solve at its accuracy 1e-4 and stops where it stops
    (:class:`imukin.ik.marker_assembler.OpenSimMarkerIK`), "exact" goes to the minimum
    (:class:`imukin.ik.markers.MarkerIK`); coordinates no marker moves stay at their defaults."""
    from imukin.ik.markers import CoordinateTask, MarkerIK, MarkerIKSettings
    tasks = [CoordinateTask(n, w, v) for n, (w, v) in ctasks.items()]
    if solver == "opensim":
        from imukin.ik.marker_assembler import OpenSimMarkerIK
        ik = OpenSimMarkerIK(model, weights, tasks, MarkerIKSettings(accuracy=PLACER_ACCURACY, undetermined="hold"))
        q = ik.solve(np.array([time_s]), target[None], names, q0=model.default_q, assemble_only=True).q[0]
        return q, f"opensim ({ik.solver_name}, accuracy {PLACER_ACCURACY:g}, as OpenSim's MarkerPlacer)"
    ik = MarkerIK(model, weights, tasks, MarkerIKSettings(tolerance=1e-12, max_iterations=200, undetermined="hold"))
    return ik.solve(np.array([time_s]), target[None], names, q0=model.default_q).q[0], "exact (the minimum)"


def place_markers(model: Model, setup: ScaleSetup, table, warn, solver: str = "opensim"
                  ) -> tuple[Model, PlacementResult]:
    """MarkerPlacer on a (scaled) model: returns the model with moved markers and the placement.
    ``solver``: "opensim" (OpenSim's own static-pose solve, its answer) or "exact" (the minimum of its cost)."""
    pl = setup.placer
    tr = _check_range(table, pl.time_range_s, "MarkerPlacer", setup.path)
    t = np.asarray(table.time_s, float)
    t0, t1 = max(tr[0], t[0]), min(tr[1], t[-1])   # OpenSim narrows the range to the data
    if (t0, t1) != tuple(tr):
        warn(f"MarkerPlacer: <time_range> {tr[0]:g}-{tr[1]:g} s narrowed to the data's {t0:g}-{t1:g} s (as OpenSim)")
    names = list(table.names)
    X = np.asarray(table.positions_m, float)
    # IK target: TimeSeriesTable::averageRow (the rows with t0 <= t <= t1)
    rows = (t >= t0) & (t <= t1)
    if not rows.any():
        warn(f"MarkerPlacer: no frame lies in {t0:g}-{t1:g} s; the static pose is solved on the frame at "
             f"{t[_frame_range(t, t0, t1)[0]]:g} s (OpenSim's average of no rows would be NaN)")
    with warnings.catch_warnings():   # an all-NaN marker stays NaN (named below), without numpy's warning
        warnings.simplefilter("ignore", RuntimeWarning)
        ik_target = np.nanmean(X[rows], axis=0) if rows.any() else X[_frame_range(t, t0, t1)[0]]
    # relocation target and movement check: MarkerData::averageFrames
    pose = average_markers(table, t0, t1)
    a, b = _frame_range(t, t0, t1)
    # max_marker_movement is in the marker file's units (OpenSim compares it before converting to metres)
    from imukin.io.markers import unit_scale
    units, per_m = unit_scale(getattr(table, "units", "m") or "m")
    limit_m = pl.max_marker_movement / per_m
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        span = np.nanmax(X[a:b + 1], axis=0) - np.nanmin(X[a:b + 1], axis=0)
    for k, n in enumerate(names):
        if np.isnan(pose[k]).any():
            warn(f"MarkerPlacer: marker {n} is missing in every frame of {t0:g}-{t1:g} s; not used or moved")
        elif limit_m > 0 and np.nanmax(span[k]) > limit_m:
            warn(f"MarkerPlacer: marker {n} moves {np.nanmax(span[k]) * per_m:.4g} {units} in {t0:g}-{t1:g} s "
                 f"(max_marker_movement {pl.max_marker_movement:g} {units})")
    # OpenSim deletes the model's markers the static trial does not have
    dropped = [m.name for m in model.markers if m.name not in names]
    if dropped:
        warn(f"MarkerPlacer: {len(dropped)} model markers not in the static trial removed (as OpenSim): "
             + ", ".join(dropped))
    model = model.with_markers([m for m in model.markers if m.name in names])
    weights: dict[str, float] = {}
    ctasks: dict[str, tuple[float, float]] = {}
    for task in pl.tasks:
        if not task.apply:
            continue
        if task.kind == "marker":
            if task.name not in model.marker_names or task.name not in names:
                near = closest(task.name, model.marker_names)
                if near and task.name not in model.marker_names:
                    raise ConfigError(f"IKTaskSet: marker '{task.name}' is not in the model's marker set",
                                      path=setup.path, line=task.line, hint=f"closest: {near}")
                warn(f"IKTaskSet: marker '{task.name}' is not in both the model and the static trial; not used")
                continue
            weights[task.name] = task.weight
        else:
            if task.name not in model.coordinate_names:
                near = closest(task.name, model.coordinate_names)
                raise ConfigError(f"IKTaskSet: coordinate '{task.name}' is not in the model", path=setup.path,
                                  line=task.line, hint=f"closest: {near}" if near else None)
            k = model.coord_index(task.name)
            if task.value_type == "from_file":
                v = _coordinate_from_file(model, setup, task, t0)
            else:
                v = model.coordinates[k].default if task.value_type == "default_value" else task.value
            ctasks[task.name] = (task.weight, v)
    if not any(pl_t.kind == "marker" and pl_t.apply for pl_t in pl.tasks):
        weights = {n: 1.0 for n in names if n in model.marker_names}
    q, solver_text = _static_pose(model, weights, ctasks, t0, ik_target, names, solver)
    # IK errors over the weighted markers
    used = [n for n in weights if np.isfinite(ik_target[names.index(n)]).all()]
    p = model.marker_positions(q[None, :], used)[0]
    err = np.linalg.norm(p - ik_target[[names.index(n) for n in used]], axis=1)
    worst = int(np.argmax(err)) if len(err) else 0
    placed, moved = relocate_markers(model, q, pose, names)
    return placed, PlacementResult(
        t0, q, model.coordinate_names, moved, float(np.sqrt(np.mean(err ** 2))) if len(err) else 0.0,
        float(err.max()) if len(err) else 0.0, used[worst] if used else "", solver_text)


def _coordinate_from_file(model: Model, setup: ScaleSetup, task, t0: float) -> float:
    """A ``from_file`` coordinate task's value at t0 [rad or m]: MarkerPlacer's ``coordinate_file`` (.mot,
    rotational coordinates converted from degrees when ``inDegrees=yes``), spline-interpolated as OpenSim's
    GCVSplineSet (degree 5, no smoothing)."""
    path = setup.placer.coordinate_file
    if path is None:
        raise ConfigError(f"IKTaskSet: coordinate '{task.name}' takes its value from_file, but <coordinate_file> "
                          "is not set", path=setup.path, line=task.line)
    from imukin.io import read_mot
    if not Path(path).is_file():
        raise InputError("coordinate file not found", path=path)
    tab = read_mot(path)
    labels = {lab.split("/")[-2] if lab.endswith("/value") else lab: i for i, lab in enumerate(tab.labels)}
    if task.name not in labels:
        near = closest(task.name, list(labels))
        raise InputError(f"IKTaskSet: coordinate '{task.name}' (from_file) is not a column of the coordinate file",
                         path=path, hint=f"closest: {near}" if near else None)
    v = np.asarray(tab.values[:, labels[task.name]], float)
    c = model.coordinates[model.coord_index(task.name)]
    if tab.in_degrees and c.opensim_motion_type == "rotational":
        v = np.deg2rad(v)
    t = np.asarray(tab.time_s, float)
    if not (t[0] - 1e-9 <= t0 <= t[-1] + 1e-9):
        raise InputError(f"the coordinate file covers {t[0]:g}-{t[-1]:g} s, not the static pose's {t0:g} s", path=path)
    if t.size < 2:
        return float(v[0])
    from scipy.interpolate import make_interp_spline
    k = min(5, t.size - 1)
    return float(make_interp_spline(t, v, k=k - 1 if k % 2 == 0 else k)(t0))   # odd degree, interpolating


def relocate_markers(model: Model, q: np.ndarray, pose_m: np.ndarray, names: list[str]) -> tuple[Model, dict[str, float]]:
    """``MarkerPlacer::moveModelMarkersToPose``: every non-fixed model marker with a finite position in
    ``pose_m`` (M, 3) [m, ground] (columns ``names``) moved there, expressed in its frame at pose ``q`` (n,).
    Returns the model with the moved markers and {marker: distance moved [m]}."""
    frames = sorted({m.frame for m in model.markers})
    R, P = model.forward_kinematics(np.asarray(q, float)[None, :], frames)
    col = {f: i for i, f in enumerate(frames)}
    new, moved = [], {}
    for m in model.markers:
        k = names.index(m.name) if m.name in names else -1
        if m.fixed or k < 0 or np.isnan(pose_m[k]).any():
            new.append(m)
            continue
        j = col[m.frame]
        loc = R[0, j].T @ (pose_m[k] - P[0, j])
        moved[m.name] = float(np.linalg.norm(loc - m.location_m))
        new.append(Marker(m.name, m.frame, loc, m.fixed))
    return model.with_markers(new), moved


def _motion_text(model: Model, root: ET.Element, q: np.ndarray, time_s: float) -> str:
    """MarkerPlacer's ``output_motion_file``: the static pose's states (coordinate values [rad, m] and speeds,
    then muscle activation and fibre length) in OpenSim's Storage layout."""
    mel = root.find("Model")
    labels, values = [], []
    for i, c in enumerate(model.coordinates):
        labels += [f"/jointset/{c.joint}/{c.name}/value", f"/jointset/{c.joint}/{c.name}/speed"]
        values += [float(q[i]), 0.0]
    fs = mel.find("ForceSet/objects")
    for f in (fs if fs is not None else []):
        if isinstance(f.tag, str) and f.find("optimal_fiber_length") is not None and f.tag != "RigidTendonMuscle":
            labels += [f"/forceset/{f.get('name')}/activation", f"/forceset/{f.get('name')}/fiber_length"]
            values += [float(f.findtext("default_activation") or 0.05), float(f.findtext("default_fiber_length") or 0.1)]
    head = f"static pose\nversion=1\nnRows=1\nnColumns={len(labels) + 1}\ninDegrees=no\nendheader\n"
    return head + "\t".join(["time"] + labels) + "\n" + "\t".join(f"{v:16.8f}" for v in [time_s] + values) + "\n"


def _marker_set_text(markers: list[Marker]) -> str:
    root = ET.Element("OpenSimDocument", Version="40600")
    _fill_marker_set(ET.SubElement(root, "MarkerSet", name="markerset"), markers)
    ET.indent(root, space="\t")
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# ------------------------------------------------------------------------------------------------ the tool
def run_scale_setup(setup_path: str | os.PathLike, output: str | os.PathLike | None = None, overwrite: bool = False,
                    *, write: bool = True, progress=None, solver: str = "opensim",
                    results_dir: str | os.PathLike | None = None) -> ScaleRunResult:
    """Run an OpenSim Scale setup file (see the module docstring). ``output`` replaces the final model file
    (the MarkerPlacer's ``output_model_file`` when it runs, else the ModelScaler's). Every output is checked
    before anything is written and all are written together, or none. ``setup_path`` may be a
    :class:`ScaleSetup` already read (e.g. with its marker files or outputs replaced). ``progress``: a
    reporter with a ``phase(text)`` method (the CLI's), told each step (load, scale, place markers, write).
    ``solver``: MarkerPlacer's static pose by OpenSim's own solve, stopping where OpenSim stops ("opensim", the
    default: OpenSim's scaled model), or at the minimum of its cost ("exact"). ``results_dir``: every output
    the setup names is written there under its own file name (``output`` still names the final model)."""
    if solver not in PLACER_SOLVERS:
        raise ConfigError(f"MarkerPlacer solver must be one of {', '.join(PLACER_SOLVERS)}, not {solver!r}")

    def phase(text: str) -> None:
        if hasattr(progress, "phase"):
            progress.phase(text)

    phase(f"reading {Path(setup_path).name if not isinstance(setup_path, ScaleSetup) else setup_path.path.name}")
    setup = setup_path if isinstance(setup_path, ScaleSetup) else read_scale_setup(setup_path)
    notes: list[str] = []

    def warn(msg: str) -> None:
        notes.append(msg)
        warnings.warn(msg, stacklevel=3)

    if setup.model_file is None:
        raise ConfigError("GenericModelMaker: <model_file> is not set", path=setup.path)
    phase(f"loading {Path(setup.model_file).name}")
    model = load_osim(setup.model_file)
    if setup.marker_set_file is not None:
        model = load_marker_set(setup.marker_set_file, model)
    name = setup.name or model.name
    sc, pl = setup.scaler, setup.placer
    run_scaler = sc is not None and sc.apply
    run_placer = pl is not None and pl.apply
    # the outputs, all known before any work is written
    outs: dict[str, Path] = {}
    if run_scaler:
        if sc.output_model_file:
            outs["scaled_model"] = sc.output_model_file
        if sc.output_scale_file:
            outs["scale_set"] = sc.output_scale_file
    if run_placer:
        for k, p in (("placed_model", pl.output_model_file), ("motion", pl.output_motion_file),
                     ("marker_set", pl.output_marker_file)):
            if p:
                outs[k] = p
    if results_dir is not None:
        outs = {k: Path(results_dir) / Path(p).name for k, p in outs.items()}
    if output is not None:
        outs["placed_model" if run_placer else "scaled_model"] = Path(output)
    if write:
        check_outputs(list(outs.values()), overwrite=overwrite,
                      hint="the setup names these outputs: write them elsewhere with --results-dir DIR (and -o for "
                           "the model), or pass --overwrite")
        if not outs:
            warn("the setup names no output file (every output is Unassigned): nothing is written; pass -o for the "
                 "model")

    tables: dict[Path, object] = {}

    def table_of(p: Path | None, what: str):
        if p is None:
            raise ConfigError(f"{what}: <marker_file> is not set", path=setup.path)
        if p not in tables:
            phase(f"reading {Path(p).name}")
            tables[p] = _read_markers(p)
        return tables[p]

    scales = {b: np.ones(3) for b in ["ground"] + list(model.bodies)}
    results: list[MeasurementResult] = []
    tree = model_with_markers_tree(model.tree, model.markers)
    tree.find("Model").set("name", name)
    if run_scaler:
        need = "measurements" in sc.scaling_order and any(m.apply for m in sc.measurements)
        table = table_of(sc.marker_file, "ModelScaler") if need else None
        phase("scaling (ModelScaler)")
        scales, results = compute_scales(model, setup, table, warn)
        tree = scale_model_tree(tree, scales, preserve_mass_distribution=sc.preserve_mass_distribution,
                                subject_mass_kg=setup.mass_kg, name=name, source=setup.model_file)
    scaled_tree = tree
    placement = None
    placed_tree = None
    scaled_model = model_from_tree(scaled_tree, setup.model_file)
    placed_markers = None
    if run_placer:
        static = table_of(pl.marker_file, "MarkerPlacer")
        phase("placing markers (MarkerPlacer: static-pose IK)")
        placed, placement = place_markers(scaled_model, setup, static, warn, solver)
        placed_markers = placed.markers
        placed_tree = model_with_markers_tree(scaled_tree, placed.markers)
    result = ScaleRunResult(setup, scales, results, placed_tree if placed_tree is not None else scaled_tree,
                            placement, [], notes, ["ground"] + list(model.bodies))
    if not write:
        return result
    phase("writing the scaled model" + (" and placed markers" if run_placer else ""))
    with output_group():
        for key, path in outs.items():
            if key == "scaled_model":
                atomic_write_text(path, osim_text(scaled_tree), overwrite=overwrite)
            elif key == "scale_set":
                write_scale_set(path, scale_set_entries(scaled_tree, scales), overwrite=overwrite)
            elif key == "placed_model":
                atomic_write_text(path, osim_text(placed_tree), overwrite=overwrite)
            elif key == "motion":
                atomic_write_text(path, _motion_text(scaled_model, scaled_tree, placement.q, placement.time_s),
                                  overwrite=overwrite)
            elif key == "marker_set":
                atomic_write_text(path, _marker_set_text(placed_markers), overwrite=overwrite)
            result.written.append(Path(path))
    return result
