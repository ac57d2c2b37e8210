"""Kinematics of OpenSim 4.x .osim models.

``load_osim(path) -> Model`` reads Ground, Bodies, PhysicalOffsetFrames (in
joints, in bodies' ``<components>`` and in the model's component set), every
joint type OpenSim ships for lower-limb work, coordinates (default, range,
clamped, locked) and CoordinateCouplerConstraints. Muscles, geometry, forces,
markers and wrap objects are ignored; anything else that changes kinematics
raises :class:`imukin.ModelError` naming it.

A model is compiled into flat "ops" (fixed transform, rotation about an axis by
f(q_c), translation along an axis by f(q_c)) on a tree of frame nodes, which
both the numpy forward kinematics here and the numba IK kernels walk.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imukin.errors import ModelError
from imukin.model.functions import PiecewisePoly, find_function, _single
from imukin.rotation import body_fixed_xyz

__all__ = ["Model", "Coordinate", "Coupler", "load_osim", "OP_FIXED", "OP_ROT", "OP_TRANS"]

OP_FIXED, OP_ROT, OP_TRANS = 0, 1, 2

#: Joint types whose kinematics imukin reproduces.
SUPPORTED_JOINTS = ("CustomJoint", "PinJoint", "WeldJoint", "BallJoint", "UniversalJoint", "GimbalJoint",
                    "FreeJoint", "SliderJoint", "PlanarJoint")
#: Constraint types that change kinematics and that imukin cannot honour.
KINEMATIC_CONSTRAINTS = ("PointConstraint", "WeldConstraint", "PointOnLineConstraint", "ConstantDistanceConstraint",
                         "RollingOnSurfaceConstraint", "CoordinateCouplerConstraint")


@dataclass
class Coordinate:
    """One generalized coordinate; values in rad (rotational) or m (translational)."""

    name: str
    joint: str
    default: float = 0.0
    range: tuple[float, float] = (-np.inf, np.inf)
    clamped: bool = False
    locked: bool = False
    motion_type: str = "rotational"  # or "translational"


@dataclass
class Coupler:
    """dependent = scale * f(independent) (CoordinateCouplerConstraint)."""

    name: str
    dependent: int
    independent: int
    function: PiecewisePoly
    scale: float = 1.0


@dataclass
class Op:
    kind: int
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    coord: int = -1
    function: PiecewisePoly | None = None


@dataclass
class FrameNode:
    """A physical frame: its parent node (-1 for ground) and the ops from parent to it."""

    name: str
    path: str
    parent: int
    ops: list[Op]
    kind: str  # "ground", "body", "offset"
    body: str  # the body (or "ground") this frame is rigidly attached to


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
    return v


def _bool(el: ET.Element | None, default=False) -> bool:
    t = _txt(el).lower()
    return default if not t else t in ("true", "1", "yes")


class Model:
    """Kinematic tree of an OpenSim model.

    Attributes: ``coordinates`` (list of Coordinate, model order), ``nodes``
    (FrameNode list in topological order; node 0 is ground), ``couplers``,
    ``bodies`` {name: mass_center (3,)}, ``source`` path and parsed XML tree.
    """

    def __init__(self, name: str, coordinates, nodes, couplers, bodies, source=None, tree=None):
        self.name = name
        self.coordinates: list[Coordinate] = coordinates
        self.nodes: list[FrameNode] = nodes
        self.couplers: list[Coupler] = couplers
        self.bodies: dict[str, np.ndarray] = bodies
        self.source = source
        self.tree = tree
        self._coord_index = {c.name: i for i, c in enumerate(coordinates)}
        self._node_index = {}
        for i, n in enumerate(nodes):
            self._node_index.setdefault(n.name, i)
            self._node_index[n.path] = i
        self._compiled = None

    # ------------------------------------------------------------------ lookup
    @property
    def coordinate_names(self) -> list[str]:
        return [c.name for c in self.coordinates]

    def coord_index(self, name: str) -> int:
        try:
            return self._coord_index[name]
        except KeyError:
            raise ModelError(f"model '{self.name}' has no coordinate '{name}'", path=self.source) from None

    def frame_index(self, name: str) -> int:
        try:
            return self._node_index[name]
        except KeyError:
            raise ModelError(f"model '{self.name}' has no frame '{name}'", path=self.source,
                             hint="IMU frames are PhysicalOffsetFrames named <body>_imu; run calibration first") from None

    def has_frame(self, name: str) -> bool:
        return name in self._node_index

    @property
    def default_q(self) -> np.ndarray:
        return self.complete(np.array([c.default for c in self.coordinates]))

    @property
    def dependent(self) -> np.ndarray:
        """Bool mask of coordinates set by a coupler."""
        m = np.zeros(len(self.coordinates), bool)
        for cp in self.couplers:
            m[cp.dependent] = True
        return m

    def complete(self, q: np.ndarray) -> np.ndarray:
        """Set coupled (dependent) coordinates from their independents. q (..., n)."""
        q = np.array(q, dtype=float, copy=True)
        for _ in range(max(1, len(self.couplers))):
            for cp in self.couplers:
                q[..., cp.dependent] = cp.scale * cp.function(q[..., cp.independent])
            if len(self.couplers) <= 1:
                break
        return q

    # -------------------------------------------------------------- kinematics
    def chain_nodes(self, nodes) -> set[int]:
        """The given node indices and all their ancestors up to ground."""
        need: set[int] = set()
        for i in nodes:
            while i >= 0 and i not in need:
                need.add(i)
                i = self.nodes[i].parent
        return need

    def forward_kinematics(self, q: np.ndarray, frames: list[str] | None = None):
        """Poses of frames in ground for coordinates q (N, n) [rad, m].

        Returns (R (N, F, 3, 3), p (N, F, 3)) for ``frames`` (default: all
        nodes, in ``self.nodes`` order). Vectorised over time.
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[-1] != len(self.coordinates):
            raise ModelError(f"q has {q.shape[-1]} columns, the model has {len(self.coordinates)} coordinates")
        N = q.shape[0]
        want = list(range(len(self.nodes))) if frames is None else [self.frame_index(f) for f in frames]
        need = self.chain_nodes(want)
        Rs: dict[int, np.ndarray] = {}
        ps: dict[int, np.ndarray] = {}
        for i in sorted(need):
            node = self.nodes[i]
            if node.parent < 0:
                R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
                p = np.zeros((N, 3))
            else:
                R = Rs[node.parent].copy()
                p = ps[node.parent].copy()
            for op in node.ops:
                if op.kind == OP_FIXED:
                    p = p + R @ op.p
                    R = R @ op.R
                elif op.kind == OP_ROT:
                    ang = op.function(q[:, op.coord])
                    R = R @ _axis_rot(op.axis, ang)
                else:
                    d = op.function(q[:, op.coord])
                    p = p + (R @ op.axis) * d[:, None]
            Rs[i], ps[i] = R, p
        return np.stack([Rs[w] for w in want], axis=1), np.stack([ps[w] for w in want], axis=1)

    def with_sensor_frames(self, frames: dict[str, tuple[str, np.ndarray, np.ndarray]]) -> "Model":
        """A copy with frames {name: (body, R_body_frame (3,3), p_body_frame (3,))} added or replaced
        (in memory, as IMUPlacer adds <body>_imu frames)."""
        import copy
        nodes = list(self.nodes)
        for name, (body, R, p) in frames.items():
            if body not in self.bodies:
                raise ModelError(f"model '{self.name}' has no body '{body}' for frame '{name}'", path=self.source)
            bidx = self._node_index[f"/bodyset/{body}"]
            node = FrameNode(name, f"/bodyset/{body}/{name}", bidx,
                             [Op(OP_FIXED, R=np.asarray(R, float), p=np.asarray(p, float))], "offset", body)
            existing = [i for i, n in enumerate(nodes) if n.name == name and n.kind == "offset"]
            if existing:
                nodes[existing[0]] = node
            else:
                nodes.append(node)
        out = copy.copy(self)
        Model.__init__(out, self.name, self.coordinates, nodes, self.couplers, self.bodies, self.source, self.tree)
        return out

    def compiled(self):
        """Flat arrays for the numba kernels (cached). See :mod:`imukin.ik.kernels`."""
        if self._compiled is None:
            from imukin.model.compiled import compile_model
            self._compiled = compile_model(self)
        return self._compiled

    def __repr__(self):
        return (f"Model({self.name!r}: {len(self.bodies)} bodies, {len(self.coordinates)} coordinates, "
                f"{len(self.nodes)} frames, {len(self.couplers)} couplers)")


