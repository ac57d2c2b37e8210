"""OpenSim's ScaleTool setup file (``subject01_Setup_Scale.xml``) -> a typed :class:`ScaleSetup`.

The sections are OpenSim 4.6's: GenericModelMaker (model and marker set), ModelScaler (measurements,
manual scales, ``scaling_order``, marker file and time range, mass distribution, outputs) and
MarkerPlacer (IKTaskSet, static trial, time range, ``max_marker_movement``, outputs). As in OpenSim,
relative paths resolve against the folder of the setup file, ``Unassigned`` or an empty value means
"not set", and a section that is absent is not run. Unlike OpenSim, an element it would ignore (a
misspelt tag) is an error naming the element, the line and the closest valid name.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from imukin.errors import ConfigError
from imukin.io.opensim_xml import check_elements, find_property
from imukin.io.safexml import parse_xml

__all__ = ["ScaleSetup", "ModelScalerSetup", "MarkerPlacerSetup", "Measurement", "ManualScale", "IKTask",
           "read_scale_setup", "SCALE_TOOL_SCHEMA"]


def _set(**objects) -> dict:
    """Schema of an OpenSim Set: ``<objects>`` holding the given classes, ``<groups>`` unchecked."""
    return {"objects": objects, "groups": None}


_IK_TASKS = _set(IKMarkerTask={"apply": {}, "weight": {}},
                 IKCoordinateTask={"apply": {}, "weight": {}, "value_type": {}, "value": {}})
_MEASUREMENTS = _set(Measurement={"apply": {}, "MarkerPairSet": _set(MarkerPair={"markers": {}}),
                                  "BodyScaleSet": _set(BodyScale={"axes": {}})})
_SCALES = _set(Scale={"scales": {}, "segment": {}, "apply": {}})

#: OpenSim 4.6's properties of ScaleTool and its parts (``getPropertyByIndex(i).getName()``; the test
#: compares them with the installed ``opensim`` package).
SCALE_TOOL_SCHEMA: dict = {
    "mass": {}, "height": {}, "age": {}, "notes": {},
    "GenericModelMaker": {"model_file": {}, "marker_set_file": {}},
    "ModelScaler": {"apply": {}, "scaling_order": {}, "MeasurementSet": _MEASUREMENTS, "ScaleSet": _SCALES,
                    "marker_file": {}, "time_range": {}, "preserve_mass_distribution": {},
                    "output_model_file": {}, "output_scale_file": {}},
    "MarkerPlacer": {"apply": {}, "IKTaskSet": _IK_TASKS, "marker_file": {}, "coordinate_file": {},
                     "time_range": {}, "output_motion_file": {}, "output_model_file": {},
                     "output_marker_file": {}, "max_marker_movement": {}},
}


@dataclass
class Measurement:
    """One ``<Measurement>``: marker pairs whose distance ratio scales ``bodies`` {body: axes ('X', 'Y', 'Z')}.

    line: the ``<Measurement>``'s; pair_lines: each pair's ``<markers>`` line; body_lines: {body: its
    ``<BodyScale>`` line}, so an error points at the element that is wrong."""
    name: str
    apply: bool
    pairs: list[tuple[str, str]]
    bodies: dict[str, tuple[str, ...]]
    line: int | None = None
    pair_lines: list[int | None] = field(default_factory=list)
    body_lines: dict[str, int | None] = field(default_factory=dict)

    def pair_line(self, k: int) -> int | None:
        """Line of pair ``k`` (the measurement's when unknown)."""
        return self.pair_lines[k] if k < len(self.pair_lines) and self.pair_lines[k] else self.line

    def body_line(self, body: str) -> int | None:
        """Line of ``body``'s ``<BodyScale>`` (the measurement's when unknown)."""
        return self.body_lines.get(body) or self.line


@dataclass
class ManualScale:
    """One ``<Scale>`` of the ScaleSet: factors (3,) for ``segment``."""
    segment: str
    scales: tuple[float, float, float]
    apply: bool
    line: int | None = None


@dataclass
class IKTask:
    """An ``<IKMarkerTask>`` (kind "marker") or ``<IKCoordinateTask>`` (kind "coordinate")."""
    name: str
    kind: str
    apply: bool
    weight: float
    value_type: str = "default_value"   # coordinate tasks: default_value, manual_value, from_file
    value: float = 0.0                  # manual_value [rad or m, as OpenSim reads it]
    line: int | None = None


@dataclass
class ModelScalerSetup:
    apply: bool
    scaling_order: tuple[str, ...]
    measurements: list[Measurement]
    manual_scales: list[ManualScale]
    marker_file: Path | None
    time_range_s: tuple[float, float] | None
    preserve_mass_distribution: bool
    output_model_file: Path | None
    output_scale_file: Path | None


@dataclass
class MarkerPlacerSetup:
    apply: bool
    tasks: list[IKTask]
    marker_file: Path | None
    coordinate_file: Path | None
    time_range_s: tuple[float, float] | None
    output_motion_file: Path | None
    output_model_file: Path | None
    output_marker_file: Path | None
    max_marker_movement: float   # in the marker file's units, as OpenSim compares it; negative: no limit


@dataclass
class ScaleSetup:
    """A ScaleTool setup. ``mass_kg`` <= 0 means "keep the model's mass" (OpenSim's -1 default);
    ``height_mm`` and ``age`` are informational, as in OpenSim."""
    path: Path
    name: str
    mass_kg: float
    height_mm: float
    age: float
    notes: str
    model_file: Path | None
    marker_set_file: Path | None
    scaler: ModelScalerSetup | None
    placer: MarkerPlacerSetup | None
    lines: dict[int, int] = field(default_factory=dict, repr=False)   # id(element) -> line


class _Reader:
    #: the schema of each set that may live in another file
    schemas = {"MeasurementSet": _MEASUREMENTS, "ScaleSet": _SCALES, "IKTaskSet": _IK_TASKS,
               "MarkerPairSet": _MEASUREMENTS["objects"]["Measurement"]["MarkerPairSet"],
               "BodyScaleSet": _MEASUREMENTS["objects"]["Measurement"]["BodyScaleSet"]}

    def __init__(self, path: Path, lines: dict[int, int]):
        self.path, self.lines = path, lines

    def err(self, msg: str, el=None, hint=None) -> ConfigError:
        return ConfigError(msg, path=self.path, line=self.lines.get(id(el)) if el is not None else None, hint=hint)

    def text(self, el, name) -> str:
        c = find_property(el, name)
        return "" if c is None or c.text is None else c.text.strip()

    def num(self, el, name, default: float) -> float:
        t = self.text(el, name)
        if not t:
            return default
        try:
            v = float(t)
        except ValueError:
            raise self.err(f"<{name}> must be a number, got {t!r}", find_property(el, name)) from None
        if math.isnan(v):
            raise self.err(f"<{name}> is NaN", find_property(el, name))
        return v

    def flag(self, el, name, default: bool) -> bool:
        t = self.text(el, name).lower()
        if not t:
            return default
        if t not in ("true", "false"):
            raise self.err(f"<{name}> must be true or false, got {t!r}", find_property(el, name))
        return t == "true"

    def file(self, el, name) -> Path | None:
        t = self.text(el, name)
        if not t or t.lower() == "unassigned":
            return None
        p = Path(t)
        return p if p.is_absolute() else self.path.parent / p

    def time_range(self, el) -> tuple[float, float] | None:
        t = self.text(el, "time_range")
        if not t:
            return None
        c = find_property(el, "time_range")
        try:
            v = [float(x) for x in t.split()]
        except ValueError:
            raise self.err(f"<time_range> must be two numbers [s], got {t!r}", c) from None
        if len(v) != 2 or any(math.isnan(x) for x in v):
            raise self.err(f"<time_range> must be two numbers [s], got {t!r}", c)
        if v[1] < v[0]:
            raise self.err(f"<time_range> end {v[1]} is before its start {v[0]}", c)
        return (v[0], v[1])

    def objects(self, el, set_name) -> list[ET.Element]:
        s = find_property(el, set_name)
        if s is None:
            return []
        if s.get("file") and s.get("file").lower() != "unassigned":
            s = self.external(s, set_name)
        objs = s.find("objects")
        return [] if objs is None else [c for c in objs if isinstance(c.tag, str)]

    def external(self, el, set_name) -> ET.Element:
        """``<MeasurementSet file="x.xml"/>``: the set read from that file (relative to the setup's folder, as
        OpenSim), checked against the same schema."""
        p = Path(el.get("file"))
        p = p if p.is_absolute() else self.path.parent / p
        if not p.is_file():
            raise self.err(f"<{set_name} file={el.get('file')!r}>: file not found", el)
        doc = parse_xml(p, error=ConfigError)
        found = doc if doc.tag == el.tag else doc.find(f".//{el.tag}")
        if found is None:
            raise ConfigError(f"no <{el.tag}> element for <{set_name}>", path=p)
        try:
            text = p.read_text(errors="replace")
        except OSError:
            text = None
        self.lines.update(check_elements(found, p, text, schema=self.schemas[el.tag]))
        return found

    # ------------------------------------------------------------------ sections
    def measurements(self, ms) -> list[Measurement]:
        out = []
        for m in self.objects(ms, "MeasurementSet"):
            pairs, pair_lines, body_lines = [], [], {}
            for mp in self.objects(m, "MarkerPairSet"):
                names = self.text(mp, "markers").split()
                mk = find_property(mp, "markers")
                at = mk if mk is not None else mp
                if len(names) != 2:
                    raise self.err(f"measurement '{m.get('name')}': <markers> must name two markers, got "
                                   f"{len(names)}", at)
                pairs.append((names[0], names[1]))
                pair_lines.append(self.lines.get(id(at)) or self.lines.get(id(mp)))
            bodies = {}
            for bs in self.objects(m, "BodyScaleSet"):
                body_lines[bs.get("name", "")] = self.lines.get(id(bs))
                axes = tuple(self.text(bs, "axes").upper().split())
                bad = [a for a in axes if a not in ("X", "Y", "Z")]
                if bad or not axes:
                    raise self.err(f"measurement '{m.get('name')}', body '{bs.get('name')}': <axes> must be some "
                                   f"of X Y Z, got {self.text(bs, 'axes')!r}", bs)
                bodies[bs.get("name", "")] = axes
            out.append(Measurement(m.get("name", ""), self.flag(m, "apply", True), pairs, bodies,
                                   self.lines.get(id(m)), pair_lines, body_lines))
        return out

    def scales(self, ms) -> list[ManualScale]:
        out = []
        for s in self.objects(ms, "ScaleSet"):
            t = self.text(s, "scales")
            try:
                v = tuple(float(x) for x in t.split())
            except ValueError:
                v = ()
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise self.err(f"<scales> must be three finite numbers, got {t!r}", s)
            seg = self.text(s, "segment")
            if not seg:
                raise self.err("<Scale> names no <segment>", s)
            out.append(ManualScale(seg, v, self.flag(s, "apply", True), self.lines.get(id(s))))
        return out

    def tasks(self, mp) -> list[IKTask]:
        out = []
        for t in self.objects(mp, "IKTaskSet"):
            w = self.num(t, "weight", 1.0)
            if w < 0:
                raise self.err(f"IK task '{t.get('name')}': weight {w} must be >= 0", t)
            if t.tag == "IKMarkerTask":
                out.append(IKTask(t.get("name", ""), "marker", self.flag(t, "apply", True), w,
                                  line=self.lines.get(id(t))))
            else:
                vt = self.text(t, "value_type") or "default_value"
                if vt not in ("default_value", "manual_value", "from_file"):
                    raise self.err(f"IK task '{t.get('name')}': <value_type> {vt!r} is not default_value, "
                                   "manual_value or from_file", t)
                out.append(IKTask(t.get("name", ""), "coordinate", self.flag(t, "apply", True), w, vt,
                                  self.num(t, "value", 0.0), self.lines.get(id(t))))
        return out

    def scaler(self, el) -> ModelScalerSetup:
        order = tuple(self.text(el, "scaling_order").split()) or ("measurements",)
        for o in order:
            if o not in ("measurements", "manualScale"):
                raise self.err(f"<scaling_order> {o!r} is not 'measurements' or 'manualScale'",
                               find_property(el, "scaling_order"))
        return ModelScalerSetup(self.flag(el, "apply", True), order, self.measurements(el), self.scales(el),
                                self.file(el, "marker_file"), self.time_range(el),
                                self.flag(el, "preserve_mass_distribution", False),
                                self.file(el, "output_model_file"), self.file(el, "output_scale_file"))

    def placer(self, el) -> MarkerPlacerSetup:
        return MarkerPlacerSetup(self.flag(el, "apply", True), self.tasks(el), self.file(el, "marker_file"),
                                 self.file(el, "coordinate_file"), self.time_range(el),
                                 self.file(el, "output_motion_file"), self.file(el, "output_model_file"),
                                 self.file(el, "output_marker_file"), self.num(el, "max_marker_movement", -1.0))


def read_scale_setup(path: str | os.PathLike) -> ScaleSetup:
    """Read an OpenSim ScaleTool setup file (see the module docstring); errors are :class:`ConfigError`
    naming file and line."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("scale setup file not found", path=path)
    doc = parse_xml(path, error=ConfigError)
    el = doc if doc.tag == "ScaleTool" else doc.find("ScaleTool")
    if el is None:
        found = ", ".join(c.tag for c in doc if isinstance(c.tag, str))
        raise ConfigError(f"no <ScaleTool> element (found: {found or 'nothing'})", path=path,
                          hint="pass an OpenSim Scale setup file")
    try:
        text = path.read_text(errors="replace")
    except OSError:
        text = None
    lines = check_elements(el, path, text, schema=SCALE_TOOL_SCHEMA)
    r = _Reader(path, lines)
    gmm = find_property(el, "GenericModelMaker")
    ms = find_property(el, "ModelScaler")
    mp = find_property(el, "MarkerPlacer")
    return ScaleSetup(path, el.get("name", ""), r.num(el, "mass", -1.0), r.num(el, "height", -1.0),
                      r.num(el, "age", -1.0), r.text(el, "notes"),
                      r.file(gmm, "model_file") if gmm is not None else None,
                      r.file(gmm, "marker_set_file") if gmm is not None else None,
                      r.scaler(ms) if ms is not None else None, r.placer(mp) if mp is not None else None, lines)
