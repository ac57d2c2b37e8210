"""Scale an OpenSim model as OpenSim 4.6's ``Model::scale`` does, on the model's XML.

:func:`scale_model_tree` takes the parsed ``.osim`` (``Model.tree``) and scale factors (3,) per body
and returns a new XML tree; nothing is written. Each component is scaled by the factors of the
*base body* of the frame it is attached to (``ModelComponent::getScaleFactors``), as in OpenSim:

- Body: ``mass_center`` and attached geometry; PhysicalOffsetFrame: ``translation`` (by its parent's base
  body) and attached geometry; Ground: attached geometry.
- CustomJoint: the functions of translation axes 1-3 (except the identity ``LinearFunction 1 0``, a
  degree of freedom), wrapped in a ``MultiplierFunction`` of ``|axis| . s`` of the joint's parent frame
  (``SpatialTransform::scale``).
- Marker, Station, PathPoint, ConditionalPathPoint: ``location``; MovingPathPoint: its x/y/z location
  functions wrapped in ``MultiplierFunction`` (``MovingPathPoint::extendScale``).
- Wrap objects: ``translation``; WrapCylinder radius/length, WrapSphere radius, WrapEllipsoid dimensions,
  WrapTorus radii from the object's axes (``WrapCylinder::extendScale`` etc.).
- CoordinateCouplerConstraint with a translational dependent coordinate: ``scale_factor``.
- Masses and inertias: ``Body::scaleInertialProperties`` (uniform factors: inertia * s^2 [* s^3 with the
  mass]; otherwise OpenSim's cylinder approximation), then all masses and inertias by
  ``subject_mass / total mass`` (``Model::scale(..., preserveMassDist, finalMass)``).
- Path forces (muscles: ``optimal_fiber_length``, ``tendon_slack_length``; ligaments and path springs: their
  resting or slack length; :data:`PATH_LENGTH_PROPERTIES`): by the ratio of the path length
  after and before scaling in the default pose (``ActivationFiberLengthMuscle::extendPostScale``). Paths
  with wrap objects are not computed here: those muscles are left unscaled and named in a warning.
"""

from __future__ import annotations

import copy
import math
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from imukin.errors import ModelError
from imukin.io.files import atomic_write_text
from imukin.model.functions import FUNCTION_TAGS, find_function
from imukin.rotation import body_fixed_xyz

__all__ = ["scale_model_tree", "ScaleEntry", "scale_set_entries", "scale_set_xml", "write_scale_set",
           "osim_text", "scale_inertia", "model_from_tree"]

# SimTK::SignificantReal (Eps^(7/8)), the tolerance of SimTK::isNumericallyEqual
_SIGNIFICANT = float(np.finfo(float).eps) ** 0.875
_WRAP_TAGS = ("WrapCylinder", "WrapSphere", "WrapEllipsoid", "WrapTorus", "WrapCylinderObst", "WrapSphereObst",
              "WrapDoubleCylinderObst")


def _vec(el: ET.Element | None, n: int, where: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in (el.text or "").split()])
    except (ValueError, AttributeError):
        raise ModelError(f"{where}: not numbers") from None
    if v.size != n:
        raise ModelError(f"{where}: expected {n} numbers, got {v.size}")
    return v


def _num(x) -> str:
    """One number as OpenSim writes it (shortest round-trip form)."""
    return repr(float(x))


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def _num_equal(a: float, b: float) -> bool:
    """SimTK::isNumericallyEqual(a, b) with its default tolerance."""
    if a == b:
        return True
    scale = max(abs(a), abs(b))
    return abs(a - b) <= (_SIGNIFICANT if scale < 1 else scale * _SIGNIFICANT)


