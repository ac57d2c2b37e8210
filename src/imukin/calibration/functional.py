"""Functional joint axes: the axes of a 1-DOF (hinge) or 2-DOF joint in the frames of the two sensors (or
segments) it connects, found from how the joint moves.

- Hinge, from the two gyroscopes alone (Seel, Schauer, Raisch 2012, IEEE CCA, "Joint axis and position
  estimation from inertial measurement data by exploiting kinematic constraints"): the axis is fixed in both
  frames, so the angular rate off the axis has the same magnitude on both sides, ``|g1 x j1| = |g2 x j2|``.
- Hinge, from orientations: the relative rotation ``R12 = R1^T R2`` keeps the axis, ``j1 = R12 j2`` at every
  sample; the stacked homogeneous system ``[I, -R12(t)] [j1; j2] = 0`` is solved by its smallest singular vector.
- 2-DOF joint (axis ``j1`` fixed in segment 1, axis ``j2`` fixed in segment 2, e.g. a universal joint or the
  ankle's talocrural + subtalar pair), from orientations: the angle between the axes is constant,
  ``j1^T R12(t) j2 = c`` (Laidig, Müller, Seel 2017, the 2-DOF constraint), least squares in spherical
  coordinates started from the rank-1 part of the null space of the centred ``vec(R12)``.

Every result carries a fit residual and the excitation (the range of motion about each axis, degrees); when
the excitation is below ``min_range_deg`` the axis is not determined and :func:`functional_axes` refuses with an
:class:`~imukin.errors.InputError` naming the joint and the movement it needs. Radians and SI inside; the
quality figures are in degrees (display units) as their names say.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError
from imukin.rotation import quat_to_matrix

__all__ = ["FunctionalAxes", "functional_axes"]


@dataclass
class FunctionalAxes:
    """Joint axes found from the movement.

    dof: 1 or 2; axis1: (3,) unit axis in frame 1 (hinge: the hinge axis; 2-DOF: the axis fixed in segment 1);
    axis2: (3,) unit axis in frame 2 (hinge: the same axis seen from frame 2; 2-DOF: the axis fixed in segment 2);
    source: "gyroscope" or "orientation"; residual: RMS fit residual, ``residual_unit`` says of what
    ("rad/s": Seel's ``|g1 x j1| - |g2 x j2|``; "deg": the angle by which the motion leaves the joint's
    constraint); range_deg: range of motion (2nd-98th percentile) about each axis, (dof,);
    axes_angle_deg: 2-DOF only, the fixed angle between the axes; n_used: samples used; notes: caveats;
    axis_sd_deg: from gyroscopes, the axes' uncertainty implied by the fit (residual over determination);
    motion_rms: from gyroscopes, the RMS relative angular rate about the hinge axis [rad/s] (``residual`` is
    judged against it)."""

    dof: int
    axis1: np.ndarray
    axis2: np.ndarray
    source: str
    residual: float
    residual_unit: str
    range_deg: np.ndarray
    n_used: int
    joint: str = "joint"
    axes_angle_deg: float | None = None
    notes: list[str] = field(default_factory=list)
    axis_sd_deg: float | None = None
    motion_rms: float | None = None

    def report_lines(self) -> list[str]:
        f = lambda v: "(" + ", ".join(f"{x:+.4f}" for x in v) + ")"  # noqa: E731
        rng = ", ".join(f"{r:.1f}" for r in self.range_deg)
        out = [f"{self.joint}: {self.dof}-DOF functional axes from {self.source}s ({self.n_used} samples): "
               f"axis 1 {f(self.axis1)} in frame 1, axis 2 {f(self.axis2)} in frame 2; fit residual RMS "
               f"{self.residual:.4g} {self.residual_unit}; range of motion {rng} deg"
               + (f"; axis uncertainty {self.axis_sd_deg:.2g} deg" if self.axis_sd_deg is not None else "")]
        return out + self.notes


def _sph(a: float, b: float) -> np.ndarray:
    return np.array([np.cos(a) * np.cos(b), np.cos(a) * np.sin(b), np.sin(a)])


def _to_sph(v: np.ndarray) -> tuple[float, float]:
    v = v / np.linalg.norm(v)
    return float(np.arcsin(np.clip(v[2], -1, 1))), float(np.arctan2(v[1], v[0]))


def _range_deg(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    if x.size < 2:
        return 0.0
    lo, hi = np.percentile(x, [2, 98])
    return float(np.degrees(hi - lo))


def _azimuth(u: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Azimuth [rad] of vectors u (N,3) about ``axis`` (3,), centred on its circular mean, in (-pi, pi].

    Not unwrapped: a joint angle cannot exceed a turn, while unwrapping adds a turn every time a vector that
    is nearly along the axis (a 2-DOF fit of a joint that is no 2-DOF joint) passes near it; that gave ranges
    of thousands of degrees."""
    a = axis / np.linalg.norm(axis)
    ref = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    ang = np.arctan2(u @ e2, u @ e1)
    w = np.linalg.norm(u - np.outer(u @ a, a), axis=1)   # a vector along the axis has no azimuth: no weight
    mean = np.arctan2(np.nansum(w * np.sin(ang)), np.nansum(w * np.cos(ang)))
    return np.angle(np.exp(1j * (ang - mean)))


