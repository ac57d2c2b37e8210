"""The kinematic tree of an OpenSim model (:class:`Model`): lookup, forward kinematics, compiled form.

Built by :func:`imukin.model.load_osim` (the XML parser, :mod:`imukin.model.osim`).
"""

from __future__ import annotations

import numpy as np

from imukin.errors import ModelError
from imukin.model.compiled import compile_model
from imukin.model.elements import OP_FIXED, OP_ROT, Coordinate, Coupler, FrameNode, Marker, Op
from imukin.rotation import axis_rotation

__all__ = ["Model"]


class Model:
    """Kinematic tree of an OpenSim model.

    Attributes: ``coordinates`` (list of Coordinate, model order), ``nodes``
    (FrameNode list in topological order; node 0 is ground), ``couplers``,
    ``bodies`` {name: mass_center (3,)}, ``markers`` (list of Marker, file order), ``source``
    path and parsed XML tree.
    """

    def __init__(self, name: str, coordinates, nodes, couplers, bodies, source=None, tree=None, markers=()):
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
        self.markers: list[Marker] = list(markers)
        self._marker_index = {m.name: i for i, m in enumerate(self.markers)}
        for m in self.markers:
            if m.frame not in self._node_index:
                raise ModelError(f"marker '{m.name}' is on frame '{m.frame}', which model '{name}' does not have",
                                 path=source)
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

    @property
    def marker_names(self) -> list[str]:
        return [m.name for m in self.markers]

    def marker(self, name: str) -> Marker:
        try:
            return self.markers[self._marker_index[name]]
        except KeyError:
            from imukin.errors import names_hint
            raise ModelError(f"model '{self.name}' has no marker '{name}'", path=self.source,
                             hint=names_hint(name, self.marker_names, owner="the model")) from None

    def marker_frame(self, name: str) -> int:
        """Node index of the frame a marker is fixed in."""
        return self._node_index[self.marker(name).frame]

    def marker_positions(self, q: np.ndarray, names: list[str] | None = None) -> np.ndarray:
        """Markers in ground [m], (N, K, 3), for coordinates q (N, n) [rad, m] (default: all markers)."""
        names = self.marker_names if names is None else list(names)
        mk = [self.marker(n) for n in names]
        frames = sorted({m.frame for m in mk})
        R, p = self.forward_kinematics(q, frames)
        col = {f: i for i, f in enumerate(frames)}
        out = np.empty((R.shape[0], len(mk), 3))
        for k, m in enumerate(mk):
            j = col[m.frame]
            out[:, k] = p[:, j] + R[:, j] @ m.location_m
        return out

    def with_markers(self, markers) -> "Model":
        """A copy with ``markers`` (list of Marker) in place of the model's."""
        import copy
        out = copy.copy(self)
        Model.__init__(out, self.name, self.coordinates, self.nodes, self.couplers, self.bodies, self.source,
                       self.tree, markers=markers)
        return out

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
                    R = R @ axis_rotation(op.axis, ang)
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
        Model.__init__(out, self.name, self.coordinates, nodes, self.couplers, self.bodies, self.source, self.tree,
                       markers=self.markers)
        return out

    def compiled(self):
        """Flat arrays for the numba kernels (cached). See :mod:`imukin.ik.kernels`."""
        if self._compiled is None:
            self._compiled = compile_model(self)
        return self._compiled

    def __repr__(self):
        return (f"Model({self.name!r}: {len(self.bodies)} bodies, {len(self.coordinates)} coordinates, "
                f"{len(self.nodes)} frames, {len(self.couplers)} couplers)")