def scale_inertia(mass_kg: float, inertia: np.ndarray, s: np.ndarray, scale_mass: bool) -> tuple[float, np.ndarray]:
    """``Body::scaleInertialProperties``: (mass [kg], inertia Ixx Iyy Izz Ixy Ixz Iyz [kg m^2]) scaled by
    factors ``s`` (3,); the mass too when ``scale_mass``."""
    m0 = float(mass_kg)
    msf = abs(s[0] * s[1] * s[2])
    m = m0 * msf if scale_mass else m0
    xx, yy, zz, xy, xz, yz = (float(v) for v in inertia)
    I = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    if m <= np.finfo(float).eps:
        I = I * 0.0
    elif _num_equal(s[0], s[1]) and _num_equal(s[1], s[2]):
        if scale_mass:
            I = I * msf
        I = I * (s[0] * s[0])
    else:
        d = [I[0, 0], I[1, 1], I[2, 2]]
        if d[0] <= d[1]:
            axis = 0 if d[0] <= d[2] else 2
        elif d[1] <= d[2]:
            axis = 1
        else:
            axis = 2
        term = 2.0 * I[axis, axis] / m0
        radius = math.sqrt(term) if term >= 0 else 0.0
        oa = 1 if axis == 0 else 0
        term = 12.0 * (I[oa, oa] - 0.25 * m0 * radius * radius) / m0
        length = math.sqrt(term) if term >= 0 else 0.0
        length *= s[axis]
        o1, o2 = [k for k in range(3) if k != axis]
        rad_sqr = radius * s[o1] * radius * s[o2]
        for k in range(3):
            I[k, k] = 0.5 * m * rad_sqr if k == axis else m * (length * length / 12.0 + 0.25 * rad_sqr)
        for a, b in ((0, 1), (0, 2), (1, 2)):
            f = s[a] * s[b] * (msf if scale_mass else 1.0)
            I[a, b] *= f
            I[b, a] *= f
    return m, np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


@dataclass
class ScaleEntry:
    """One ``<Scale>`` of OpenSim's applied ScaleSet: a physical frame's name and factors (3,)."""
    segment: str
    scales: np.ndarray
    apply: bool = True


class _Frames:
    """Base body of every frame of a model XML (via the .osim parser's frame resolution)."""

    def __init__(self, root: ET.Element, source):
        from imukin.model.osim import _Parser   # same package: the parser's frame table and socket resolution
        self.p = _Parser(Path(source or "model.osim"), root)
        self.model = self.p.parse()
        self.by_el = {id(f["el"]): fp for fp, f in self.p.frames.items() if "el" in f}
        self.poses = None

    def base(self, fpath: str) -> str:
        seen = set()
        while self.p.frames[fpath]["kind"] == "offset":
            if fpath in seen:
                raise ModelError(f"offset frames form a loop at {fpath}")
            seen.add(fpath)
            f = self.p.frames[fpath]
            fpath = self.p._resolve(f["parent_ref"], f["owner"])
        return self.p.frames[fpath]["name"]

    def base_of_ref(self, ref: str, owner: str) -> str:
        if "/" not in ref and ref and f"/bodyset/{ref}" in self.p.frames:
            ref = f"/bodyset/{ref}"   # 3.x-style bare body names
        return self.base(self.p._resolve(ref, owner))


def _geometry(frame_el: ET.Element, s: np.ndarray) -> None:
    """``Frame::scaleAttachedGeometry``: every attached geometry's scale_factors *= s."""
    ag = frame_el.find("attached_geometry")
    for g in (ag if ag is not None else []):
        if not isinstance(g.tag, str):
            continue
        sf = g.find("scale_factors")
        if sf is None:
            sf = ET.SubElement(g, "scale_factors")
            sf.text = "1 1 1"
        sf.text = _fmt(_vec(sf, 3, f"geometry {g.get('name')}/scale_factors") * s)


def _multiply_function(holder: ET.Element, fn: ET.Element, factor: float, name: str | None) -> None:
    """Wrap function element ``fn`` (a child of ``holder``) in a MultiplierFunction of ``factor``, or
    multiply the scale of one that already is (OpenSim's MultiplierFunction handling)."""
    if fn.tag == "MultiplierFunction":
        sc = fn.find("scale")
        if sc is None:
            sc = ET.SubElement(fn, "scale")
            sc.text = "1"
        sc.text = _num(float(sc.text) * factor)
        return
    idx = list(holder).index(fn)
    mf = ET.Element("MultiplierFunction", {"name": name} if name else {})
    wrap = ET.SubElement(mf, "function")
    wrap.append(fn)
    ET.SubElement(mf, "scale").text = repr(float(factor))
    holder.remove(fn)
    holder.insert(idx, mf)
    mf.tail, wrap.tail = fn.tail, None