def _refuse(joint, dof, ranges, min_range_deg, source, what):
    names = ["axis 1", "axis 2"]
    low = [f"{names[k] if dof == 2 else 'the hinge axis'} moved {r:.1f} deg" for k, r in enumerate(ranges)
           if r < min_range_deg]
    raise InputError(f"joint '{joint}': the movement does not excite its axis ({'; '.join(low)} < "
                     f"{min_range_deg:g} deg, from the {source}s)",
                     hint=f"record the joint moving over at least {min_range_deg:g} deg "
                          + ("about each of its two axes" if dof == 2 else "(flex and extend it)")
                          + "; for gyroscopes, turn the parent segment as well")


def _check_gyro_units(joint, g1, g2):
    """A gyroscope's rate drops near zero whenever its segment pauses; an accelerometer's norm stays near g."""
    for k, g in ((1, g1), (2, g2)):
        nrm = np.linalg.norm(g, axis=1)
        nrm = nrm[np.isfinite(nrm)]
        if nrm.size < 10:
            continue
        p10, med = np.percentile(nrm, [10, 50])
        if p10 > 4.0 and 7.8 < med < 11.8:
            raise InputError(f"joint '{joint}': gyroscope {k} reads {med:.2f} in norm (median), never below "
                             f"{p10:.1f} on 90% of the samples: these look like accelerometer columns (9.81 m/s^2 "
                             "at rest), not angular rates [rad/s]",
                             hint="pass the gyroscope columns (rad/s) as gyr1_rad_s / gyr2_rad_s")


def _hinge_orientations(R12: np.ndarray):
    M = np.concatenate([np.broadcast_to(np.eye(3), R12.shape), -R12], axis=2).reshape(-1, 6)
    _, s, Vt = np.linalg.svd(M, full_matrices=False)
    x = Vt[-1]
    j1, j2 = x[:3], x[3:]
    j1 = j1 / np.linalg.norm(j1)
    j2 = j2 / np.linalg.norm(j2)
    if np.dot(j1, R12.mean(axis=0) @ j2) < 0:   # the same direction of the axis on both sides
        j2 = -j2
    err = np.arccos(np.clip(np.einsum("i,ni->n", j1, R12 @ j2), -1, 1))
    # the hinge angle: rotation of a vector perpendicular to the axis, frame 2 -> frame 1
    perp = np.cross(j2, np.eye(3)[int(np.argmin(np.abs(j2)))])
    theta = _azimuth(R12 @ (perp / np.linalg.norm(perp)), j1)
    return j1, j2, float(np.degrees(np.sqrt(np.mean(err ** 2)))), np.array([_range_deg(theta)])


def _two_dof_orientations(R12: np.ndarray):
    from scipy.optimize import least_squares   # lazy: scipy.optimize is slow to import
    V = R12.reshape(-1, 9)
    Vc = V - V.mean(axis=0)
    _, _, Vt = np.linalg.svd(Vc, full_matrices=False)
    starts = []
    for k in (1, 2, 3):   # the smallest few null-space candidates, rank-1 part of each
        U, s, Wt = np.linalg.svd(Vt[-k].reshape(3, 3))
        starts.append((U[:, 0], Wt[0]))
    starts += [(np.eye(3)[a], np.eye(3)[b]) for a in range(3) for b in range(3) if a != b]

    def res(p):
        j1, j2 = _sph(p[0], p[1]), _sph(p[2], p[3])
        return np.einsum("i,nij,j->n", j1, R12, j2) - p[4]

    best = None
    for a, b in starts:
        p0 = np.array([*_to_sph(a), *_to_sph(b), float(np.mean(np.einsum("i,nij,j->n", a, R12, b)))])
        r = least_squares(res, p0, method="lm")
        # a candidate with both axes parallel through the motion is a degenerate fit: keep the best real one
        if best is None or r.cost < best.cost:
            best = r
    j1, j2 = _sph(*best.x[:2]), _sph(*best.x[2:4])
    c = float(np.clip(best.x[4], -1, 1))
    cosang = np.clip(np.einsum("i,nij,j->n", j1, R12, j2), -1, 1)
    err = np.arccos(cosang) - np.arccos(c)
    r1 = _range_deg(_azimuth(np.einsum("nij,j->ni", R12, j2), j1))               # segment 2 about axis 1
    r2 = _range_deg(_azimuth(np.einsum("nji,j->ni", R12, j1), j2))               # about axis 2, seen in frame 2
    return j1, j2, float(np.degrees(np.sqrt(np.mean(err ** 2)))), np.array([r1, r2]), float(np.degrees(np.arccos(c)))


