"""OpenSim 4.x .osim parser: the XML of a model -> its kinematic tree.

``load_osim(path) -> Model`` reads Ground, Bodies, PhysicalOffsetFrames (in
joints, in bodies' ``<components>`` and in the model's component set), every
joint type OpenSim ships for lower-limb work, coordinates (default, range,
clamped, locked) and CoordinateCouplerConstraints and markers (MarkerSet; also a standalone marker-set file,
:func:`load_marker_set`). Muscles, geometry, forces and wrap objects are ignored; anything else that changes kinematics
raises :class:`imukin.ModelError` naming it.

The result is a :class:`imukin.model.tree.Model` made of the blocks in
:mod:`imukin.model.elements`; this module is the XML parser only.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from imukin.errors import ModelError
from imukin.model.elements import OP_FIXED, OP_ROT, OP_TRANS, Coordinate, Coupler, FrameNode, Marker, Op
from imukin.model.functions import find_function, _single
from imukin.model.tree import Model
from imukin.rotation import axis_rotation, body_fixed_xyz
from imukin.io.safexml import parse_xml

# Model, Coordinate, Coupler and OP_* are re-exported: the parser returns them.
__all__ = ["Model", "Coordinate", "Coupler", "Marker", "load_osim", "load_marker_set", "OP_FIXED", "OP_ROT",
           "OP_TRANS"]

#: Joint types whose kinematics imukin reproduces.
SUPPORTED_JOINTS = ("CustomJoint", "PinJoint", "WeldJoint", "BallJoint", "UniversalJoint", "GimbalJoint",
                    "FreeJoint", "SliderJoint", "PlanarJoint")


def custom_joint_motion_types(spatial_transform: ET.Element) -> dict[str, str]:
    """OpenSim 4.6's motion type of each coordinate of a CustomJoint (CustomJoint::constructCoordinates).

    The six TransformAxes are visited in order (rotation1-3, translation1-3); an axis whose function is a
    LinearFunction of slope +-1 makes its coordinate "rotational" (rotation axes) or "translational"
    (translation axes), the last such axis winning; any other function makes it "coupled" unless it is
    already one of those. A coordinate driving no axis is "undefined". OpenSim's Storage converts only
    "rotational" columns from degrees (SimbodyEngine::convertDegreesToRadians), so Rajagopal's
    knee_angle_r_beta (SimmSpline axes) is "coupled" and stays in radians in a .mot."""
    axes = sorted((ta for ta in spatial_transform.findall("TransformAxis")),
                  key=lambda ta: (0 if ta.get("name", "").startswith("rotation") else 1, ta.get("name", "")))
    out: dict[str, str] = {}
    for ta in axes:
        rot = ta.get("name", "").startswith("rotation")
        fn = None
        for c in ta:
            if c.tag == "function":
                fn = next((cc for cc in c if isinstance(cc.tag, str)), None)
            elif isinstance(c.tag, str) and (c.tag.endswith(("Function", "Spline")) or c.tag == "Constant"):
                fn = c
        for name in _txt(ta.find("coordinates")).split():
            if fn is None:
                continue  # no function: OpenSim's hasFunction() is false, the axis does not decide
            pure = False
            if fn.tag == "LinearFunction":
                try:
                    pure = abs(float(_txt(fn.find("coefficients")).split()[0])) == 1.0
                except (ValueError, IndexError):
                    pure = False
            if pure:
                out[name] = "rotational" if rot else "translational"
            elif out.get(name, "undefined") == "undefined":
                out[name] = "coupled"
    for ta in axes:
        for name in _txt(ta.find("coordinates")).split():
            out.setdefault(name, "undefined")
    return out


def _txt(el: ET.Element | None, default: str = "") -> str:
    return default if el is None or el.text is None else el.text.strip()


def _vec(el: ET.Element | None, n: int, where: str, default=None) -> np.ndarray:
    if el is None or not _txt(el):
        if default is not None:
            return np.asarray(default, float)
        raise ModelError(f"{where}: missing value")
    try:
        v = np.array([float(s) for s in _txt(el).split()])
    except ValueError:
        raise ModelError(f"{where}: not numbers: {_txt(el)[:50]!r}") from None
    if v.size != n:
        raise ModelError(f"{where}: expected {n} numbers, got {v.size}")
    if not np.isfinite(v).all():
        raise ModelError(f"{where}: not finite: {_txt(el)[:50]!r}")
    return v


def _bool(el: ET.Element | None, default=False) -> bool:
    t = _txt(el).lower()
    return default if not t else t in ("true", "1", "yes")


# ---------------------------------------------------------------------- parsing
class _Parser:
    def __init__(self, path: Path, root: ET.Element):
        self.path = path
        self.root = root
        m = root.find("Model")
        if m is None:
            raise ModelError("no <Model> element: not an OpenSim model file", path=path)
        self.model_el = m
        ver = root.get("Version", "")
        if ver and ver.isdigit() and int(ver) < 30000:
            raise ModelError(f"OpenSimDocument Version {ver} is an OpenSim 3.x-or-older model", path=path,
                             hint="open and save it once in OpenSim 4 to convert it")
        self.frames: dict[str, dict] = {}   # path -> info
        self.coords: list[Coordinate] = []
        self._os_motion: dict[int, str] = {}  # coordinate -> OpenSim motion type (CustomJoints)

    def err(self, msg, hint=None):
        return ModelError(msg, path=self.path, hint=hint)

    def _objects(self, set_tag: str):
        s = self.model_el.find(set_tag)
        if s is None:
            return []
        objs = s.find("objects")
        return [] if objs is None else list(objs)

    def _add_offset(self, el: ET.Element, owner_path: str, where: str):
        name = el.get("name")
        fpath = f"{owner_path}/{name}"
        parent = _txt(el.find("socket_parent"))
        if not parent:
            raise self.err(f"{where}: PhysicalOffsetFrame '{name}' has no <socket_parent>")
        t = _vec(el.find("translation"), 3, f"{where}/{name}/translation", default=np.zeros(3))
        o = _vec(el.find("orientation"), 3, f"{where}/{name}/orientation", default=np.zeros(3))
        self.frames[fpath] = dict(name=name, kind="offset", parent_ref=parent, owner=fpath, t=t, o=o, el=el)
        comps = el.find("components")
        if comps is not None:
            for c in comps:
                if c.tag == "PhysicalOffsetFrame":
                    self._add_offset(c, fpath, where)

    def _resolve(self, ref: str, owner: str) -> str:
        """Component path ``ref`` seen from component ``owner`` -> absolute frame path."""
        if ref.startswith("/"):
            full = ref
        else:
            # a socket path is relative to the component that owns the socket
            base = owner.split("/")
            for seg in ref.split("/"):
                if seg == "..":
                    base = base[:-1]
                elif seg and seg != ".":
                    base = base + [seg]
            full = "/".join(base) if base and base[0] == "" else "/" + "/".join(base)
        full = full.rstrip("/") or "/"
        if full in self.frames:
            return full
        # OpenSim also finds a bare name searched from the owner upward.
        name = ref.split("/")[-1]
        scope = owner
        while True:
            cand = f"{scope}/{name}" if scope else f"/{name}"
            if cand in self.frames:
                return cand
            if not scope or scope == "/":
                break
            scope = scope.rsplit("/", 1)[0]
        matches = [p for p, f in self.frames.items() if f["name"] == name]
        if len(matches) == 1:
            return matches[0]
        raise self.err(f"frame '{ref}' (referenced from {owner}) not found" if not matches else
                       f"frame '{ref}' (referenced from {owner}) is ambiguous: {', '.join(matches)}")

    def parse(self) -> Model:
        m = self.model_el
        name = m.get("name", self.path.stem)
        ground = m.find("Ground")
        gname = ground.get("name", "ground") if ground is not None else "ground"
        self.frames["/ground"] = dict(name=gname, kind="ground", owner="/ground")
        if ground is not None:
            comps = ground.find("components")
            for c in (comps if comps is not None else []):
                if c.tag == "PhysicalOffsetFrame":
                    self._add_offset(c, "/ground", "Ground")
        bodies = {}
        for b in self._objects("BodySet"):
            if b.tag != "Body":
                raise self.err(f"BodySet entry <{b.tag}> is not supported")
            bname = b.get("name")
            bodies[bname] = _vec(b.find("mass_center"), 3, f"Body {bname}/mass_center", default=np.zeros(3))
            self.frames[f"/bodyset/{bname}"] = dict(name=bname, kind="body", owner=f"/bodyset/{bname}")
            comps = b.find("components")
            for c in (comps if comps is not None else []):
                if c.tag == "PhysicalOffsetFrame":
                    self._add_offset(c, f"/bodyset/{bname}", f"Body {bname}")
        cs = m.find("ComponentSet")
        for c in (cs.find("objects") if cs is not None and cs.find("objects") is not None else []):
            if c.tag == "PhysicalOffsetFrame":
                self._add_offset(c, "/componentset", "ComponentSet")
        joints = []
        for j in self._objects("JointSet"):
            jname = j.get("name")
            if j.tag not in SUPPORTED_JOINTS:
                raise self.err(f"joint '{jname}' is a {j.tag}, which imukin does not support",
                               hint="supported joints: " + ", ".join(SUPPORTED_JOINTS))
            jpath = f"/jointset/{jname}"
            fr = j.find("frames")
            for c in (fr if fr is not None else []):
                if c.tag == "PhysicalOffsetFrame":
                    self._add_offset(c, jpath, f"Joint {jname}")
            joints.append((j, jpath))
        # coordinates & ops per joint
        joint_info = {}
        for j, jpath in joints:
            jname = j.get("name")
            coords_el = j.find("coordinates")
            clist = []
            for c in (coords_el if coords_el is not None else []):
                if c.tag != "Coordinate":
                    continue
                cname = c.get("name")
                rng = _vec(c.find("range"), 2, f"Coordinate {cname}/range", default=[-np.inf, np.inf])
                mt = _txt(c.find("motion_type")).lower()
                coord = Coordinate(cname, jname, float(_vec(c.find("default_value"), 1, f"{cname}/default_value",
                                                             default=[0.0])[0]),
                                   (float(rng[0]), float(rng[1])), _bool(c.find("clamped")),
                                   _bool(c.find("locked")), mt if mt in ("rotational", "translational") else "")
                self.coords.append(coord)
                clist.append(len(self.coords) - 1)
            parent_ref = _txt(j.find("socket_parent_frame"))
            child_ref = _txt(j.find("socket_child_frame"))
            if not parent_ref or not child_ref:
                raise self.err(f"joint '{jname}' lacks socket_parent_frame or socket_child_frame",
                               hint="only OpenSim 4.x models are supported")
            ops = self._joint_ops(j, jname, clist)
            joint_info[jname] = dict(parent=self._resolve(parent_ref, jpath), child=self._resolve(child_ref, jpath),
                                     ops=ops)
        # couplers and other constraints
        couplers = []
        cidx = {c.name: i for i, c in enumerate(self.coords)}
        for c in self._objects("ConstraintSet"):
            if not _bool(c.find("isEnforced"), True) or _bool(c.find("isDisabled"), False):
                continue
            if c.tag == "CoordinateCouplerConstraint":
                ind = _txt(c.find("independent_coordinate_names")).split()
                dep = _txt(c.find("dependent_coordinate_name"))
                if len(ind) != 1:
                    raise self.err(f"CoordinateCouplerConstraint '{c.get('name')}' has {len(ind)} independent "
                                   "coordinates; imukin supports exactly one")
                for nm in ind + [dep]:
                    if nm not in cidx:
                        raise self.err(f"CoordinateCouplerConstraint '{c.get('name')}' names unknown coordinate '{nm}'")
                f = find_function(c, f"constraint {c.get('name')}")
                if f is None:
                    raise self.err(f"CoordinateCouplerConstraint '{c.get('name')}' has no coupled_coordinates_function")
                scale = float(_vec(c.find("scale_factor"), 1, "scale_factor", default=[1.0])[0])
                couplers.append(Coupler(c.get("name"), cidx[dep], cidx[ind[0]], f, scale))
            else:
                raise self.err(f"constraint '{c.get('name')}' is a {c.tag}, which changes kinematics and is not "
                               "supported", hint="disable it (isEnforced false) or remove it")
        # motion types not stated in the file: rotational if the coordinate drives a rotation
        for i, c in enumerate(self.coords):
            if not c.motion_type:
                rot = any(op.kind == OP_ROT and op.coord == i for ji in joint_info.values() for op in ji["ops"])
                c.motion_type = "rotational" if rot else "translational"
        for i, c in enumerate(self.coords):  # other joints: their coordinates are pure rotations/translations
            c.opensim_motion_type = self._os_motion.get(i, c.motion_type)
        nodes = self._build_nodes(joint_info)
        markers = [self._marker(el) for el in self._objects("MarkerSet") if el.tag == "Marker"]
        return Model(name, self.coords, nodes, couplers, bodies, source=str(self.path), tree=self.root,
                     markers=markers)

    def _marker(self, el: ET.Element) -> Marker:
        return parse_marker(el, lambda ref: self._resolve(ref, f"/markerset/{el.get('name')}"), self.err)

    def _joint_ops(self, j: ET.Element, jname: str, clist: list[int]) -> list[Op]:
        t = j.tag
        X, Y, Z = np.eye(3)
        ident = _single([0.0, 1.0])
        need = {"PinJoint": 1, "SliderJoint": 1, "WeldJoint": 0, "UniversalJoint": 2, "GimbalJoint": 3,
                "BallJoint": 3, "FreeJoint": 6, "PlanarJoint": 3}
        if t in need and len(clist) != need[t]:
            raise self.err(f"joint '{jname}' ({t}) has {len(clist)} coordinates, expected {need[t]}")
        R = lambda ax, k: Op(OP_ROT, axis=ax, coord=clist[k], function=ident)  # noqa: E731
        T = lambda ax, k: Op(OP_TRANS, axis=ax, coord=clist[k], function=ident)  # noqa: E731
        if t == "PinJoint":
            return [R(Z, 0)]
        if t == "SliderJoint":
            return [T(X, 0)]
        if t == "WeldJoint":
            return []
        if t == "UniversalJoint":
            return [R(X, 0), R(Y, 1)]
        if t in ("GimbalJoint", "BallJoint"):
            return [R(X, 0), R(Y, 1), R(Z, 2)]
        if t == "FreeJoint":
            return [T(X, 3), T(Y, 4), T(Z, 5), R(X, 0), R(Y, 1), R(Z, 2)]
        if t == "PlanarJoint":
            return [T(X, 1), T(Y, 2), R(Z, 0)]
        # CustomJoint
        st = j.find("SpatialTransform")
        if st is None:
            raise self.err(f"CustomJoint '{jname}' has no SpatialTransform")
        cname_to_idx = {self.coords[k].name: k for k in clist}
        self._os_motion.update({cname_to_idx[n]: mt for n, mt in custom_joint_motion_types(st).items()
                                if n in cname_to_idx})
        rots, trans = [], []
        for ta in st.findall("TransformAxis"):
            aname = ta.get("name", "")
            where = f"joint {jname}/{aname}"
            axis = _vec(ta.find("axis"), 3, where + "/axis")
            nrm = np.linalg.norm(axis)
            cnames = _txt(ta.find("coordinates")).split()
            f = find_function(ta, where)
            if f is None:
                f = _single([0.0, 1.0]) if cnames else _single([0.0])
            if len(cnames) > 1:
                raise self.err(f"{where}: a TransformAxis driven by {len(cnames)} coordinates is not supported")
            entry = (axis / nrm if nrm > 0 else axis, cnames[0] if cnames else None, f, where)
            (rots if aname.startswith("rotation") else trans).append(entry)
        ops = []
        for axis, cname, f, where in trans:
            ops.extend(self._axis_op(OP_TRANS, axis, cname, f, where, cname_to_idx, jname))
        for axis, cname, f, where in rots:
            ops.extend(self._axis_op(OP_ROT, axis, cname, f, where, cname_to_idx, jname))
        return ops

    def _axis_op(self, kind, axis, cname, f, where, cmap, jname):
        if cname is None:
            val = float(f(np.array(0.0)))
            if not f.is_constant:
                raise self.err(f"{where}: a non-constant function with no coordinate")
            if val == 0.0:
                return []
            if np.linalg.norm(axis) == 0:
                raise self.err(f"{where}: zero axis")
            if kind == OP_ROT:
                return [Op(OP_FIXED, R=axis_rotation(axis, np.array(val)))]
            return [Op(OP_FIXED, p=axis * val)]
        if cname not in cmap:
            raise self.err(f"{where}: coordinate '{cname}' is not one of joint {jname}'s coordinates")
        if np.linalg.norm(axis) == 0:
            raise self.err(f"{where}: zero axis")
        return [Op(kind, axis=axis, coord=cmap[cname], function=f)]

    def _build_nodes(self, joint_info) -> list[FrameNode]:
        child_of = {}
        for jname, ji in joint_info.items():
            body = ji["child"]
            # the child frame may be an offset on the body: walk to the body
            chain = []
            p = body
            while self.frames[p]["kind"] == "offset":
                if p in chain:  # e.g. <socket_parent>.</socket_parent>: the frame is its own parent
                    raise self.err(f"joint '{jname}': offset frames {' -> '.join(chain + [p])} form a loop")
                chain.append(p)
                p = self._resolve(self.frames[p]["parent_ref"], self.frames[p]["owner"])
            if self.frames[p]["kind"] != "body":
                raise self.err(f"joint '{jname}': child frame is not attached to a body")
            if p in child_of:
                raise self.err(f"body {self.frames[p]['name']} is the child of two joints "
                               f"({child_of[p][0]} and {jname}): closed loops are not supported")
            # inverse of body->child-frame offset chain
            Rc, pc = np.eye(3), np.zeros(3)
            for fp in reversed(chain):  # body -> ... -> child frame
                fo = self.frames[fp]
                Ro = body_fixed_xyz(fo["o"])
                pc = pc + Rc @ fo["t"]
                Rc = Rc @ Ro
            inv = Op(OP_FIXED, R=Rc.T, p=-(Rc.T @ pc))
            child_of[p] = (jname, ji["parent"], ji["ops"] + [inv])
        order: list[str] = []
        state: dict[str, int] = {}

        def parent_of(fp):
            f = self.frames[fp]
            if f["kind"] == "ground":
                return None
            if f["kind"] == "offset":
                return self._resolve(f["parent_ref"], f["owner"])
            if fp not in child_of:
                raise self.err(f"body {f['name']} is not connected to ground by any joint")
            return child_of[fp][1]

        def visit(fp):
            s = state.get(fp, 0)
            if s == 2:
                return
            if s == 1:
                raise self.err(f"kinematic loop through frame {fp}")
            state[fp] = 1
            pp = parent_of(fp)
            if pp is not None:
                visit(pp)
            state[fp] = 2
            order.append(fp)

        visit("/ground")
        for fp in self.frames:
            visit(fp)
        index = {fp: i for i, fp in enumerate(order)}
        nodes = []
        for fp in order:
            f = self.frames[fp]
            if f["kind"] == "ground":
                nodes.append(FrameNode(f["name"], fp, -1, [], "ground", "ground"))
                continue
            pp = parent_of(fp)
            if f["kind"] == "offset":
                ops = [Op(OP_FIXED, R=body_fixed_xyz(f["o"]), p=np.asarray(f["t"], float))]
                nodes.append(FrameNode(f["name"], fp, index[pp], ops, "offset", nodes[index[pp]].body))
            else:
                nodes.append(FrameNode(f["name"], fp, index[pp], child_of[fp][2], "body", f["name"]))
        return nodes


def parse_marker(el: ET.Element, resolve, err) -> Marker:
    """One <Marker>: OpenSim 4 (``socket_parent_frame``) or 3.x marker-set files (``<body>``)."""
    name = el.get("name", "")
    ref = _txt(el.find("socket_parent_frame")) or _txt(el.find("body"))
    if not name or not ref:
        raise err(f"marker '{name}' names no frame (socket_parent_frame or body)")
    if "/" not in ref:
        ref = f"/bodyset/{ref}" if ref != "ground" else "/ground"
    loc = _vec(el.find("location"), 3, f"Marker {name}/location", default=np.zeros(3))
    return Marker(name, resolve(ref), np.asarray(loc, float), _bool(el.find("fixed"), False))


def load_marker_set(path: str | os.PathLike, model: Model, *, replace: bool = True) -> Model:
    """A copy of ``model`` with the markers of a MarkerSet file (OpenSim 3.x or 4 format) added;
    as OpenSim's ``Model::updateMarkerSet``, a marker of the same name is replaced and, with
    ``replace`` (GenericModelMaker's behaviour), the model's other markers are kept."""
    path = Path(path)
    if not path.is_file():
        raise ModelError("marker set file not found", path=path)
    root = parse_xml(path, error=ModelError)
    ms = root if root.tag == "MarkerSet" else root.find(".//MarkerSet")
    if ms is None:
        raise ModelError("no <MarkerSet> element: not a marker set file", path=path)
    objs = ms.find("objects")
    paths = {n.path for n in model.nodes}
    names = {n.name: n.path for n in model.nodes if n.kind in ("body", "ground")}

    def resolve(ref):
        if ref in paths:
            return ref
        leaf = ref.rsplit("/", 1)[-1]
        if leaf in names:
            return names[leaf]
        raise ModelError(f"marker set names frame '{ref}', which model '{model.name}' does not have", path=path,
                         hint="bodies: " + ", ".join(sorted(model.bodies)))

    def err(msg, hint=None):
        return ModelError(msg, path=path, hint=hint)

    new = [parse_marker(el, resolve, err) for el in (objs if objs is not None else []) if el.tag == "Marker"]
    keep = [m for m in model.markers if m.name not in {n.name for n in new}] if replace else []
    return model.with_markers(keep + new)


def load_osim(path: str | os.PathLike) -> Model:
    """Load the kinematics of an OpenSim 4.x model file (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ModelError("model file not found", path=path)
    root = parse_xml(path, error=ModelError)
    try:
        return _Parser(path, root).parse()
    except RecursionError:
        raise ModelError("frames are chained deeper than Python's recursion limit", path=path) from None
    except ModelError as exc:
        if exc.path is not None:
            raise
        # the element parsers name the component; the file is added here, once
        raise ModelError(exc.message, path=path, line=exc.line, sensor=exc.sensor, hint=exc.hint) from None