def _function_child(parent: ET.Element) -> tuple[ET.Element, ET.Element] | None:
    """(holder, function element) of a TransformAxis / location property (direct or inside <function>)."""
    for c in parent:
        if c.tag in FUNCTION_TAGS:
            return parent, c
        if c.tag == "function":
            for cc in c:
                if cc.tag in FUNCTION_TAGS:
                    return c, cc
    return None


def _scale_custom_joint(j: ET.Element, s: np.ndarray) -> None:
    st = j.find("SpatialTransform")
    for ta in (st.findall("TransformAxis") if st is not None else []):
        if not ta.get("name", "").startswith("translation"):
            continue
        hf = _function_child(ta)
        if hf is None:
            continue
        holder, fn = hf
        if fn.tag == "LinearFunction":
            co = [float(x) for x in (fn.findtext("coefficients") or "").split()]
            if len(co) >= 2 and co[0] == 1.0 and co[1] == 0.0:
                continue   # a degree of freedom
        axis = _vec(ta.find("axis"), 3, f"joint {j.get('name')}/{ta.get('name')}/axis")
        factor = float(np.abs(axis) @ s)
        if holder is ta:
            _multiply_function(ta, fn, factor, fn.get("name") or "function")
        else:   # <function><Fn/></function>: the wrapper holds the MultiplierFunction
            _multiply_function(holder, fn, factor, None)


def _scale_wrap(w: ET.Element, s: np.ndarray) -> None:
    where = f"wrap object {w.get('name')}"
    tr = w.find("translation")
    if tr is not None:
        tr.text = _fmt(_vec(tr, 3, where + "/translation") * s)
    rot = w.find("xyz_body_rotation")
    R = body_fixed_xyz(_vec(rot, 3, where + "/xyz_body_rotation")) if rot is not None else np.eye(3)
    local = [np.linalg.norm(R[:, k] * s) for k in range(3)]   # the object's axes, scaled
    if w.tag in ("WrapCylinder", "WrapCylinderObst"):
        for tag, f in (("radius", (local[0] + local[1]) * 0.5), ("length", local[2])):
            e = w.find(tag)
            if e is not None:
                e.text = _num(float(e.text) * f)
    elif w.tag in ("WrapSphere", "WrapSphereObst"):
        e = w.find("radius")
        if e is not None:
            e.text = _num(float(e.text) * (s.sum() / 3.0))
    elif w.tag == "WrapEllipsoid":
        e = w.find("dimensions")
        if e is not None:
            e.text = _fmt(_vec(e, 3, where + "/dimensions") * np.array(local))
    elif w.tag == "WrapTorus":
        f = (local[0] + local[1]) * 0.5
        for tag in ("inner_radius", "outer_radius"):
            e = w.find(tag)
            if e is not None:
                e.text = _num(float(e.text) * f)
    else:
        raise ModelError(f"{where}: scaling a {w.tag} is not supported")


def _path_points(path_el: ET.Element) -> list[ET.Element]:
    pps = path_el.find("PathPointSet")
    objs = pps.find("objects") if pps is not None else None
    return [c for c in (objs if objs is not None else []) if isinstance(c.tag, str)]


_MUSCLE_LENGTHS = ("optimal_fiber_length", "tendon_slack_length")
#: The path forces whose lengths OpenSim 4.6 scales by path length after / before (their ``extendPostScale``);
#: RigidTendonMuscle and McKibbenActuator have none.
PATH_LENGTH_PROPERTIES: dict[str, tuple[str, ...]] = {
    **{m: _MUSCLE_LENGTHS for m in ("Thelen2003Muscle", "Millard2012EquilibriumMuscle", "Millard2012AccelerationMuscle",
                                    "DeGrooteFregly2016Muscle", "MeyerFregly2016Muscle", "Schutte1993Muscle_Deprecated",
                                    "Delp1990Muscle_Deprecated", "ContDerivMuscle_Deprecated")},
    "Ligament": ("resting_length",), "PathSpring": ("resting_length",), "Blankevoort1991Ligament": ("slack_length",),
}


