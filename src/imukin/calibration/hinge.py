"""Calibration of a hinge joint between two IMUs from their own data.

(The joint axis itself, from gyroscopes or orientations: :func:`imukin.calibration.functional_axes`.)
- :func:`hinge_heading`: the heading offset between two 6D orientation estimates (each in its own earth frame,
  z up, arbitrary heading) that puts the joint axis seen from both sides in one direction: a hinge fixes the
  relative heading of the two segments whenever its axis is not vertical.
- :func:`two_vector_rotation`: the rotation taking one vector exactly onto another and a second one as close as
  it can (TRIAD); the sensor-to-segment rotation from the joint axis and gravity in both frames.

Radians and SI throughout; quaternions scalar-first.
"""

from __future__ import annotations

import numpy as np

from imukin.errors import InputError
from imukin.rotation import quat_to_matrix

__all__ = ["hinge_heading", "two_vector_rotation"]


def hinge_heading(quat1, quat2, j1, j2, *, rate_hz: float, window_s: float) -> np.ndarray:
    """Heading offset delta (N,) [rad] about the vertical (z) of earth frame 1 that aligns the joint axis: with
    ``R1``, ``R2`` the sensor-to-earth rotations of ``quat1``/``quat2`` (N, 4), ``Rz(delta) R2 j2 = R1 j1`` in the
    horizontal plane, each direction weighted by its horizontal length (a vertical axis carries no heading), and
    averaged over a centred window of ``window_s`` seconds (the two 6D headings drift apart slowly; a relative
    heading error tilts the hinge axis and leaves the hinge angle unchanged to first order). ``Rz(delta) R2``
    is sensor 2 in earth frame 1."""
    from scipy.ndimage import uniform_filter1d
    a1 = quat_to_matrix(np.asarray(quat1, float)) @ np.asarray(j1, float)
    a2 = quat_to_matrix(np.asarray(quat2, float)) @ np.asarray(j2, float)
    c = a2[:, 0] * a1[:, 0] + a2[:, 1] * a1[:, 1]
    s = a2[:, 0] * a1[:, 1] - a2[:, 1] * a1[:, 0]
    n = max(1, int(round(window_s * rate_hz)))
    if n > 1:
        c = uniform_filter1d(c, n, mode="nearest")
        s = uniform_filter1d(s, n, mode="nearest")
    return np.arctan2(s, c)


def two_vector_rotation(a_from, b_from, a_to, b_to) -> np.ndarray:
    """Rotation matrix R (3, 3) with ``R a_from = a_to`` exactly (directions) and ``R b_from`` as close to ``b_to``
    as that allows (TRIAD). Raises when ``a`` and ``b`` are parallel on either side."""
    def frame(a, b):
        a = np.asarray(a, float) / np.linalg.norm(a)
        c = np.cross(a, np.asarray(b, float))
        nc = np.linalg.norm(c)
        if nc < 1e-6 * np.linalg.norm(b):
            raise InputError("two_vector_rotation: the two directions are parallel; the rotation about them is "
                             "undetermined")
        c = c / nc
        return np.column_stack([a, c, np.cross(a, c)])
    return frame(a_to, b_to) @ frame(a_from, b_from).T
