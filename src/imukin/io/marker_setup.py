"""OpenSim's InverseKinematicsTool setup file (marker IK), read as OpenSim 4.6 reads it.

Relative paths resolve against the folder of the setup file (OpenSim changes to that folder to run the
tool): model_file, marker_file, coordinate_file, output_motion_file and results_directory. Unknown
elements are errors naming the closest valid one (OpenSim would ignore them).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from imukin.errors import ConfigError
from imukin.io.opensim_xml import SCHEMAS, check_elements, closest, find_property
from imukin.io.safexml import parse_xml
from imukin.io.setup import _checked, _rel, _root, _text

__all__ = ["MarkerTaskSpec", "CoordinateTaskSpec", "MarkerIKSetup", "read_marker_ik_setup", "read_ik_task_set"]

VALUE_TYPES = ("default_value", "manual_value", "from_file")


@dataclass(frozen=True)
class MarkerTaskSpec:
    """An IKMarkerTask: track marker ``name`` with ``weight`` when ``apply``."""

    name: str
    apply: bool = True
    weight: float = 1.0
    line: int | None = None


@dataclass(frozen=True)
class CoordinateTaskSpec:
    """An IKCoordinateTask: value_type default_value / manual_value (``value`` in the coordinate's internal
    unit, rad or m, as OpenSim uses it) / from_file (the setup's coordinate_file)."""

    name: str
    apply: bool = True
    weight: float = 1.0
    value_type: str = "default_value"
    value: float = 0.0
    line: int | None = None


@dataclass
class MarkerIKSetup:
    """An InverseKinematicsTool setup. ``name`` is the tool's name (OpenSim's trial name: the error and
    marker-location files are ``<name>_ik_marker_errors.sto`` / ``<name>_ik_model_marker_locations.sto``)."""

    path: Path
    name: str
    model_file: Path | None
    marker_file: Path | None
    coordinate_file: Path | None
    output_motion_file: Path | None
    results_directory: Path
    time_range: tuple[float, float] = (-math.inf, math.inf)
    constraint_weight: float = math.inf
    accuracy: float = 1e-5
    report_errors: bool = True
    report_marker_locations: bool = False
    marker_tasks: list[MarkerTaskSpec] = field(default_factory=list)
    coordinate_tasks: list[CoordinateTaskSpec] = field(default_factory=list)

    @property
    def marker_weights(self) -> dict[str, float]:
        """{marker: weight} of the applied marker tasks (OpenSim tracks only these)."""
        return {t.name: t.weight for t in self.marker_tasks if t.apply}

    @property
    def errors_file(self) -> Path:
        return self.results_directory / f"{self.name}_ik_marker_errors.sto"

    @property
    def locations_file(self) -> Path:
        return self.results_directory / f"{self.name}_ik_model_marker_locations.sto"


def _number(el, name, path, lines, default):
    t = _text(el, name)
    if not t:
        return default
    try:
        v = float(t.replace("Infinity", "inf").replace("infinity", "inf"))
    except ValueError:
        raise ConfigError(f"<{name}> must be a number, got {t!r}", path=path, line=lines.get(id(el.find(name)))) \
            from None
    if math.isnan(v):
        raise ConfigError(f"<{name}> must be a number, got {t!r}", path=path, line=lines.get(id(el.find(name))))
    return v


def _bool(el, name, path, lines, default: bool) -> bool:
    t = _text(el, name).lower()
    if not t:
        return default
    if t not in ("true", "false"):
        raise ConfigError(f"<{name}> must be true or false, got {t!r}", path=path, line=lines.get(id(el.find(name))))
    return t == "true"


def _tasks(ts, path, lines) -> tuple[list[MarkerTaskSpec], list[CoordinateTaskSpec]]:
    """The tasks of an <IKTaskSet> element (None: none)."""
    markers: list[MarkerTaskSpec] = []
    coords: list[CoordinateTaskSpec] = []
    if ts is None:
        return markers, coords
    objs = ts.find("objects")
    seen: dict[str, int | None] = {}
    for t in (objs if objs is not None else []):
        if not isinstance(t.tag, str):
            continue
        tname = t.get("name") or ""
        line = lines.get(id(t))
        if not tname:
            raise ConfigError(f"<{t.tag}> without a name", path=path, line=line)
        if tname in seen:
            raise ConfigError(f"task '{tname}' appears twice in the IKTaskSet (first at line {seen[tname]})",
                              path=path, line=line)
        seen[tname] = line
        apply = _bool(t, "apply", path, lines, True)
        w = _number(t, "weight", path, lines, 1.0)
        if not (math.isfinite(w) and w >= 0):
            raise ConfigError(f"task '{tname}': <weight> must be a finite number >= 0, got {w}", path=path, line=line)
        if t.tag == "IKMarkerTask":
            markers.append(MarkerTaskSpec(tname, apply, w, line))
        else:  # IKCoordinateTask (check_elements admits nothing else)
            vt = _text(t, "value_type") or "default_value"
            if vt not in VALUE_TYPES:
                near = closest(vt, VALUE_TYPES)
                raise ConfigError(f"task '{tname}': <value_type> {vt!r} is not one of {', '.join(VALUE_TYPES)}",
                                  path=path, line=lines.get(id(t.find("value_type")), line),
                                  hint=f"did you mean {near}?" if near else None)
            v = _number(t, "value", path, lines, 0.0)
            coords.append(CoordinateTaskSpec(tname, apply, w, vt, v, line))
    return markers, coords


def read_ik_task_set(path: str | os.PathLike) -> tuple[list[MarkerTaskSpec], list[CoordinateTaskSpec]]:
    """The marker and coordinate tasks of an IKTaskSet file (OpenSim's ``*_IK_Tasks.xml``), or of the IKTaskSet
    of an InverseKinematicsTool setup."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("task set file not found", path=path)
    doc = parse_xml(path, error=ConfigError)
    el = doc if doc.tag in ("IKTaskSet", "InverseKinematicsTool") else doc.find("IKTaskSet")
    if el is None:
        el = doc.find("InverseKinematicsTool")
    if el is None:
        raise ConfigError(f"no <IKTaskSet> or <InverseKinematicsTool> element (found: "
                          f"{', '.join(c.tag for c in doc) or 'nothing'})", path=path)
    if el.tag == "InverseKinematicsTool":
        lines = _checked(el, path)
        return _tasks(find_property(el, "IKTaskSet"), path, lines)
    text = path.read_text(errors="replace")
    lines = check_elements(el, path, text, schema=SCHEMAS["IKTaskSet"])
    return _tasks(el, path, lines)


def read_marker_ik_setup(path: str | os.PathLike) -> MarkerIKSetup:
    """Read an OpenSim InverseKinematicsTool setup (.xml). Raises ConfigError naming file:line on a
    misspelt element, a bad number, an unknown value_type or a duplicate task."""
    path = Path(path)
    el = _root(path, "InverseKinematicsTool")
    lines = _checked(el, path)
    name = el.get("name") or path.stem
    tr = _text(el, "time_range")
    t0, t1 = -math.inf, math.inf
    if tr:
        try:
            t0, t1 = (float(x) for x in tr.split())
        except ValueError:
            raise ConfigError(f"<time_range> must be two numbers, got {tr!r}", path=path,
                              line=lines.get(id(el.find("time_range")))) from None
        if math.isnan(t0) or math.isnan(t1):
            raise ConfigError(f"<time_range> must be two numbers, got {tr!r}", path=path)
        if t1 < t0:
            raise ConfigError(f"<time_range> end {t1} is before start {t0}", path=path,
                              line=lines.get(id(el.find("time_range"))))
    cw = _number(el, "constraint_weight", path, lines, math.inf)
    if not cw > 0:
        raise ConfigError(f"<constraint_weight> must be > 0 (Infinity: constraints strictly enforced), got {cw}",
                          path=path, line=lines.get(id(el.find("constraint_weight"))))
    acc = _number(el, "accuracy", path, lines, 1e-5)
    if not (acc > 0 and math.isfinite(acc)):
        raise ConfigError(f"<accuracy> must be a finite number > 0, got {acc}", path=path)
    markers, coords = _tasks(find_property(el, "IKTaskSet"), path, lines)
    res = _text(el, "results_directory") or "."
    return MarkerIKSetup(path, name, _rel(path, _text(el, "model_file")), _rel(path, _text(el, "marker_file")),
                         _rel(path, _text(el, "coordinate_file")), _rel(path, _text(el, "output_motion_file")),
                         _rel(path, res), (t0, t1), cw, acc, _bool(el, "report_errors", path, lines, True),
                         _bool(el, "report_marker_locations", path, lines, False), markers, coords)
