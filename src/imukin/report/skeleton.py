"""The model as a stick figure: bodies as segments from joint to joint, IMUs as small frames, per frame.

Points come from :meth:`imukin.model.Model.forward_kinematics` (ground frame, metres). A body's segment
runs from its origin (its joint with the parent) to each child body's origin; a body without children
(feet, toes, torso, head) ends at twice its mass centre, which puts the end near the segment's far end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Skeleton", "skeleton"]

#: length of the drawn IMU axes [m]
IMU_AXIS_M = 0.06


@dataclass
class Skeleton:
    """points_m (N, P, 3) in ground; segments (S, 2) point-index pairs; joints: indices of body origins;
    imus: names; imu_points: (I, 4) indices of origin, x, y, z axis ends; bodies: body name per origin;
    markers: the model's marker names; marker_points: their point indices (fixed in their frames)."""

    points_m: np.ndarray
    segments: list[tuple[int, int]]
    joints: list[int]
    bodies: list[str]
    imus: list[str]
    imu_points: list[tuple[int, int, int, int]]
    markers: list[str] = field(default_factory=list)
    marker_points: list[int] = field(default_factory=list)


def _parent_body(model, i: int) -> int | None:
    """Node index of the body (or ground) a node hangs from, None for ground itself."""
    j = model.nodes[i].parent
    while j >= 0 and model.nodes[j].kind not in ("body", "ground"):
        j = model.nodes[j].parent
    return j if j >= 0 else None


def skeleton(model, q: np.ndarray) -> Skeleton:
    """Stick-figure points for coordinates q (N, n) [rad, m] of ``model`` (an :class:`imukin.model.Model`);
    its markers too (a marker on a frame the model lacks is left out)."""
    body_idx = [i for i, n in enumerate(model.nodes) if n.kind == "body"]
    imu_idx = [i for i, n in enumerate(model.nodes) if n.kind == "offset" and n.name.endswith("_imu")]
    names = [model.nodes[i].path for i in body_idx + imu_idx]
    paths = {n.path for n in model.nodes}
    markers = [mk for mk in getattr(model, "markers", []) if mk.frame in paths]
    mframes = list(dict.fromkeys(mk.frame for mk in markers))
    R, p = model.forward_kinematics(q, names + mframes)
    nb = len(body_idx)
    pos = {i: k for k, i in enumerate(body_idx)}
    pts = [p[:, k] for k in range(nb)]
    segments: list[tuple[int, int]] = []
    has_child = set()
    for i in body_idx:
        par = _parent_body(model, i)
        if par is not None and par in pos:
            segments.append((pos[par], pos[i]))
            has_child.add(par)
    for i in body_idx:
        if i not in has_child:
            mc = np.asarray(model.bodies.get(model.nodes[i].name, np.zeros(3)), float)
            if np.linalg.norm(mc) > 1e-6:
                k = pos[i]
                pts.append(p[:, k] + R[:, k] @ (2.0 * mc))
                segments.append((k, len(pts) - 1))
    imu_points = []
    for m in range(len(imu_idx)):
        k = nb + m
        base = len(pts)
        pts.append(p[:, k])
        for ax in range(3):
            pts.append(p[:, k] + IMU_AXIS_M * R[:, k, :, ax])
        imu_points.append((base, base + 1, base + 2, base + 3))
    marker_points = []
    for mk in markers:
        k = len(names) + mframes.index(mk.frame)
        marker_points.append(len(pts))
        pts.append(p[:, k] + R[:, k] @ np.asarray(mk.location_m, float))
    return Skeleton(np.stack(pts, axis=1), segments, list(range(nb)), [model.nodes[i].name for i in body_idx],
                    [model.nodes[i].name for i in imu_idx], imu_points, [mk.name for mk in markers], marker_points)