def _muscle_paths(root: ET.Element) -> list[tuple[ET.Element, ET.Element]]:
    """(force, GeometryPath) of every force whose lengths follow its path (:data:`PATH_LENGTH_PROPERTIES`)."""
    out = []
    fs = root.find("Model/ForceSet/objects")
    for f in (fs if fs is not None else []):
        if not isinstance(f.tag, str) or f.tag not in PATH_LENGTH_PROPERTIES:
            continue
        gp = f.find("GeometryPath")
        if gp is not None:
            out.append((f, gp))
    return out


def _path_length(frames: _Frames, path_el: ET.Element, owner: str) -> float:
    """Length [m] of a GeometryPath without wrapping in the model's default pose (active points only)."""
    model = frames.model
    q = model.default_q[None, :]
    pts = []
    for pp in _path_points(path_el):
        ref = (pp.findtext("socket_parent_frame") or pp.findtext("body") or "").strip()
        fpath = frames.p._resolve(ref if "/" in ref else f"/bodyset/{ref}", owner)
        if pp.tag == "ConditionalPathPoint":
            cref = (pp.findtext("socket_coordinate") or pp.findtext("coordinate") or "").strip()
            rng = _vec(pp.find("range"), 2, f"{pp.get('name')}/range")
            v = q[0, model.coord_index(cref.rsplit("/", 1)[-1])]
            if not (rng[0] <= v <= rng[1]):
                continue
        if pp.tag == "MovingPathPoint":
            loc = np.zeros(3)
            for k, ax in enumerate("xyz"):
                cref = (pp.findtext(f"socket_{ax}_coordinate") or "").strip()
                f = find_function(pp.find(f"{ax}_location"), f"{pp.get('name')}/{ax}_location")
                if f is not None:
                    loc[k] = float(f(np.array(q[0, model.coord_index(cref.rsplit('/', 1)[-1])] if cref else 0.0)))
        else:
            loc = _vec(pp.find("location"), 3, f"{pp.get('name')}/location")
        if frames.poses is None:   # every frame in the default pose, once
            R, P = model.forward_kinematics(q)
            frames.poses = {n.path: (R[0, i], P[0, i]) for i, n in enumerate(model.nodes)}
        Rf, pf = frames.poses[model.nodes[model.frame_index(fpath)].path]
        pts.append(pf + Rf @ loc)
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts, pts[1:])))


def _has_wrap(path_el: ET.Element) -> bool:
    pws = path_el.find("PathWrapSet")
    objs = pws.find("objects") if pws is not None else None
    return objs is not None and any(isinstance(c.tag, str) for c in objs)


