"""Write a calibrated model: the source .osim with IMU frames added the way IMUPlacer adds them.

Each sensor becomes ``<PhysicalOffsetFrame name="<body>_imu">`` in its body's
``<components>``, at the body's mass centre, with the calibrated orientation
(body-fixed X-Y-Z angles). An existing frame of that name is replaced. What
imukin needs to process later data consistently (heading, sensor-to-OpenSim
rotation) is recorded twice: in full in an XML comment ``imukin-calibration``,
and as frames on the ground that OpenSim keeps when it re-saves the model (the
GUI or ``printToXML`` drop comments): ``imukin_imu_world`` (the IMU world frame
in ground: the data rotation, heading included), ``imukin_sensor_to_opensim``
(the sensor-to-OpenSim rotation alone) and, for 6D data, one
``imukin_imu_world_<sensor>`` per sensor with its own heading offset.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from imukin.errors import ModelError
from imukin.io.files import atomic_write_text, read_text
from imukin.model.tree import Model
from imukin.io.safexml import parse_xml
from imukin.rotation import body_fixed_xyz, matrix_to_body_fixed_xyz, space_fixed_xyz

__all__ = ["write_calibrated_osim", "read_calibration_record", "write_osim_with_frames"]

_RECORD = "imukin-calibration"
WORLD_FRAME = "imukin_imu_world"
S2O_FRAME = "imukin_sensor_to_opensim"


def _frame_element(name: str, translation, orientation) -> ET.Element:
    f = ET.Element("PhysicalOffsetFrame", name=name)
    g = ET.SubElement(f, "FrameGeometry", name="frame_geometry")
    ET.SubElement(g, "socket_frame").text = ".."
    ET.SubElement(g, "scale_factors").text = "0.2 0.2 0.2"
    ET.SubElement(f, "socket_parent").text = ".."
    ET.SubElement(f, "translation").text = " ".join(repr(float(v)) for v in translation)
    ET.SubElement(f, "orientation").text = " ".join(repr(float(v)) for v in orientation)
    return f


def write_calibrated_osim(model: Model, calibration, path: str | os.PathLike, *,
                          overwrite: bool = False) -> Path:
    """Write ``model`` (as loaded from its .osim) with the sensor frames of ``calibration``."""
    if model.tree is None:
        raise ModelError("model has no source XML to write from")
    src = Path(model.source)
    root = parse_xml(ET.tostring(model.tree), path=src, error=ModelError, comments=True)
    mel = root.find("Model")
    bodyset = mel.find("BodySet/objects")
    bodies = {b.get("name"): b for b in bodyset if b.tag == "Body"}
    for s, R in calibration.R_body_sensor.items():
        b = calibration.body_of[s]
        bel = bodies.get(b)
        if bel is None:
            raise ModelError(f"body '{b}' of sensor '{s}' not in the model", path=src)
        comps = bel.find("components")
        if comps is None:
            comps = ET.Element("components")
            bel.insert(0, comps)
        for old in [c for c in comps if c.tag == "PhysicalOffsetFrame" and c.get("name") == s]:
            comps.remove(old)
        comps.append(_frame_element(s, model.bodies[b], matrix_to_body_fixed_xyz(R)))
    for c in list(mel):
        if c.tag is ET.Comment and (c.text or "").strip().startswith(_RECORD):
            mel.remove(c)
    _record_frames(mel, calibration)
    rec = {"heading_rad": float(calibration.heading_rad), "heading_method": calibration.heading_method,
           "sensor_to_opensim_rad": [float(v) for v in calibration.sensor_to_opensim_rad],
           "base_imu": calibration.base_imu, "base_heading_axis": calibration.base_heading_axis,
           "R_world_to_ground": np.asarray(calibration.R_world_to_ground).tolist(),
           "sensor_heading_rad": {k: float(v) for k, v in getattr(calibration, "sensor_heading_rad", {}).items()},
           "source_model": str(src)}
    if getattr(calibration, "static_samples", 0):
        # the static pose the mountings came from (absent in records written before it was kept)
        w = calibration.static_window_s
        rec["static"] = {"method": "first sample" if w is None else "window mean",
                         "window_s": None if w is None else [float(v) for v in w],
                         "samples_s": [float(v) for v in calibration.static_samples_s],
                         "n_samples": int(calibration.static_samples)}
    if getattr(calibration, "refinement", None):
        rec["refinement"] = calibration.refinement   # what the movement refined, by how much, why
    # "--" may not appear in an XML comment; it can only be inside a JSON string here, where \u002d reads back
    mel.insert(0, ET.Comment(f" {_RECORD} {json.dumps(rec).replace('--', '-' + chr(92) + 'u002d')} "))
    ET.indent(root, space="\t")
    text = '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    return atomic_write_text(path, text, overwrite=overwrite)


def write_osim_with_frames(model: Model, frames: dict, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write ``model`` (as loaded from its .osim) with frames {name: (body, R_body_frame (3, 3),
    p_body_frame (3,) m)} as ``<PhysicalOffsetFrame>`` in their bodies' ``<components>`` (an existing frame of
    that name is replaced), the layout IMUPlacer writes; OpenSim loads the result."""
    if model.tree is None:
        raise ModelError("model has no source XML to write from")
    root = ET.fromstring(ET.tostring(model.tree), parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    mel = root.find("Model")
    bodies = {b.get("name"): b for b in mel.find("BodySet/objects") if b.tag == "Body"}
    for name, (body, R, p) in frames.items():
        bel = bodies.get(body)
        if bel is None:
            raise ModelError(f"body '{body}' of frame '{name}' not in the model", path=model.source)
        comps = bel.find("components")
        if comps is None:
            comps = ET.Element("components")
            bel.insert(0, comps)
        for old in [c for c in comps if c.tag == "PhysicalOffsetFrame" and c.get("name") == name]:
            comps.remove(old)
        comps.append(_frame_element(name, np.asarray(p, float), matrix_to_body_fixed_xyz(np.asarray(R, float))))
    ET.indent(root, space="\t")
    text = '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    return atomic_write_text(path, text, overwrite=overwrite)


def _record_frames(mel: ET.Element, calibration) -> None:
    """The calibration's data rotations as frames on the ground, which OpenSim round-trips."""
    ground = mel.find("Ground")
    if ground is None:
        ground = ET.Element("Ground", name="ground")
        mel.insert(0, ground)
    comps = ground.find("components")
    if comps is None:
        comps = ET.SubElement(ground, "components")
    for old in [c for c in comps if c.tag == "PhysicalOffsetFrame" and (c.get("name") or "").startswith("imukin_")]:
        comps.remove(old)
    Rwg = np.asarray(calibration.R_world_to_ground, float)
    frames = {WORLD_FRAME: Rwg, S2O_FRAME: space_fixed_xyz(calibration.sensor_to_opensim_rad)}
    for s_, psi in (getattr(calibration, "sensor_heading_rad", None) or {}).items():
        if psi:
            frames[f"{WORLD_FRAME}_{s_}"] = calibration.data_rotation(s_)
    for name, R in frames.items():
        comps.append(_frame_element(name, np.zeros(3), matrix_to_body_fixed_xyz(R)))


def _record_from_frames(path: Path) -> dict | None:
    """The record rebuilt from the ground frames (a model re-saved by OpenSim has lost the comment)."""
    try:
        root = parse_xml(path)
    except ModelError:
        raise
    except Exception:  # not parseable: no record (load_osim reports the file's own problem)
        return None
    comps = root.find("Model/Ground/components")
    if comps is None:
        return None
    R = {}
    for c in comps:
        if c.tag == "PhysicalOffsetFrame" and (c.get("name") or "").startswith("imukin_"):
            try:
                R[c.get("name")] = body_fixed_xyz(np.array([float(v) for v in (c.findtext("orientation") or "").split()]))
            except ValueError:
                raise ModelError(f"frame {c.get('name')}: <orientation> is not three numbers", path=path) from None
    if WORLD_FRAME not in R:
        return None
    if S2O_FRAME not in R:
        raise ModelError(f"frame {WORLD_FRAME} without {S2O_FRAME}: the imukin calibration frames are incomplete",
                         path=path, hint="calibrate the model again with imukin calibrate")
    Rwg, Rso = R[WORLD_FRAME], R[S2O_FRAME]
    from scipy.spatial.transform import Rotation  # scipy imported when used (start-up time)
    so = Rotation.from_matrix(Rso).as_euler("xyz")      # space-fixed X-Y-Z
    Rh = Rwg @ Rso.T                                      # the heading rotation about ground Y
    v = Rso.T @ np.array([0.0, 1.0, 0.0])                 # ground Y in the IMU world
    sh = {name[len(WORLD_FRAME) + 1:]: float(Rotation.from_matrix(Rwg.T @ Rs).as_rotvec() @ v)
          for name, Rs in R.items() if name.startswith(WORLD_FRAME + "_")}
    return {"heading_rad": float(np.arctan2(Rh[0, 2], Rh[0, 0])), "sensor_to_opensim_rad": [float(x) for x in so],
            "R_world_to_ground": Rwg.tolist(), "sensor_heading_rad": sh, "from": "frames"}


def _record_from_comment(text: str) -> dict | None:
    """The ``imukin-calibration`` comment's record, or None."""
    # comment by comment with str.find: a regex over the whole file is quadratic on unterminated comments
    start = 0
    while True:
        a = text.find("<!--", start)
        b = text.find("-->", a + 4) if a >= 0 else -1
        if b < 0:
            return None
        body = text[a + 4:b].strip()
        start = b + 3
        rest = body[len(_RECORD):]
        if body.startswith(_RECORD) and rest[:1].isspace() and rest.strip()[:1] == "{" and rest.strip()[-1:] == "}":
            break
    try:
        return json.loads(rest.strip())
    except json.JSONDecodeError:
        return None


def read_calibration_record(path: str | os.PathLike) -> dict | None:
    """The calibration record of a model written by imukin (its ``imukin-calibration`` comment, or, in a
    model re-saved by OpenSim, which drops comments, the ``imukin_imu_world`` ground frames), or None."""
    path = Path(path)
    rec = _record_from_comment(path.read_text(errors="replace"))
    return rec if rec is not None else _record_from_frames(path)
