"""Sensor mountings refined from the movement (functional calibration on the whole model).

A static calibration takes each sensor's rotation in its body from one pose; when the subject was not in the
model's default pose (a knee a few degrees flexed, a foot turned out) every sensor carries a constant error
``R_BS_true = R_BS exp([d_s])``. Joints with fewer than 3 rotational DOF make part of it visible: a knee cannot
move about the axes it lacks, so the IK residual over a movement is smallest when the off-axis parts of the
femur's and the tibia's errors are removed. :func:`refine_mountings` estimates ``d_s`` for every sensor jointly:

    min_d  mean_t min_q_t sum_s w_s |log(R_model_s(q_t, d_s)^T R_meas_ts)|^2 / W  +  mu sum_s |d_s|^2,

by Gauss-Newton on the reduced problem (variable projection: each frame's pose is solved exactly by
:class:`~imukin.ik.OrientationIK` with the model's ranges; the pose is eliminated from the normal equations by
its Schur complement, frame by frame; a coordinate on a bound counts as free there, so a bound never makes a
direction look observed). The reduced information matrix says what the
movement observes: its eigen-directions below ``min_information`` (rotation about a hinge's own axis, every
rotation of a sensor joined to the others only by 3-DOF joints, the global heading, which is not a mounting
parameter at all) are not moved, so they keep the static estimate exactly; ``mu`` (from ``prior_deg``) damps the
weakly observed rest.

Bias guard (``bias_margin``): on fused data the orientation errors of the filter are not white but repeat with
the gait phase (VQF 9D, simulated ``mems-industrial`` walking, perfect pose: the plain estimate turns femur and
tibia by 1.3 deg, hip rotation RMSE 0.21 -> 1.08 deg; both halves of the window give the same turn within 0.1 deg,
so no split-window test exposes it). A residual of time-correlated RMS ``sig_s`` on sensor ``s`` can bias the
estimate along an eigen-direction ``k`` of the reduced information (eigenvalue ``lam_k``, share ``c_sk`` of sensor
``s``) by up to ``sum_s sqrt(c_sk) sig_s / sqrt(lam_k)`` (Cauchy-Schwarz). ``sig_s`` is taken from the residual left
at the least-squares solution minus its white part (from frame-to-frame differences). A direction is refined
only when its estimate exceeds ``bias_margin`` times that bound; otherwise it keeps the static value, and the
record says how many directions were kept and the residual level that decided it.

Guards: joints (sensor to sensor, fewer than 3 DOF) whose coordinates move less than ``min_range_deg`` in the
window are named in a warning with the movement they need, and their sensors are not refined on them; with no
excited joint, or sensors missing from most of the window, the static calibration is kept (and said so).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field

import numpy as np

from imukin.calibration.heading import _chain_to_parent
from imukin.calibration.placer import Calibration, apply_calibration
from imukin.errors import InputError
from imukin.io.table import ImuTable
from imukin.model import Model
from imukin.rotation import quat_to_matrix

__all__ = ["RefineSettings", "SensorRefinement", "JointExcitation", "MovementRefinement", "refine_mountings"]


@dataclass
class RefineSettings:
    """window_s: (t0, t1) of the movement [s] (None: everything after the static window, or after the first
    1 s); max_frames: frames used, evenly spread over the window; prior_deg: SD [deg] of the mounting error
    expected (the prior that damps weakly observed directions); min_range_deg: range of motion (2nd-98th
    percentile) a sensor-to-sensor joint with fewer than 3 DOF needs in the window to count as excited;
    min_information: eigenvalue of the reduced information per frame (per unit sensor weight) below which a
    direction is unobserved and not moved; min_valid_fraction: a sensor with data on fewer of the window's
    frames is not refined; max_iterations, tolerance_deg: Gauss-Newton stops when a step moves no sensor by
    more than this; bias_margin: an observed direction is refined only when its estimate exceeds this many
    times the largest bias the residual left unexplained (its time-correlated part: the fusion's own errors) could
    put into it, else it keeps the static estimate (module docstring); 0: the plain least-squares estimate."""

    window_s: tuple[float, float] | None = None
    max_frames: int = 1000
    prior_deg: float = 5.0
    min_range_deg: float = 15.0
    min_information: float = 0.01
    min_valid_fraction: float = 0.5
    max_iterations: int = 8
    tolerance_deg: float = 0.005
    bias_margin: float = 2.0

    def __post_init__(self):
        if self.window_s is not None:
            w = tuple(float(v) for v in self.window_s)
            if len(w) != 2 or not w[0] < w[1]:
                raise InputError(f"refine window {self.window_s!r} must be two times t0 < t1 [s]")
            self.window_s = w
        for name in ("prior_deg", "min_range_deg", "min_information", "tolerance_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"RefineSettings.{name} = {v!r} must be a positive number")
        if not (np.isfinite(self.bias_margin) and self.bias_margin >= 0):
            raise InputError(f"RefineSettings.bias_margin = {self.bias_margin!r} must be a number >= 0")
        if self.max_frames < 20 or self.max_iterations < 1:
            raise InputError("RefineSettings: max_frames must be >= 20 and max_iterations >= 1")


@dataclass
class JointExcitation:
    """A joint (or chain of joints) of fewer than 3 rotational DOF between two sensors' bodies: its
    coordinates, their range in the window [deg], and whether that excites it."""

    name: str
    parent_sensor: str
    child_sensor: str
    coordinates: list[str]
    range_deg: list[float]
    excited: bool


@dataclass
class SensorRefinement:
    """One sensor: rotation_deg (3,) the correction's rotation vector [deg] in the sensor frame
    (``R_BS_refined = R_BS_static exp([rotation])``); angle_deg its size; observed_dof: how many of the 3
    directions of its own rotation the movement determines (through the joints of fewer than 3 DOF it is part
    of); kept_dof: how many of those were refined (the rest the bias guard held at the static estimate);
    refined: its mounting changed (by ``_CHANGED_DEG`` or more, possibly by the common calibration-pose heading
    alone); reason: why refined or not, the structural reason first. The run's ``directions_observed`` /
    ``directions_kept`` count directions of all parameters together (mixed across sensors, and the common
    heading), so they need not be the sum of the sensors' counts."""

    sensor: str
    rotation_deg: np.ndarray
    angle_deg: float
    observed_dof: int
    refined: bool
    reason: str
    kept_dof: int = 0


@dataclass
class MovementRefinement:
    """Outcome of :func:`refine_mountings`: the calibration (refined, or the static one when ``applied`` is
    False), per-sensor and per-joint details, IK residual RMS [deg] over the window before/after."""

    calibration: Calibration
    applied: bool
    sensors: dict[str, SensorRefinement]
    joints: list[JointExcitation]
    residual_before_deg: float
    residual_after_deg: float
    window_s: tuple[float, float]
    n_frames: int
    iterations: int
    notes: list[str] = field(default_factory=list)
    systematic_residual_deg: float = float("nan")
    directions_kept: int = 0
    directions_observed: int = 0

    def report_lines(self) -> list[str]:
        t0, t1 = self.window_s
        guard = (f"{self.directions_kept} of {self.directions_observed} observed directions beyond the bias bound "
                 f"of the unexplained residual ({self.systematic_residual_deg:.3f} deg time-correlated)"
                 if np.isfinite(self.systematic_residual_deg) else "bias guard off")
        if self.applied:
            head = (f"movement refinement over {t0:.2f}-{t1:.2f} s ({self.n_frames} frames, {self.iterations} "
                    f"Gauss-Newton steps): IK residual RMS {self.residual_before_deg:.3f} -> "
                    f"{self.residual_after_deg:.3f} deg; {guard}")
        elif self.directions_observed:   # estimated, but no mounting changed
            head = (f"movement refinement over {t0:.2f}-{t1:.2f} s ({self.n_frames} frames): not applied, no "
                    f"mounting changed by {_CHANGED_DEG:g} deg or more ({guard}; IK residual RMS "
                    f"{self.residual_before_deg:.3f} deg): static calibration kept")
        else:
            head = f"movement refinement over {t0:.2f}-{t1:.2f} s: not applied, static calibration kept"
        out = [head]
        for j in self.joints:
            out.append(f"  joint {j.name} ({j.parent_sensor} -> {j.child_sensor}): "
                       + ", ".join(f"{c} {r:.1f} deg" for c, r in zip(j.coordinates, j.range_deg))
                       + ("" if j.excited else "  NOT EXCITED"))
        for s in self.sensors.values():
            dof = (f"{s.observed_dof} of 3 directions observed, {s.kept_dof} refined; " if s.observed_dof else
                   "no direction of its own observed; ")
            out.append(f"  {s.sensor}: " + (f"refined by {s.angle_deg:.2f} deg ({dof}{s.reason})" if s.refined
                                            else f"kept ({dof if s.observed_dof else ''}{s.reason})"))
        return out + self.notes

    def record(self) -> dict:
        """What the calibration record (model/writer.py) keeps of it: JSON-ready, degrees."""
        return {"method": "movement", "applied": self.applied, "window_s": list(self.window_s),
                "n_frames": self.n_frames, "iterations": self.iterations,
                "residual_before_deg": round(self.residual_before_deg, 5),
                "residual_after_deg": round(self.residual_after_deg, 5),
                "systematic_residual_deg": (round(self.systematic_residual_deg, 5)
                                            if np.isfinite(self.systematic_residual_deg) else None),
                "directions_observed": self.directions_observed, "directions_kept": self.directions_kept,
                "sensors": {s.sensor: {"refined": s.refined, "rotation_deg": [round(float(v), 5) for v in s.rotation_deg],
                                       "angle_deg": round(s.angle_deg, 5), "observed_dof": s.observed_dof,
                                       "kept_dof": s.kept_dof,
                                       "reason": s.reason} for s in self.sensors.values()},
                "joints": [{"name": j.name, "sensors": [j.parent_sensor, j.child_sensor], "coordinates": j.coordinates,
                            "range_deg": [round(r, 3) for r in j.range_deg], "excited": j.excited}
                           for j in self.joints],
                "notes": list(self.notes)}


#: a mounting counts as changed (``refined``, and the refinement as ``applied``) from this rotation on [deg]:
#: what the reports display (2 decimals) and far below any effect on joint angles
_CHANGED_DEG = 0.005


def _exp(v: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3)."""
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    small = th < 1e-12
    s = np.where(small, 1.0, np.sin(th) / np.where(small, 1.0, th))
    c = np.where(small, 0.5, (1 - np.cos(th)) / np.where(small, 1.0, th ** 2))
    return np.eye(3) + s * K + c * (K @ K)


def _log(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def _joint_groups(model: Model, sensors: list[str], free: set[int]) -> list[tuple[str, str, str, list[int]]]:
    """(name, parent sensor, child sensor, free rotational coordinates between them) for every sensor whose
    body has an instrumented ancestor body, when fewer than 3 coordinates join them."""
    body_sensor = {}
    for s in sensors:
        body_sensor.setdefault(model.nodes[model.frame_index(s)].body, s)
    out = []
    for s in sensors:
        body = model.nodes[model.frame_index(s)].body
        if body_sensor[body] != s:
            continue   # a second sensor on the same body: it joins the first with 0 DOF (not refined here)
        parent_sensor, coords = _chain_to_parent(model, body, body_sensor, keep=free)
        if parent_sensor is None or len(coords) >= 3:
            continue
        names = sorted({model.coordinates[c].joint for c in coords}) or [f"{body}"]
        out.append(("+".join(names), parent_sensor, s, coords))
    return out


def _window(table: ImuTable, calibration_window, window_s, max_frames):
    """Frame indices of the refinement window, the window used (clipped to the trial) and a warning or None."""
    t = table.time_s
    msg = None
    if window_s is None:
        start = calibration_window[1] if calibration_window else t[0] + 1.0
        window_s = (float(start), float(t[-1]))
    elif window_s[0] < t[0] or window_s[1] > t[-1]:
        asked = window_s
        window_s = (max(float(window_s[0]), float(t[0])), min(float(window_s[1]), float(t[-1])))
        if window_s[0] < window_s[1]:
            msg = (f"the refinement window {asked[0]:.2f}-{asked[1]:.2f} s reaches outside the trial "
                   f"({t[0]:.2f}-{t[-1]:.2f} s): clipped to {window_s[0]:.2f}-{window_s[1]:.2f} s")
        else:
            window_s = asked   # nothing of it inside the trial: the error below names it as given
    idx = np.flatnonzero((t >= window_s[0]) & (t <= window_s[1]))
    if idx.size < 20:
        raise InputError(f"the refinement window {window_s[0]:.2f}-{window_s[1]:.2f} s holds {idx.size} frames "
                         f"of the trial ({t[0]:.2f}-{t[-1]:.2f} s): too few to refine the mountings",
                         path=table.source.get("path"),
                         hint="record some movement (walking, or flexing each knee and ankle) and give its span "
                              "with --refine-window T0 T1")
    if idx.size > max_frames:
        idx = idx[np.linspace(0, idx.size - 1, max_frames).round().astype(int)]
    return idx, (float(window_s[0]), float(window_s[1])), msg


def _solve(model, calib_R, body_of, sensors, time_s, R_meas, weights, q0):
    from imukin.ik.solver import IKSettings, OrientationIK
    cal_model = model.with_sensor_frames({s: (body_of[s], calib_R[s], model.bodies[body_of[s]]) for s in sensors})
    ik = OrientationIK(cal_model, sensors, weights, IKSettings(tolerance_rad=1e-9, max_iterations=60))
    res = ik.solve(time_s, R_meas, q0=q0)
    return cal_model, ik, res


def _jacobians(model, ik, q, h=1e-6):
    """(N, S, 3, F) sensor-frame angular Jacobians of the sensors w.r.t. the free coordinates at poses q."""
    N, F = q.shape[0], ik.free.size
    Q = np.repeat(q[:, None, :], F + 1, axis=1)
    Q[:, 1 + np.arange(F), ik.free] += h
    R, _ = model.forward_kinematics(model.complete(Q.reshape(-1, q.shape[1])), ik.sensor_names)
    R = R.reshape(N, F + 1, *R.shape[1:])                               # (N, F+1, S, 3, 3)
    D = np.einsum("nsji,nfsjk->nfsik", R[:, 0], R[:, 1:])
    w = 0.5 * np.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]],
                       axis=-1) / h                                       # (N, F, S, 3)
    return np.transpose(w, (0, 2, 3, 1)), R[:, 0]


def refine_mountings(model: Model, table: ImuTable, calibration: Calibration, sensors: list[str] | None = None,
                     settings: RefineSettings | None = None, weights: dict | None = None,
                     static_window_s=None) -> MovementRefinement:
    """Refine the sensor-to-segment rotations of ``calibration`` (static, heading already set) on a stretch of
    movement of ``table`` (the data the calibration came from, or a trial of the same session).

    Returns a :class:`MovementRefinement`; its ``calibration`` is a copy with the refined ``R_body_sensor`` (the
    data rotation and heading untouched), or the static one when nothing could be refined. Warns (naming the
    joint and the movement needed) for every joint the window does not excite."""
    st = settings or RefineSettings()
    sensors = [s for s in (sensors or list(calibration.R_body_sensor)) if s in calibration.R_body_sensor]
    missing_cols = [s for s in sensors if s not in table.sensors]
    if missing_cols:
        raise InputError(f"sensor(s) {', '.join(missing_cols)} of the calibration have no data column",
                         path=table.source.get("path"))
    idx, window, clip_msg = _window(table, static_window_s, st.window_s, st.max_frames)
    t = table.time_s[idx]
    q_raw = table.orientations(sensors)[idx]
    R_meas = np.stack([calibration.data_rotation(s) @ quat_to_matrix(q_raw[:, k]) for k, s in enumerate(sensors)],
                      axis=1)                                             # (N, S, 3, 3), NaN where missing
    valid = np.all(np.isfinite(R_meas), axis=(2, 3))
    notes: list[str] = []
    if clip_msg:
        notes.append(clip_msg)
        warnings.warn(clip_msg, stacklevel=2)
    w_s = np.array([float((weights or {}).get(s, 1.0)) for s in sensors])
    R0 = {s: np.asarray(calibration.R_body_sensor[s], float) for s in sensors}
    body_of = calibration.body_of

    all_names = list(sensors)

    def keep(reason_all: str, joints=(), sens_reasons=None, resid=np.nan):
        notes.append(reason_all)
        warnings.warn(reason_all, stacklevel=3)
        sr = {s: SensorRefinement(s, np.zeros(3), 0.0, 0, False, (sens_reasons or {}).get(s, reason_all))
              for s in all_names}
        return MovementRefinement(calibration, False, sr, list(joints), resid, resid, window, int(idx.size), 0, notes)

    frac = valid.mean(axis=0)
    low_data = {s for s, f in zip(sensors, frac) if f < st.min_valid_fraction}
    for s in sorted(low_data):
        msg = (f"{s} has data on only {100 * frac[sensors.index(s)]:.0f}% of the refinement window's frames: its "
               "mounting is kept from the static calibration")
        notes.append(msg)
        warnings.warn(msg, stacklevel=2)
    # sensors without data on most of the window leave the refinement (and its IK) and keep their static mounting
    all_sensors = list(sensors)
    keep_k = [k for k, s in enumerate(sensors) if s not in low_data]
    sensors = [sensors[k] for k in keep_k]
    R_meas, valid, w_s = R_meas[:, keep_k], valid[:, keep_k], w_s[keep_k]
    if not sensors:
        return keep("movement refinement not applied: no sensor has data on most of the window; static "
                    "calibration kept")
    cal_model, ik, res = _solve(model, R0, body_of, sensors, t, R_meas, weights, None)
    ok = np.isfinite(res.cost)
    resid0 = float(np.degrees(np.sqrt(np.nanmean(res.errors_rad[ok] ** 2)))) if ok.any() else float("nan")
    # which joints the window excites
    free = set(int(i) for i in ik.free)
    groups = _joint_groups(cal_model, sensors, free)
    joints = []
    for name, ps, cs, coords in groups:
        rng = [float(np.degrees(np.subtract(*np.nanpercentile(res.q[ok, c], [98, 2])))) if ok.sum() > 1 else 0.0
               for c in coords]
        joints.append(JointExcitation(name, ps, cs, [model.coordinates[c].name for c in coords], rng,
                                      bool(rng) and max(rng) >= st.min_range_deg))
    for j in joints:
        if not j.excited:
            msg = (f"joint {j.name} ({', '.join(j.coordinates)}) moved only {max(j.range_deg, default=0):.1f} deg in "
                   f"the refinement window {window[0]:.2f}-{window[1]:.2f} s: it does not show the mountings of "
                   f"{j.parent_sensor} and {j.child_sensor}; flex and extend it over at least {st.min_range_deg:g} deg "
                   "(walking does) to refine them")
            notes.append(msg)
            warnings.warn(msg, stacklevel=2)
    excited = [j for j in joints if j.excited and j.parent_sensor not in low_data and j.child_sensor not in low_data]
    refinable = [s for s in sensors if s not in low_data and any(s in (j.parent_sensor, j.child_sensor) for j in excited)]
    reasons = {}
    for s in all_sensors:
        if s in low_data:
            reasons[s] = "too little data in the window"
        elif s not in refinable:
            js = [j.name for j in joints if s in (j.parent_sensor, j.child_sensor)]
            reasons[s] = (f"joint(s) {', '.join(js)} not excited" if js else
                          "joined to the other sensors only by 3-DOF joints: its mounting is not observable from "
                          "the movement")
    if not refinable:
        return keep(f"movement refinement not applied: no joint with fewer than 3 DOF between two sensors moved over "
                    f"{st.min_range_deg:g} deg in {window[0]:.2f}-{window[1]:.2f} s (or its sensors lack data); "
                    "static calibration kept. Record walking, or flex and extend the knees and ankles, and give "
                    "that span as the refinement window", joints, reasons, resid0)
    ridx = [sensors.index(s) for s in refinable]
    hidx = list(range(len(sensors)))   # sensors the common heading turns (all with data)
    P = 3 * len(ridx) + 1
    # the parameters: each refinable sensor's own rotation (sensor frame) and one rotation h about the vertical
    # of the default pose shared by every sensor: the calibration pose's heading error (a wrong base-IMU heading
    # turns all mountings alike). The legs observe it; it carries over to sensors joined only by 3-DOF joints
    # (pelvis, torso), whose own rotations stay unobserved.
    Rb, _ = model.forward_kinematics(model.default_q[None], list(model.bodies))
    Rbody = {bn: Rb[0, i] for i, bn in enumerate(model.bodies)}
    E = np.zeros((len(sensors), 3, P))
    for a, k in enumerate(ridx):
        E[k, :, 3 * a:3 * a + 3] = np.eye(3)
    for k in hidx:
        s = sensors[k]
        E[k, :, -1] = R0[s].T @ Rbody[body_of[s]].T @ np.array([0.0, 1.0, 0.0])
    x = np.zeros(P)
    mu = None
    it = 0
    R_cur = dict(R0)
    basis = None
    for it in range(1, st.max_iterations + 1):
        if it > 1:
            cal_model, ik, res = _solve(model, R_cur, body_of, sensors, t, R_meas, weights, None)
        ok = np.isfinite(res.cost)
        q = res.q[ok]
        J, Rm = _jacobians(cal_model, ik, q)                               # (n, S, 3, F), (n, S, 3, 3)
        r = _log(np.einsum("nsji,nsjk->nsik", Rm, R_meas[ok]))              # (n, S, 3) residual rotation vectors
        v = valid[ok]
        w = np.where(v, w_s, 0.0)                                           # (n, S)
        r = np.where(v[..., None], r, 0.0)
        # a coordinate at a bound is kept in the Schur complement as if free: a bound is an inequality, and
        # holding it would make a hinge's own-axis rotation look observed wherever the joint sits on its stop.
        # Linearised residual: r - J dq - E dx; normal equations [[A, B], [B^T, C]] [dq; dx] = [bq; bd] per frame
        n, S, _, F = J.shape
        Jw = J * np.sqrt(w)[..., None, None]
        A = np.einsum("nsif,nsig->nfg", Jw, Jw) + 1e-9 * np.eye(F)
        B = np.einsum("nsif,ns,sip->nfp", J, w, E)                          # (n, F, P)
        C = np.einsum("ns,sip,siq->npq", w, E, E)                           # (n, P, P)
        bq = np.einsum("nsif,nsi->nf", J, w[..., None] * r)                # (n, F)
        bd = np.einsum("sip,nsi->np", E, w[..., None] * r)                 # (n, P)
        AiB = np.linalg.solve(A, B)                                         # (n, F, P)
        Aib = np.linalg.solve(A, bq[..., None])[..., 0]
        H = (C - np.einsum("nfp,nfq->npq", B, AiB)).sum(axis=0)
        b = (bd - np.einsum("nfp,nf->np", B, Aib)).sum(axis=0)
        norm = n * np.mean(w_s[hidx])
        H, b = H / norm, b / norm
        H = 0.5 * (H + H.T)
        if basis is None:   # observed directions: fixed from the static solution (the first iteration)
            lam, V = np.linalg.eigh(H)
            basis = V[:, lam >= st.min_information]
            sig_r = np.sqrt(np.mean(r[v] ** 2)) if v.any() else np.radians(1.0)
            # MAP damping: residual variance per axis over the prior's, per effective frame (frames ~10 apart
            # are taken as independent); the common heading's prior is 6 times wider
            mu = (sig_r ** 2 / np.radians(st.prior_deg) ** 2) / max(n / 10.0, 1.0)
            prior = np.full(P, mu)
            prior[-1] = mu / 36.0
            if basis.shape[1] == 0:
                return keep("movement refinement not applied: the window's motion observes no mounting direction "
                            f"(largest information {lam.max():.2g} < {st.min_information:g}); static calibration kept",
                            joints, reasons, resid0)
        Hb = basis.T @ (H + np.diag(prior)) @ basis
        gb = basis.T @ (b - prior * x)
        step = basis @ np.linalg.solve(Hb, gb)
        x = x + step
        for k in hidx:
            s = sensors[k]
            R_cur[s] = R0[s] @ _exp(E[k] @ x)
        if np.degrees(np.abs(step).max()) < st.tolerance_deg:
            break
    cal_model, ik, res = _solve(model, R_cur, body_of, sensors, t, R_meas, weights, None)
    ok = np.isfinite(res.cost)
    n_obs = basis.shape[1]
    n_kept, sig_sys = n_obs, float("nan")
    kept_basis = basis   # the directions refined (all observed ones unless the bias guard holds some back)
    if st.bias_margin > 0:
        # Residual left at the least-squares solution, split into its white part (estimated from frame-to-frame
        # differences: white noise of variance s^2 gives differences of variance 2 s^2, a smooth error almost
        # none) and the rest, time-correlated (the fusion's gait-phase errors): white noise averages out over
        # the window, a correlated error does not, and along a direction of information lam it can bias the
        # estimate by up to ~sig / sqrt(lam) (Cauchy-Schwarz on the linearised normal equations). Splitting
        # the window does not reveal it (it repeats every stride), so each direction keeps only what exceeds
        # that bound clearly (bias_margin times); the rest stays at the static estimate.
        # per-direction sensitivities from the last Gauss-Newton linearisation: residual change of sensor s at
        # frame t per unit of the reduced parameters, M_ts = E_s - J_ts A_t^-1 B_t (pose re-solved)
        M_ = E[None] - np.einsum("nsif,nfp->nsip", J, AiB)                  # (n, S, 3, P)
        w_lin = w                                                           # (n, S) weights of that linearisation
        norm_w = float(np.mean(w_s[hidx]))
        Rm = cal_model.forward_kinematics(cal_model.complete(res.q[ok]), ik.sensor_names)[0]
        r = _log(np.einsum("nsji,nsjk->nsik", Rm, R_meas[ok]))
        v = valid[ok]
        r = np.where(v[..., None], r, 0.0)
        tot = (np.where(v, w_s, 0.0)[..., None] * r ** 2).sum(axis=(0, 2)) / len(r)          # (S,)
        both = v[1:] & v[:-1]
        dif = (np.where(both, w_s, 0.0)[..., None] * (r[1:] - r[:-1]) ** 2).sum(axis=(0, 2)) / (2 * max(len(r) - 1, 1))
        sig_s = np.sqrt(np.maximum(tot - dif, 0.0) / norm_w)              # (S,) time-correlated residual per sensor
        sig_sys = float(np.sqrt(np.sum(sig_s ** 2)))
        lam_b, W = np.linalg.eigh(basis.T @ H @ basis)
        U = basis @ W                                                       # (P, k) eigen-directions
        xi = U.T @ x
        # each sensor's share c_sk of direction k's information; by Cauchy-Schwarz per sensor, a residual of
        # time-correlated RMS sig_s biases direction k by at most sum_s sqrt(c_sk) sig_s / sqrt(lam_k)
        c = (w_lin[..., None, None] * np.einsum("nsip,pk->nsik", M_, U) ** 2).sum(axis=(0, 2))   # (S, k)
        c = c / np.maximum(c.sum(axis=0, keepdims=True), 1e-300)
        bound = (np.sqrt(c) * sig_s[:, None]).sum(axis=0) / np.sqrt(np.maximum(lam_b, 1e-12))
        xi_kept = np.where(np.abs(xi) > st.bias_margin * bound, xi, 0.0)
        kept_basis = U[:, xi_kept != 0]
        n_kept = int(np.count_nonzero(xi_kept))
        x = U @ xi_kept
        for k in hidx:
            R_cur[sensors[k]] = R0[sensors[k]] @ _exp(E[k] @ x)
        cal_model, ik, res = _solve(model, R_cur, body_of, sensors, t, R_meas, weights, None)
        ok = np.isfinite(res.cost)
        sig_sys = float(np.degrees(sig_sys))
    resid1 = float(np.degrees(np.sqrt(np.nanmean(res.errors_rad[ok] ** 2))))
    h_deg = float(np.degrees(x[-1]))
    guard_on = bool(np.isfinite(sig_sys))
    heading_note = (f"turned only by the common calibration-pose heading {h_deg:+.2f} deg (seen through the legs)"
                    if abs(h_deg) >= _CHANGED_DEG else "")

    def own_dof(B, a):   # directions of sensor a's own rotation that the columns of B span
        blk = B[3 * a:3 * a + 3]
        return int(np.linalg.matrix_rank(blk, tol=0.3)) if blk.size else 0

    sr = {}
    for s in all_sensors:
        if s in low_data:
            sr[s] = SensorRefinement(s, np.zeros(3), 0.0, 0, False, reasons[s])
            continue
        k = sensors.index(s)
        rot = np.degrees(E[k] @ x)
        ang = float(np.linalg.norm(rot))
        changed = ang >= _CHANGED_DEG
        if not changed:
            rot, ang = np.zeros(3), 0.0
        if s not in refinable:   # the structural reason first: nothing of its own mounting is observable
            sr[s] = SensorRefinement(s, rot, ang, 0, changed,
                                     reasons.get(s, "not refined") + ("; " + heading_note if changed and heading_note
                                                                      else "; static mounting kept"))
            continue
        a = ridx.index(k)
        n_o, n_k = own_dof(basis, a), own_dof(kept_basis, a)
        held = n_k == 0 and guard_on and sig_sys >= 0.0005   # the bias guard held every direction of it
        if not changed:
            n_k = 0   # estimated, but nothing to apply
        js = [j.name for j in excited if s in (j.parent_sensor, j.child_sensor)]
        if n_k > 0:
            why = (f"observed through {', '.join(js)}"
                   + (f"; includes the common heading {h_deg:+.2f} deg" if abs(h_deg) >= _CHANGED_DEG else ""))
        elif n_o == 0:
            why = f"joint(s) {', '.join(js)} observe no direction of its own mounting"
        elif held:
            why = (f"none of its {n_o} observed directions clears {st.bias_margin:g} x the bias the unexplained "
                   f"time-correlated residual ({sig_sys:.3f} deg) could cause")
        else:
            why = (f"observed through {', '.join(js)}; the movement shows no error in its {n_o} observed "
                   f"direction(s) (< {_CHANGED_DEG:g} deg)")
        if n_k == 0:
            why += "; " + heading_note if changed and heading_note else "; static mounting kept"
        sr[s] = SensorRefinement(s, rot, ang, n_o, changed, why, n_k)
    if not any(v.refined for v in sr.values()):
        # nothing moved by a displayable amount: the static mountings, exactly, and said so
        new = dataclasses.replace(calibration, notes=list(calibration.notes))
        out = MovementRefinement(new, False, sr, joints, resid0, resid0, window, int(idx.size), it, notes,
                                 sig_sys, n_kept, n_obs)
        new.refinement = out.record()
        return out
    new = dataclasses.replace(calibration, R_body_sensor={**calibration.R_body_sensor, **R_cur},
                              notes=list(calibration.notes))
    out = MovementRefinement(new, True, sr, joints, resid0, resid1, window, int(idx.size), it, notes,
                             sig_sys, n_kept, n_obs)
    new.notes.extend(out.report_lines())
    new.refinement = out.record()
    return out