def _tangent_basis(j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to the unit vector ``j`` and to each other."""
    h = np.eye(3)[int(np.argmin(np.abs(j)))]
    u = np.cross(j, h)
    u /= np.linalg.norm(u)
    return u, np.cross(j, u)


def _hinge_gyroscopes(g1, g2, rate_hz, min_rate_rad_s, max_samples):
    from scipy.optimize import least_squares
    ok = np.all(np.isfinite(g1), axis=1) & np.all(np.isfinite(g2), axis=1)
    use = ok & ((np.linalg.norm(g1, axis=1) > min_rate_rad_s) | (np.linalg.norm(g2, axis=1) > min_rate_rad_s))
    idx = np.flatnonzero(use)
    if idx.size > max_samples:
        idx = idx[np.linspace(0, idx.size - 1, max_samples).astype(int)]
    a, b = g1[idx], g2[idx]

    def res(p):
        return (np.linalg.norm(np.cross(a, _sph(p[0], p[1])), axis=1)
                - np.linalg.norm(np.cross(b, _sph(p[2], p[3])), axis=1))

    best = None
    if idx.size >= 20:
        for p0 in ((1.2, 0, 1.2, 0), (-1.2, 0, 1.2, 0), (0, 0, 0, 0), (0, 1.5, 0, 1.5), (0, 0, 0, 1.5),
                   (0, 1.5, 0, 0), (0.7, 0.7, 0.7, 0.7), (0.7, 2.5, -0.7, 2.5), (1.5, 0, 0, 0), (0, 0, 1.5, 0)):
            r = least_squares(res, np.array(p0, float), method="lm")
            if best is None or r.cost < best.cost:
                best = r
    if best is None:
        return None
    j1, j2 = _sph(*best.x[:2]), _sph(*best.x[2:])
    # relative sign: with the right one, g2.j2 - g1.j1 is the hinge rate and its integral the joint angle, which
    # stays within the joint's range; with the wrong one the integral also gathers twice segment 1's turning
    # about the axis. Pick the smaller range (equal only when segment 1 does not turn about the axis, and then
    # either sign gives the same motion)
    th_m = np.cumsum(g2[ok] @ j2 - g1[ok] @ j1) / rate_hz
    th_p = np.cumsum(-g2[ok] @ j2 - g1[ok] @ j1) / rate_hz
    if _range_deg(th_p) < _range_deg(th_m):
        j2 = -j2
        th_m = th_p
    theta = th_m
    # determination: smallest singular value of the residual's Jacobian per sample [rad/s per rad], taken with
    # respect to tilts of each axis in its tangent plane: the spherical coordinates' own Jacobian is singular
    # at their poles (an axis along a sensor's z), which is no property of the movement
    cols = []
    for g, j, sign in ((a, j1, 1.0), (b, j2, -1.0)):
        c = np.cross(g, j)
        n = np.maximum(np.linalg.norm(c, axis=1), 1e-12)
        for t in _tangent_basis(j):
            cols.append(sign * np.einsum("ij,ij->i", c, np.cross(g, t)) / n)
    J = np.stack(cols, axis=1)
    sv = np.linalg.svd(J / np.sqrt(len(idx)), compute_uv=False)
    hinge_rms = float(np.sqrt(np.mean((b @ j2 - a @ j1) ** 2)))   # the relative rate about the axis [rad/s]
    return (j1, j2, float(np.sqrt(np.mean(best.fun ** 2))), np.array([_range_deg(theta)]), int(idx.size),
            float(sv[-1]), hinge_rms)


def functional_axes(*, gyr1_rad_s=None, gyr2_rad_s=None, rate_hz: float | None = None, q1=None, q2=None,
                    dof: int = 1, joint: str = "joint", min_range_deg: float = 10.0, min_rate_rad_s: float = 0.05,
                    min_determination_rad_s: float = 0.01, max_axis_sd_deg: float = 2.0, hint1=None, hint2=None,
                    max_samples: int = 5000, max_residual_ratio: float = 0.3,
                    max_residual_deg: float = 5.0) -> FunctionalAxes:
    """The axes of a 1-DOF (``dof=1``) or 2-DOF (``dof=2``) joint between frames 1 and 2.

    Give either the gyroscopes ``gyr1_rad_s``, ``gyr2_rad_s`` (N, 3) [rad/s], each in its own sensor frame, bias
    removed, with ``rate_hz`` (hinge only), or the orientations ``q1``, ``q2`` (N, 4) scalar-first quaternions
    (frame to a common world; (N, 3, 3) matrices also accepted). The orientations of two 6D filters may have
    different headings: a hinge's axes from orientations then need the heading fixed first; the gyroscope
    estimate does not.

    Refuses (InputError naming ``joint``) when the range of motion about an axis is below ``min_range_deg``
    or, from gyroscopes, when the axes are not determined (the smallest singular value of Seel's residual
    Jacobian per sample, with respect to tilts of either axis, below ``min_determination_rad_s``, or the axis
    uncertainty it implies, ``residual / (determination sqrt(n))``, above ``max_axis_sd_deg``: segment 1 must
    turn too).

    Refuses too when the motion does not fit the joint model (a 2- or 3-DOF joint given as a hinge, a 3-DOF
    joint given as 2-DOF): from gyroscopes when Seel's residual RMS exceeds ``max_residual_ratio`` times the RMS
    relative rate about the fitted axis (``motion_rms``); from orientations when the residual exceeds
    ``max_residual_deg`` (docs/calibration.md says why these values). ``inf`` turns either check off.
    Gyroscopes whose rate never drops below 4 rad/s with a median near 9.81 are refused as accelerometer
    columns. ``hint1`` / ``hint2``
    ((3,)): the sign of each axis is chosen so that its dot product with the hint is positive."""
    if dof not in (1, 2):
        raise InputError(f"functional_axes: dof must be 1 or 2, not {dof!r} (a 3-DOF joint has no fixed axis)")
    have_g = gyr1_rad_s is not None or gyr2_rad_s is not None
    have_q = q1 is not None or q2 is not None
    if have_g == have_q:
        raise InputError("functional_axes: give either both gyroscopes (gyr1_rad_s, gyr2_rad_s) or both "
                         "orientations (q1, q2)")
    notes = []
    if have_q:
        if q1 is None or q2 is None:
            raise InputError(f"joint '{joint}': functional_axes needs the orientations of both segments")
        R1, R2 = (np.asarray(q, float) for q in (q1, q2))
        R1 = quat_to_matrix(R1) if R1.shape[-1] == 4 else R1
        R2 = quat_to_matrix(R2) if R2.shape[-1] == 4 else R2
        if R1.shape != R2.shape or R1.ndim != 3:
            raise InputError(f"joint '{joint}': orientations must both be (N, 4) or (N, 3, 3), got "
                             f"{np.shape(q1)} and {np.shape(q2)}")
        ok = np.all(np.isfinite(R1), axis=(1, 2)) & np.all(np.isfinite(R2), axis=(1, 2))
        if ok.sum() < 10:
            raise InputError(f"joint '{joint}': only {int(ok.sum())} samples with both orientations",
                             hint="give a stretch of movement where both sensors have data")
        R12 = np.einsum("nji,njk->nik", R1[ok], R2[ok])
        if R12.shape[0] > max_samples:
            R12 = R12[np.linspace(0, R12.shape[0] - 1, max_samples).astype(int)]
        if dof == 1:
            j1, j2, resid, rng = _hinge_orientations(R12)
            angle = None
        else:
            j1, j2, resid, rng, angle = _two_dof_orientations(R12)
        n = R12.shape[0]
        out = FunctionalAxes(dof, j1, j2, "orientation", resid, "deg", rng, n, joint, angle, notes)
        if np.any(out.range_deg < min_range_deg):
            _refuse(joint, dof, list(out.range_deg), min_range_deg, out.source, "")
        if resid > max_residual_deg:
            model = "a hinge" if dof == 1 else "a 2-DOF joint (two fixed axes)"
            raise InputError(f"joint '{joint}': the motion does not fit {model}: the relative orientation leaves "
                             f"the {dof}-DOF constraint by {resid:.3g} deg RMS (limit {max_residual_deg:g} deg, "
                             "more than sensor orientation errors and soft tissue explain); "
                             + ("is it a 2- or 3-DOF joint?" if dof == 1 else "is it a 3-DOF joint?"),
                             hint=("try dof=2; " if dof == 1 else "") + "a 3-DOF joint has no fixed axis "
                                  "(max_residual_deg=inf keeps the fit anyway)")
    else:
        if dof != 1:
            raise InputError(f"joint '{joint}': the two axes of a 2-DOF joint need orientations (q1, q2); "
                             "gyroscopes alone give a hinge's axis only",
                             hint="fuse the IMUs first (imukin fuse) and pass the orientations")
        if gyr1_rad_s is None or gyr2_rad_s is None:
            raise InputError(f"joint '{joint}': functional_axes needs the gyroscopes of both segments")
        g1, g2 = np.asarray(gyr1_rad_s, float), np.asarray(gyr2_rad_s, float)
        if g1.ndim != 2 or g1.shape[1] != 3 or g1.shape != g2.shape:
            raise InputError(f"joint '{joint}': gyroscopes must both be (N, 3) [rad/s], got {g1.shape} and {g2.shape}")
        if rate_hz is None or not rate_hz > 0:
            raise InputError(f"joint '{joint}': give rate_hz with gyroscopes (the range of motion is integrated)")
        if np.nanmax(np.abs(np.concatenate([g1, g2]))) > 60.0:
            raise InputError(f"joint '{joint}': gyroscope rates above 60 rad/s: are they in deg/s?",
                             hint="pass rad/s (np.radians)")
        _check_gyro_units(joint, g1, g2)
        r = _hinge_gyroscopes(g1, g2, float(rate_hz), min_rate_rad_s, max_samples)
        if r is None:
            _refuse(joint, 1, [0.0], min_range_deg, "gyroscope", "")
        j1, j2, resid, rng, n, det, motion = r
        out = FunctionalAxes(1, j1, j2, "gyroscope", resid, "rad/s", rng, n, joint, None, notes, motion_rms=motion)
        if rng[0] < min_range_deg:
            _refuse(joint, 1, list(rng), min_range_deg, "gyroscope", "")
        if resid > max_residual_ratio * motion:   # judged before the determination: a misfit makes that moot
            raise InputError(f"joint '{joint}': the motion does not fit a hinge: gyroscope residual {resid:.3g} rad/s "
                             f"RMS against {motion:.3g} rad/s relative motion about the fitted axis (ratio "
                             f"{resid / motion:.2f} > {max_residual_ratio:g}: the segments also turn relative to "
                             "each other about other axes); is it a 2- or 3-DOF joint?",
                             hint="for a 2-DOF joint pass the orientations with dof=2; a 3-DOF joint has no fixed "
                                  "axis (max_residual_ratio=inf keeps the fit anyway)")
        sd_deg = float(np.degrees(resid / (det * np.sqrt(n)))) if det > 0 else float("inf")
        if (det < min_determination_rad_s or sd_deg > max_axis_sd_deg) and rng[0] >= min_range_deg:
            raise InputError(f"joint '{joint}': the gyroscopes do not determine the hinge axis in both frames "
                             f"(determination {det:.3f} rad/s, limit {min_determination_rad_s:g}; axis uncertainty "
                             f"{sd_deg:.2g} deg, limit {max_axis_sd_deg:g}): one segment only turns about the hinge",
                             hint="move the joint while also turning the parent segment in other directions "
                                  "(Seel et al. 2012)")
        out.axis_sd_deg = sd_deg
        notes.append("gyroscopes give each axis up to its sign: hint1/hint2 fix it" if hint1 is None else "")
        out.notes = [x for x in notes if x]
    if np.any(out.range_deg < min_range_deg):
        _refuse(joint, dof, list(out.range_deg), min_range_deg, out.source, "")
    if dof == 1 and (hint1 is None or hint2 is None):   # one axis from both sides: flip both together
        h, j = (hint1, out.axis1) if hint1 is not None else (hint2, out.axis2)
        if h is not None and float(np.dot(j, h)) < 0:
            out.axis1, out.axis2 = -out.axis1, -out.axis2
    else:
        for j, h in ((out.axis1, hint1), (out.axis2, hint2)):
            if h is not None and float(np.dot(j, h)) < 0:
                j *= -1.0
    return out
