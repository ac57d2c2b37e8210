"""The building blocks of a kinematic tree: coordinates, couplers, frame nodes and their ops.

A model is flattened into "ops" (``OP_FIXED`` transform, ``OP_ROT`` rotation about an
axis by f(q_c), ``OP_TRANS`` translation along an axis by f(q_c)) on a tree of frame
nodes, which both the numpy forward kinematics (:mod:`imukin.model.tree`) and the numba
IK kernels (:mod:`imukin.model.compiled`, :mod:`imukin.ik.kernels`) walk.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imukin.model.functions import PiecewisePoly

__all__ = ["OP_FIXED", "OP_ROT", "OP_TRANS", "Coordinate", "Coupler", "Op", "FrameNode", "Marker"]

OP_FIXED, OP_ROT, OP_TRANS = 0, 1, 2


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
    # OpenSim's Coordinate::MotionType ("rotational", "translational", "coupled", "undefined"); only
    # "rotational" columns are converted from degrees by OpenSim's Storage (see osim.custom_joint_motion_types)
    opensim_motion_type: str = ""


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


@dataclass
class Marker:
    """A model marker: fixed at ``location_m`` (3,) [m] in frame ``frame`` (a frame path such as
    ``/bodyset/pelvis``); ``fixed`` is OpenSim's flag for MarkerPlacer (True: the placer may not move it)."""

    name: str
    frame: str
    location_m: np.ndarray
    fixed: bool = False