def scale_model_tree(root: ET.Element, scales: dict[str, np.ndarray], *, preserve_mass_distribution: bool,
                     subject_mass_kg: float = -1.0, name: str | None = None, source=None) -> ET.Element:
    """A scaled copy of an ``.osim`` XML tree (``<OpenSimDocument>``): ``scales`` {body or ground name: (3,)
    factors} (absent bodies keep 1); masses as OpenSim (``preserve_mass_distribution``; total mass
    ``subject_mass_kg`` when > 0). ``name`` renames the model (the ScaleTool's name)."""
    out = copy.deepcopy(root)
    mel = out.find("Model")
    if mel is None:
        raise ModelError("no <Model> element: not an OpenSim model file", path=source)
    fr = _Frames(out, source)
    one = np.ones(3)

    def sf(body: str) -> np.ndarray:
        return np.asarray(scales.get(body, one), float)

    muscles = _muscle_paths(out)
    wrapped = [m.get("name") for m, gp in muscles if _has_wrap(gp)]
    pre = {id(m): _path_length(fr, gp, f"/forceset/{m.get('name')}") for m, gp in muscles if not _has_wrap(gp)}

    ground = mel.find("Ground")
    if ground is not None:
        _geometry(ground, sf(ground.get("name", "ground")))
    bodies = [b for b in (mel.find("BodySet/objects") if mel.find("BodySet/objects") is not None else [])
              if b.tag == "Body"]
    for b in bodies:
        s = sf(b.get("name"))
        _geometry(b, s)
        mc = b.find("mass_center")
        if mc is not None:
            mc.text = _fmt(_vec(mc, 3, f"body {b.get('name')}/mass_center") * s)
    for el in mel.iter("PhysicalOffsetFrame"):
        fpath = fr.by_el.get(id(el))
        if fpath is None:
            continue
        f = fr.p.frames[fpath]
        s = sf(fr.base(fr.p._resolve(f["parent_ref"], f["owner"])))
        tr = el.find("translation")
        if tr is not None:
            tr.text = _fmt(_vec(tr, 3, f"frame {el.get('name')}/translation") * s)
        _geometry(el, s)
    for j in (mel.find("JointSet/objects") if mel.find("JointSet/objects") is not None else []):
        if j.tag == "CustomJoint":
            ref = (j.findtext("socket_parent_frame") or "").strip()
            _scale_custom_joint(j, sf(fr.base_of_ref(ref, f"/jointset/{j.get('name')}")))
        elif j.tag in ("EllipsoidJoint", "ScapulothoracicJoint", "ConstantCurvatureJoint"):
            raise ModelError(f"joint '{j.get('name')}' is a {j.tag}, whose scaling imukin does not reproduce",
                             path=source)
    for el in mel.iter():
        if el.tag in ("Marker", "Station", "PathPoint", "ConditionalPathPoint", "MovingPathPoint"):
            ref = (el.findtext("socket_parent_frame") or el.findtext("body") or "").strip()
            s = sf(fr.base_of_ref(ref, "/"))
            if el.tag == "MovingPathPoint":
                for k, ax in enumerate("xyz"):
                    if not (el.findtext(f"socket_{ax}_coordinate") or "").strip():
                        continue
                    holder = el.find(f"{ax}_location")
                    hf = _function_child(holder) if holder is not None else None
                    if hf is not None:
                        _multiply_function(hf[0], hf[1], float(s[k]), None)
            else:
                loc = el.find("location")
                if loc is not None:
                    loc.text = _fmt(_vec(loc, 3, f"{el.tag} {el.get('name')}/location") * s)
    # wrap objects: in a frame's WrapObjectSet, scaled by that frame's base body
    for frame_el in [ground] + bodies + list(mel.iter("PhysicalOffsetFrame")):
        if frame_el is None:
            continue
        wos = frame_el.find("WrapObjectSet/objects")
        if wos is None or not len(wos):
            continue
        if frame_el.tag == "PhysicalOffsetFrame":
            base = fr.base(fr.by_el[id(frame_el)])
        else:
            base = frame_el.get("name")
        for w in wos:
            if isinstance(w.tag, str):
                _scale_wrap(w, sf(base))
    for c in (mel.find("ConstraintSet/objects") if mel.find("ConstraintSet/objects") is not None else []):
        if c.tag != "CoordinateCouplerConstraint":
            continue
        dep = (c.findtext("dependent_coordinate_name") or "").strip()
        try:
            k = fr.model.coord_index(dep)
        except ModelError:
            continue
        coord = fr.model.coordinates[k]
        if coord.motion_type != "translational":
            continue
        j = next(j for j in mel.find("JointSet/objects") if j.get("name") == coord.joint)
        s = sf(fr.base_of_ref((j.findtext("socket_parent_frame") or "").strip(), f"/jointset/{j.get('name')}"))
        if not (s[0] == s[1] == s[2]):
            raise ModelError(f"constraint '{c.get('name')}': non-uniform scaling of a coordinate coupler is not "
                             "defined (OpenSim refuses it too)", path=source)
        e = c.find("scale_factor")
        if e is None:
            e = ET.SubElement(c, "scale_factor")
            e.text = "1"
        e.text = _num(float(e.text) * float(s[0]))
    # masses and inertias
    total = 0.0
    inertial = []
    for b in bodies:
        m = float(b.findtext("mass") or 0.0)
        ie = b.find("inertia")
        I = _vec(ie, 6, f"body {b.get('name')}/inertia") if ie is not None else np.zeros(6)
        m, I = scale_inertia(m, I, sf(b.get("name")), not preserve_mass_distribution)
        inertial.append([b, m, I])
        total += m
    if subject_mass_kg > 0 and total > 0:
        factor = subject_mass_kg / total
        for row in inertial:
            row[1] *= factor
            row[2] = row[2] * factor
    for b, m, I in inertial:
        me = b.find("mass")
        if me is None:
            me = ET.SubElement(b, "mass")
        me.text = repr(float(m))
        ie = b.find("inertia")
        if ie is None:
            ie = ET.SubElement(b, "inertia")
        ie.text = _fmt(I)
    # muscles: fibre and tendon lengths follow the path length (default pose)
    if pre:
        fr2 = _Frames(out, source)
        for m, gp in muscles:
            if id(m) not in pre or pre[id(m)] <= 0:
                continue
            ratio = _path_length(fr2, gp, f"/forceset/{m.get('name')}") / pre[id(m)]
            for tag in PATH_LENGTH_PROPERTIES[m.tag]:
                e = m.find(tag)
                if e is not None:   # absent: OpenSim's default, which it would scale (not representable here)
                    e.text = _num(float(e.text) * ratio)
    if wrapped:
        warnings.warn(f"{len(wrapped)} path forces wrap over wrap objects ({', '.join(wrapped[:5])}"
                      f"{', ...' if len(wrapped) > 5 else ''}): their fibre, tendon slack or resting lengths are left "
                      "unscaled (OpenSim scales them by the wrapped path length)", stacklevel=2)
    if name:
        mel.set("name", name)
    return out