def _axis_rot(axis: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """Rodrigues: (N,) angles about unit axis -> (N,3,3)."""
    x, y, z = axis
    c, s = np.cos(ang), np.sin(ang)
    C = 1 - c
    R = np.empty(np.shape(ang) + (3, 3))
    R[..., 0, 0] = c + x * x * C
    R[..., 0, 1] = x * y * C - z * s
    R[..., 0, 2] = x * z * C + y * s
    R[..., 1, 0] = y * x * C + z * s
    R[..., 1, 1] = c + y * y * C
    R[..., 1, 2] = y * z * C - x * s
    R[..., 2, 0] = z * x * C - y * s
    R[..., 2, 1] = z * y * C + x * s
    R[..., 2, 2] = c + z * z * C
    return R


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
        for cp in couplers:  # a coupled coordinate takes its motion type from what it drives
            pass
        nodes = self._build_nodes(joint_info)
        return Model(name, self.coords, nodes, couplers, bodies, source=str(self.path), tree=self.root)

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
                return [Op(OP_FIXED, R=_axis_rot(axis, np.array(val)))]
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


def load_osim(path: str | os.PathLike) -> Model:
    """Load the kinematics of an OpenSim 4.x model file (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ModelError("model file not found", path=path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelError(f"not valid XML ({exc})", path=path, line=getattr(exc, "position", (None,))[0]) from None
    return _Parser(path, root).parse()
