"""Rotation helpers on time-major arrays.

Quaternions are scalar-first ``[w, x, y, z]``, shape (..., 4); rotation
matrices (..., 3, 3); rotation vectors (..., 3) in radians. A quaternion ``q``
here always means "frame-to-reference": ``v_ref = R(q) @ v_frame``.
Conversions go through scipy's ``Rotation`` where it is not a hot loop.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "quat_mul", "quat_conj", "quat_normalize", "quat_to_matrix", "matrix_to_quat",
    "quat_angle", "rotation_angle", "quat_continuous", "space_fixed_xyz", "body_fixed_xyz",
    "matrix_to_body_fixed_xyz", "axis_angle_matrix",
]


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p * q, broadcasting over leading axes. (...,4) -> (...,4)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion). (...,4) -> (...,4)."""
    q = np.array(q, dtype=float, copy=True)
    q[..., 1:] *= -1.0
    return q


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions; NaN rows stay NaN. (...,4) -> (...,4)."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(...,4) unit quaternions -> (...,3,3) rotation matrices (NaN propagates)."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(...,3,3) rotation matrices -> (...,4) quaternions with w >= 0; NaN rows stay NaN."""
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    flat = R.reshape(-1, 3, 3)
    out = np.full((flat.shape[0], 4), np.nan)
    ok = np.all(np.isfinite(flat), axis=(1, 2))
    if ok.any():
        out[ok] = Rotation.from_matrix(flat[ok]).as_quat(scalar_first=True, canonical=True)
    return out.reshape(shape + (4,))


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle [rad] in [0, pi] of unit quaternions (...,4) -> (...)."""
    q = np.asarray(q, dtype=float)
    v = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(v, np.abs(q[..., 0]))


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle [rad] of (...,3,3) matrices, accurate near 0 and pi."""
    return quat_angle(matrix_to_quat(R))


def quat_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so consecutive quaternions have positive dot product."""
    q = np.array(q, dtype=float, copy=True)
    if q.shape[0] < 2:
        return q
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = np.cumsum(np.where(np.nan_to_num(dots, nan=1.0) < 0, 1, 0)) % 2
    q[1:][flips == 1] *= -1.0
    return q


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about a fixed unit ``axis`` (3,) by ``angle`` (...,) rad -> (...,3,3)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    angle = np.asarray(angle, dtype=float)
    return Rotation.from_rotvec(angle.reshape(-1, 1) * axis).as_matrix().reshape(angle.shape + (3, 3))


def space_fixed_xyz(angles_rad) -> np.ndarray:
    """OpenSim's space-fixed X-Y-Z sequence (``sensor_to_opensim_rotations``): Rz @ Ry @ Rx."""
    return Rotation.from_euler("xyz", np.asarray(angles_rad, dtype=float)).as_matrix()


def body_fixed_xyz(angles_rad) -> np.ndarray:
    """OpenSim's body-fixed X-Y-Z sequence (PhysicalOffsetFrame ``orientation``): Rx @ Ry @ Rz."""
    return Rotation.from_euler("XYZ", np.asarray(angles_rad, dtype=float)).as_matrix()


def matrix_to_body_fixed_xyz(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`body_fixed_xyz` (radians)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: any split is valid
        return Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler("XYZ")
