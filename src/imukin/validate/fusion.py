"""Orientation-estimation errors as defined by the BROAD benchmark.

    D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD - A Benchmark for Robust Inertial Orientation
    Estimation", Data 6(7):72, 2021, doi:10.3390/data6070072.

BROAD gives the optical reference ``opt_quat`` already aligned with the IMU: the marker frame coincides
with the IMU sensor frame and the reference frame is ENU (magnetic north), the frame 9D filters such as
VQF estimate in. So no alignment is estimated for 9D estimates (VQF 9D on the BROAD trials comes out at
BROAD's published error level without one, which confirms it). Per sample, the error quaternion in the
earth frame is

    q_err = q_est * conj(q_ref)

split into a rotation about the vertical (heading) and about a horizontal axis (inclination):

    total       = 2 acos |w|
    heading     = 2 atan |z / w|
    inclination = 2 acos sqrt(w^2 + z^2)

(``q_err = q_z(heading) * q_horizontal(inclination)``, so total, heading and inclination are
consistent.) Each is reduced to an RMSE over the samples with ``movement == 1``; samples where the
optical reference is NaN (lost track) are skipped. A 6D (magnetometer-free) estimate has an arbitrary
heading; with ``remove_heading=True`` one constant heading offset per trial, the circular mean of the
signed heading error over the evaluated samples, is removed first (BROAD's treatment of 6D methods).
The benchmark's summary is the mean of the per-trial RMSEs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from imukin.errors import InputError

__all__ = ["OrientationErrors", "orientation_errors", "heading_rotate"]


@dataclass
class OrientationErrors:
    """Per-trial RMSEs (degrees) and the per-sample errors they come from.

    The per-sample arrays have one entry per input sample and are NaN where a sample was not
    evaluated (``movement == 0`` or reference NaN).
    """

    total_deg: float
    heading_deg: float
    inclination_deg: float
    total: np.ndarray          #: (N,) total error, deg
    heading: np.ndarray        #: (N,) heading error magnitude, deg
    inclination: np.ndarray    #: (N,) inclination error, deg
    mask: np.ndarray           #: (N,) bool, evaluated samples
    heading_offset_deg: float  #: the constant heading removed (0 unless remove_heading)
    n_samples: int             #: number of evaluated samples
    heading_mean_deg: float = 0.0  #: circular mean of the signed heading error before any removal


def _quats(name, q):
    a = np.asarray(q, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4:
        raise InputError(f"{name} must have shape (N, 4) (scalar-first quaternions), got {a.shape}")
    return a


def heading_rotate(q: np.ndarray, angle_rad: float) -> np.ndarray:
    """``q_z(angle) * q``: rotates (N,4) sensor-to-earth quaternions about the earth's vertical."""
    c, s = math.cos(angle_rad / 2), math.sin(angle_rad / 2)
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=-1)


def _qmul(p, q):
    pw, px, py, pz = p.T
    qw, qx, qy, qz = q.T
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=1)


def orientation_errors(q_est, q_ref, movement=None, remove_heading: bool = False) -> OrientationErrors:
    """BROAD's orientation errors of ``q_est`` against ``q_ref`` (both (N,4) sensor-to-earth, [w,x,y,z]).

    ``movement``: (N,) or (N,1) flags, samples with a nonzero flag are evaluated (default: all).
    Reference rows with NaN are skipped; NaN rows in ``q_est`` are not (they make the RMSE NaN, a
    failed estimate should not pass unnoticed). ``remove_heading`` removes one constant heading offset
    (circular mean of the signed heading error) before the errors are taken, for 6D estimates.
    See the module docstring for the definition (Laidig et al. 2021, BROAD).
    """
    qe = _quats("q_est", q_est)
    qr = _quats("q_ref", q_ref)
    if qe.shape[0] != qr.shape[0]:
        raise InputError(f"q_est and q_ref must have the same number of samples, got {qe.shape[0]} and {qr.shape[0]}")
    N = qe.shape[0]
    if movement is None:
        mv = np.ones(N, dtype=bool)
    else:
        mv = np.asarray(movement)
        if mv.ndim == 2 and mv.shape[1] == 1:
            mv = mv[:, 0]
        if mv.shape != (N,):
            raise InputError(f"movement must have shape (N,) or (N, 1) with N = {N}, got {np.shape(movement)}")
        mv = mv.astype(bool)
    mask = mv & np.isfinite(qr).all(axis=1)
    n = int(mask.sum())
    if n == 0:
        raise InputError("no samples to evaluate (movement all zero or reference all NaN)")
    e = np.full((N, 4), np.nan)
    qr_m = qr[mask] / np.linalg.norm(qr[mask], axis=1, keepdims=True)
    qe_m = qe[mask]
    with np.errstate(invalid="ignore", divide="ignore"):
        qe_m = qe_m / np.linalg.norm(qe_m, axis=1, keepdims=True)
    em = _qmul(qe_m, qr_m * np.array([1.0, -1.0, -1.0, -1.0]))
    h = 2.0 * np.arctan2(em[:, 3], em[:, 0])
    ok = np.isfinite(h)
    mean_h = float(np.arctan2(np.sin(h[ok]).mean(), np.cos(h[ok]).mean())) if ok.any() else math.nan
    offset = 0.0
    if remove_heading and ok.any():
        offset = mean_h
        em = heading_rotate(em, -offset)
    e[mask] = em
    w = np.abs(e[:, 0])
    z = np.abs(e[:, 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.degrees(2.0 * np.arccos(np.minimum(w, 1.0)))
        heading = np.degrees(2.0 * np.arctan2(z, w))
        inclination = np.degrees(2.0 * np.arccos(np.minimum(np.sqrt(w * w + z * z), 1.0)))

    def rms(x):
        return float(np.sqrt(np.mean(x[mask] ** 2)))

    return OrientationErrors(total_deg=rms(total), heading_deg=rms(heading), inclination_deg=rms(inclination),
                             total=total, heading=heading, inclination=inclination, mask=mask,
                             heading_offset_deg=math.degrees(offset), n_samples=n,
                             heading_mean_deg=math.degrees(mean_h))