def scale_set_entries(root: ET.Element, scales: dict[str, np.ndarray]) -> list[ScaleEntry]:
    """OpenSim's applied ScaleSet: one entry per physical frame (ground, bodies, then every
    PhysicalOffsetFrame, in the model's order; ``ModelScaler::processModel``)."""
    mel = root.find("Model")
    one = np.ones(3)
    own = [el for el in mel.iter() if el.tag in ("Ground", "Body")]
    offsets = [el for el in mel.iter() if el.tag == "PhysicalOffsetFrame"]
    return [ScaleEntry(el.get("name", "ground"), np.asarray(scales.get(el.get("name", "ground"), one), float))
            for el in own + offsets]


def _g(x: float) -> str:
    """OpenSim's Vec3 printing (6 significant digits)."""
    return f"{x:g}"


def scale_set_xml(entries: list[ScaleEntry], name: str = "ScaleSet") -> str:
    """The ``*_scaleSet_applied.xml`` text in OpenSim 4.6's layout."""
    rows = []
    for e in entries:
        rows.append("\t\t\t<Scale>\n"
                    f"\t\t\t\t<scales> {' '.join(_g(v) for v in e.scales)}</scales>\n"
                    f"\t\t\t\t<segment>{e.segment}</segment>\n"
                    f"\t\t\t\t<apply>{'true' if e.apply else 'false'}</apply>\n"
                    "\t\t\t</Scale>\n")
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40600">\n'
            f'\t<ScaleSet name="{name}">\n\t\t<objects>\n' + "".join(rows) +
            "\t\t</objects>\n\t\t<groups />\n\t</ScaleSet>\n</OpenSimDocument>\n")


def write_scale_set(path: str | os.PathLike, entries: list[ScaleEntry], *, overwrite: bool = False) -> Path:
    return atomic_write_text(path, scale_set_xml(entries), overwrite=overwrite)


def model_from_tree(root: ET.Element, source=None):
    """The :class:`imukin.model.Model` of an in-memory .osim tree (a scaled model before it is written)."""
    from imukin.model.osim import _Parser   # same package: the parser on a tree instead of a file
    try:
        return _Parser(Path(source or "model.osim"), root).parse()
    except ModelError as exc:
        if exc.path is not None:
            raise
        raise ModelError(exc.message, path=source, hint=exc.hint) from None


def osim_text(root: ET.Element) -> str:
    """An .osim XML tree as text (tab-indented, as OpenSim writes)."""
    root = copy.deepcopy(root)
    ET.indent(root, space="\t")
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"
