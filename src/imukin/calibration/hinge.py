"""Calibration of a hinge joint between two IMUs from their own data.

- :func:`hinge_axes`: the joint axis in both sensor frames from the gyroscopes alone (Seel, Schauer, Raisch
  2012, "Joint axis and position estimation from inertial measurement data by exploiting kinematic
  constraints", IEEE CCA: the axis is fixed in both frames, so the angular rate off the axis has the same
  magnitude on both sides, ``|g1 x j1| = |g2 x j2|``).
- :func:`hinge_heading`: the heading offset between two 6D orientation estimates (each in its own earth frame,
  z up, arbitrary heading) that puts the joint axis seen from both sides in one direction: a hinge fixes the
  relative heading of the two segments whenever its axis is not vertical.
- :func:`two_vector_rotation`: the rotation taking one vector exactly onto another and a second one as close as
  it can (TRIAD); the sensor-to-segment rotation from the joint axis and gravity in both frames.

Radians and SI throughout; quaternions scalar-first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imukin.errors import InputError
from imukin.rotation import quat_to_matrix

__all__ = ["HingeAxes", "hinge_axes", "hinge_heading", "two_vector_rotation"]


@dataclass(frozen=True)
class HingeAxes:
    """Joint axis (unit, (3,)) in the frame of sensor 1 and of sensor 2; ``rms_rad_s``: RMS of the Seel residual
    ``|g1 x j1| - |g2 x j2|`` over the samples used; ``n_used``: samples with enough angular rate."""

    j1: np.ndarray
    j2: np.ndarray
    rms_rad_s: float
    n_used: int


def _sph(a: float, b: float) -> np.ndarray:
    return np.array([np.cos(a) * np.cos(b), np.cos(a) * np.sin(b), np.sin(a)])


def hinge_axes(gyr1_rad_s, gyr2_rad_s, *, min_rate_rad_s: float = 0.05, hint1=None, hint2=None,
               max_samples: int = 4000) -> HingeAxes:
    """Joint axis of a hinge in both sensor frames from the gyroscopes (N, 3) [rad/s] (bias removed).

    Least squares on the samples where either rate exceeds ``min_rate_rad_s``, axes in spherical coordinates,
    several starts (the cost has symmetric minima). Each axis is determined up to its sign only: ``hint1`` /
    ``hint2`` ((3,), sensor frame) pick the sign whose dot product with the hint is positive (without a hint the
    sign is the optimiser's). ``max_samples``: evenly thinned to at most this many samples (speed)."""
    from scipy.optimize import least_squares   # lazy: scipy.optimize is slow to import
    g1 = np.asarray(gyr1_rad_s, float)
    g2 = np.asarray(gyr2_rad_s, float)
    if g1.ndim != 2 or g1.shape[1] != 3 or g1.shape != g2.shape:
        raise InputError(f"hinge_axes: gyroscopes must both be (N, 3), got {g1.shape} and {g2.shape}")
    use = (np.linalg.norm(g1, axis=1) > min_rate_rad_s) | (np.linalg.norm(g2, axis=1) > min_rate_rad_s)
    use &= np.all(np.isfinite(g1), axis=1) & np.all(np.isfinite(g2), axis=1)
    idx = np.flatnonzero(use)
    if idx.size < 50:
        raise InputError(f"hinge_axes: only {idx.size} samples rotate faster than {min_rate_rad_s:g} rad/s; "
                         "the joint axis needs movement of the joint", hint="record the joint moving")
    if idx.size > max_samples:
        idx = idx[np.linspace(0, idx.size - 1, max_samples).astype(int)]
    a, b = g1[idx], g2[idx]

    def res(p):
        return np.linalg.norm(np.cross(a, _sph(p[0], p[1])), axis=1) - np.linalg.norm(np.cross(b, _sph(p[2], p[3])),
                                                                                    axis=1)
    best = None
    for p0 in ((1.2, 0, 1.2, 0), (-1.2, 0, 1.2, 0), (0, 0, 0, 0), (0, 1.5, 0, 1.5), (0, 0, 0, 1.5), (0, 1.5, 0, 0),
               (0.7, 0.7, 0.7, 0.7), (0.7, 2.5, -0.7, 2.5)):
        r = least_squares(res, np.array(p0, float), method="lm")
        if best is None or r.cost < best.cost:
            best = r
    j1, j2 = _sph(*best.x[:2]), _sph(*best.x[2:])
    for j, h in ((j1, hint1), (j2, hint2)):
        if h is not None and float(np.dot(j, h)) < 0:
            j *= -1.0
    return HingeAxes(j1, j2, float(np.sqrt(np.mean(best.fun ** 2))), int(idx.size))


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
