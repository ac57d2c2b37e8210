"""The elements OpenSim accepts in the setup files imukin reads, and a check that refuses any other.

OpenSim ignores an unknown element with a warning in its log, so a misspelt ``<base_imu_lable>`` silently
means "no heading correction". imukin refuses it, naming the element, file, line and the closest valid name.
The property names are OpenSim 4.6's own (``getPropertyByIndex(i).getName()`` of each class; the test
``tests/io/test_opensim_xml.py`` compares them with the installed ``opensim`` package), so every setup
file OpenSim writes still loads.
"""

from __future__ import annotations

import difflib
import re
import xml.etree.ElementTree as ET

from imukin.errors import ConfigError

__all__ = ["OPENSIM_PROPERTIES", "SCHEMAS", "check_elements", "element_lines", "closest", "find_property"]

# OpenSim 4.6 property names per class, in OpenSim's order.
OPENSIM_PROPERTIES: dict[str, tuple[str, ...]] = {
    "IMUPlacer": ("model_file", "base_imu_label", "base_heading_axis", "sensor_to_opensim_rotations",
                  "orientation_file_for_calibration", "output_model_file"),
    "IMUInverseKinematicsTool": ("results_directory", "model_file", "constraint_weight", "accuracy", "time_range",
                                 "output_motion_file", "report_errors", "sensor_to_opensim_rotations",
                                 "orientations_file", "orientation_weights"),
    "XsensDataReaderSettings": ("data_folder", "trial_prefix", "trial_extension", "sampling_rate",
                                "ExperimentalSensors"),
    "APDMDataReaderSettings": ("ExperimentalSensors",),
    "ExperimentalSensor": ("name_in_model",),
    "OrientationWeight": ("weight",),
    "OrientationWeightSet": ("objects", "groups"),
    "InverseKinematicsTool": ("results_directory", "model_file", "constraint_weight", "accuracy", "time_range",
                              "output_motion_file", "report_errors", "IKTaskSet", "marker_file", "coordinate_file",
                              "report_marker_locations"),
    "IKTaskSet": ("objects", "groups"),
    "IKMarkerTask": ("apply", "weight"),
    "IKCoordinateTask": ("apply", "weight", "value_type", "value"),
}

# Object-valued properties: OpenSim writes them as <Class name="property"> (printToXML), and imukin also reads
# the bare <property> form.
OBJECT_PROPERTIES: dict[str, str] = {"orientation_weights": "OrientationWeightSet"}

_ANY = None  # contents not checked (e.g. a Set's <groups>, which OpenSim fills with ObjectGroup elements)


def _obj(cls: str, **children) -> dict:
    """Schema of an OpenSim object: its properties; ``children`` give the schema of list/object properties."""
    return {p: children.get(p, {}) for p in OPENSIM_PROPERTIES[cls]}


_SENSORS = {"ExperimentalSensor": _obj("ExperimentalSensor")}
_WEIGHT_SET = {"objects": {"OrientationWeight": _obj("OrientationWeight")}, "groups": _ANY}
_IK_TASKS = {"objects": {"IKMarkerTask": _obj("IKMarkerTask"), "IKCoordinateTask": _obj("IKCoordinateTask")},
             "groups": _ANY}
SCHEMAS: dict[str, dict] = {
    "InverseKinematicsTool": _obj("InverseKinematicsTool", IKTaskSet=_IK_TASKS),
    "IKTaskSet": _IK_TASKS,
    "IMUPlacer": _obj("IMUPlacer"),
    "IMUInverseKinematicsTool": _obj(
        "IMUInverseKinematicsTool",
        orientation_weights=_WEIGHT_SET | {"OrientationWeightSet": _WEIGHT_SET}),  # the legacy nested form too
    "XsensDataReaderSettings": _obj("XsensDataReaderSettings", ExperimentalSensors=_SENSORS),
    "APDMDataReaderSettings": _obj("APDMDataReaderSettings", ExperimentalSensors=_SENSORS),
}


def _key(c: ET.Element) -> str:
    """The property an element sets: its tag, or for <Class name="prop"> the property name."""
    nm = c.get("name")
    if nm in OBJECT_PROPERTIES and OBJECT_PROPERTIES[nm] == c.tag:
        return nm
    return c.tag


def find_property(el: ET.Element, name: str) -> ET.Element | None:
    """The element of property ``name`` of ``el``: ``<name>`` or OpenSim's ``<Class name="name">``."""
    for c in el:
        if isinstance(c.tag, str) and _key(c) == name:
            return c
    return None


def closest(name: str, valid) -> str | None:
    """The valid name nearest to ``name`` (difflib), or None when nothing is close."""
    m = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    if not m:
        m = difflib.get_close_matches(name.lower(), [v.lower() for v in valid], n=1, cutoff=0.6)
        if m:
            m = [next(v for v in valid if v.lower() == m[0])]
    return m[0] if m else None


_SKIP = re.compile(r"<!--.*?-->|<!\[CDATA\[.*?\]\]>|<\?.*?\?>|<![^>]*>", re.S)
_START = re.compile(r"<([A-Za-z_][^\s/>]*)")


def element_lines(text: str) -> list[tuple[str, int]]:
    """(tag, 1-based line) of every start tag of an XML text, in document order (comments etc. skipped)."""
    clean = _SKIP.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    out, line, pos = [], 1, 0
    for m in _START.finditer(clean):
        line += clean.count("\n", pos, m.start())
        pos = m.start()
        out.append((m.group(1), line))
    return out


def _line_map(el: ET.Element, text: str | None) -> dict[int, int]:
    """id(element) -> line for the subtree of ``el`` (its first start tag in the text, then document order)."""
    if not text:
        return {}
    tags = element_lines(text)
    sub = list(el.iter())
    for k, (tag, _) in enumerate(tags):
        if tag == el.tag and all(k + i < len(tags) and tags[k + i][0] == e.tag for i, e in enumerate(sub)):
            return {id(e): tags[k + i][1] for i, e in enumerate(sub)}
    return {}


def check_elements(el: ET.Element, path, text: str | None = None, schema: dict | None = None) -> dict[int, int]:
    """Refuse any element under ``el`` that OpenSim's class ``el.tag`` has no property for.

    ``text``: the file's text, for line numbers. Returns id(element) -> line (for other messages)."""
    lines = _line_map(el, text)
    schema = SCHEMAS[el.tag] if schema is None else schema

    def walk(node, sch, where):
        for c in node:
            if not isinstance(c.tag, str):  # comments, processing instructions
                continue
            key = _key(c)
            if key not in sch:
                near = closest(c.tag, sch)
                hint = (f"did you mean <{near}>?" if near else "") + f" valid elements: {', '.join(sch)}"
                raise ConfigError(f"unknown element <{c.tag}> in <{where}>, which OpenSim would ignore",
                                  path=path, line=lines.get(id(c)), hint=hint.strip())
            if sch[key] is not _ANY and sch[key]:
                walk(c, sch[key], c.tag)
            elif sch[key] == {} and len([g for g in c if isinstance(g.tag, str)]):
                g = next(g for g in c if isinstance(g.tag, str))
                raise ConfigError(f"<{c.tag}> holds an element <{g.tag}>, but it takes a value", path=path,
                                  line=lines.get(id(g)))

    walk(el, schema, el.tag)
    return lines
