"""Relative heading of two 6D sensors from the acceleration of the joint between them.

Without a magnetometer each sensor's orientation lives in its own earth frame, turned about the vertical by an
unknown angle. Across a joint with fewer than 3 DOF the orientations show it (a knee cannot turn about the
vertical on its own, :func:`imukin.calibration.refine_sensor_headings`); across a 3-DOF joint (hip, lumbar) they
cannot: any relative rotation is a joint angle. The joint centre is one point of both segments, though, so its
acceleration seen by the two sensors agrees (Seel et al. 2012, Laidig et al. 2017 use this for the joint
position; here it also gives the heading):

    R1_t (f1_t + K1_t r1) = Ry(theta) R2_t (f2_t + K2_t r2),     K = [w']x + [w]x [w]x,

f the specific force [m/s^2] and w the angular rate [rad/s] in the sensor frame, R_t the sensor's orientation in
ground (its own heading), r1, r2 [m] the joint centre in each sensor's frame (unknown: a sensor's place on its
segment is not calibrated), theta the heading of sensor 2's earth frame relative to sensor 1's (rotation about
ground Y). For fixed theta the equations are linear in (r1, r2); theta is searched on a grid, then refined.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imukin.errors import InputError

__all__ = ["JointHeading", "joint_centre_heading"]


@dataclass
class JointHeading:
    """theta_rad: rotation about ground Y to apply to sensor 2's data to put it in sensor 1's earth frame;
    r1_m, r2_m (3,): the joint centre in each sensor's frame; residual_m_s2: RMS of the acceleration mismatch
    at the best theta; horizontal_m_s2: RMS horizontal acceleration of the joint centre (the excitation);
    contrast: residual at the worst heading over the best (1: heading not determined); n_frames."""

    theta_rad: float
    r1_m: np.ndarray
    r2_m: np.ndarray
    residual_m_s2: float
    horizontal_m_s2: float
    contrast: float
    n_frames: int


def _skew(w):
    z = np.zeros(w.shape[0])
    return np.stack([np.stack([z, -w[:, 2], w[:, 1]], -1), np.stack([w[:, 2], z, -w[:, 0]], -1),
                     np.stack([-w[:, 1], w[:, 0], z], -1)], axis=1)


def _ry(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _smooth(x, rate_hz, cutoff_hz):
    from scipy.signal import butter, filtfilt
    if x.shape[0] < 30 or cutoff_hz >= 0.5 * rate_hz:
        return x
    b, a = butter(2, cutoff_hz / (0.5 * rate_hz))
    return filtfilt(b, a, x, axis=0)


def joint_centre_heading(R1, gyr1_rad_s, acc1_m_s2, R2, gyr2_rad_s, acc2_m_s2, rate_hz: float, *,
                         joint: str = "joint", cutoff_hz: float = 6.0, min_horizontal_m_s2: float = 0.3
                         ) -> JointHeading:
    """Heading of sensor 2's earth frame relative to sensor 1's from the joint centre's acceleration.

    R1, R2 (N, 3, 3): sensor-to-ground orientations (ground Y up, each in its own heading); gyr (N, 3) rad/s,
    acc (N, 3) m/s^2 in the sensor frames, sampled together at ``rate_hz``; rows with NaN are dropped.
    Raises InputError (naming ``joint``) when the joint centre hardly accelerates horizontally (no movement:
    the heading is not observable) or fewer than 50 frames have data."""
    R1, R2 = np.asarray(R1, float), np.asarray(R2, float)
    g1, a1, g2, a2 = (np.asarray(x, float) for x in (gyr1_rad_s, acc1_m_s2, gyr2_rad_s, acc2_m_s2))
    ok = np.all(np.isfinite(np.concatenate([R1.reshape(-1, 9), R2.reshape(-1, 9), g1, a1, g2, a2], 1)), axis=1)
    if ok.sum() < 50:
        raise InputError(f"joint {joint}: only {int(ok.sum())} frames with orientations, gyroscopes and "
                         "accelerometers of both sensors: too few to find their relative heading")
    R1, R2, g1, a1, g2, a2 = (x[ok] for x in (R1, R2, g1, a1, g2, a2))
    g1, a1, g2, a2 = (_smooth(x, rate_hz, cutoff_hz) for x in (g1, a1, g2, a2))
    K1 = _skew(np.gradient(g1, 1.0 / rate_hz, axis=0)) + _skew(g1) @ _skew(g1)
    K2 = _skew(np.gradient(g2, 1.0 / rate_hz, axis=0)) + _skew(g2) @ _skew(g2)
    A1 = R1 @ K1                                           # (N, 3, 3): ground acceleration per unit r1
    A2 = R2 @ K2
    b1 = np.einsum("nij,nj->ni", R1, a1)                  # sensor origin's specific force in ground
    b2 = np.einsum("nij,nj->ni", R2, a2)

    def fit(theta):
        Ry = _ry(theta)
        M = np.concatenate([A1, -np.einsum("ij,njk->nik", Ry, A2)], axis=2).reshape(-1, 6)
        y = (b2 @ Ry.T - b1).reshape(-1)
        x, *_ = np.linalg.lstsq(M, y, rcond=None)
        return float(np.mean((M @ x - y) ** 2)), x

    grid = np.radians(np.arange(-180.0, 180.0, 5.0))
    cost = np.array([fit(th)[0] for th in grid])
    k = int(np.argmin(cost))
    from scipy.optimize import minimize_scalar
    r = minimize_scalar(lambda th: fit(th)[0], bounds=(grid[k] - np.radians(5), grid[k] + np.radians(5)),
                        method="bounded", options={"xatol": 1e-6})
    theta = float((r.x + np.pi) % (2 * np.pi) - np.pi)
    c, x = fit(theta)
    pj = b1 + np.einsum("nij,j->ni", A1, x[:3])           # joint centre's specific force, sensor 1's frame
    horiz = float(np.sqrt(np.mean(pj[:, 0] ** 2 + pj[:, 2] ** 2)))
    if horiz < min_horizontal_m_s2:
        raise InputError(f"joint {joint}: its centre accelerates only {horiz:.2f} m/s^2 (RMS, horizontal) in the "
                         "window: the relative heading of its two sensors is not observable",
                         hint="walk, or move the segments about the joint, in the window used")
    return JointHeading(theta, x[:3], x[3:], float(np.sqrt(c)), horiz, float(np.sqrt(cost.max() / max(c, 1e-12))),
                        int(ok.sum()))
