"""Data for motion-intention prediction: trials, features, targets, windows, normalisation, subjects.

A :class:`Trial` holds one recording on one time base: the IMU-derived joint angles (what imukin's
calibration + IK estimate; the networks' and baselines' *inputs*), the true joint angles when known
(the *targets*; for a user's .mot without truth, the future values of the same angles), and the IMU
orientations as measured (inputs of the pure LSTM on raw IMU outputs).

:func:`simulate_subjects` makes the thesis-like data set: six simulated subjects that differ in
stature, gait (``GaitParams(seed=...)``: amplitudes, offsets, timing, cadence, speed), sensor
artefacts and IMU heading; each does walking and sit-to-stand trials, the IMUs' orientations carry
realistic errors (see :class:`ImuErrorModel`), and every trial goes through the pipeline
(static-pose calibration with heading refinement -> orientation IK) so the inputs carry IMU-derived
errors while the truth is kept as the target. Nothing is written to disk unless ``cache=True``, and
then only under the user's cache folder (:func:`default_cache_dir`).

All angles are in degrees; time on axis 0.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from imukin.errors import InputError

__all__ = ["Trial", "Dataset", "ImuErrorModel", "SubjectSpec", "simulate_subjects", "trial_from_mot", "stitch",
           "resample", "horizon_samples", "window_samples", "msk_features", "raw_features", "raw_sensors_for",
           "targets", "sliding_windows", "Normaliser", "check_finite", "default_cache_dir", "DEFAULT_JOINTS",
           "STORED_JOINTS", "JOINT_SEGMENTS", "IMU_SENSORS"]

#: The joints the protocols predict by default: hips (flexion), knees and ankles of both sides.
DEFAULT_JOINTS = ("hip_flexion_r", "knee_angle_r", "ankle_angle_r", "hip_flexion_l", "knee_angle_l", "ankle_angle_l")
#: The joint angles kept in simulated trials.
STORED_JOINTS = ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
                 "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l")
#: The IMUs of the built-in model (``lower_limb_osim(imus=True)``).
IMU_SENSORS = ("pelvis_imu", "femur_r_imu", "tibia_r_imu", "calcn_r_imu", "femur_l_imu", "tibia_l_imu",
               "calcn_l_imu", "torso_imu")
#: The two segments (their IMUs) on either side of each joint: the inputs of the pure LSTM.
JOINT_SEGMENTS = {}
for _s in "rl":
    for _j in ("hip_flexion", "hip_adduction", "hip_rotation"):
        JOINT_SEGMENTS[f"{_j}_{_s}"] = ("pelvis_imu", f"femur_{_s}_imu")
    JOINT_SEGMENTS[f"knee_angle_{_s}"] = (f"femur_{_s}_imu", f"tibia_{_s}_imu")
    for _j in ("ankle_angle", "subtalar_angle"):
        JOINT_SEGMENTS[f"{_j}_{_s}"] = (f"tibia_{_s}_imu", f"calcn_{_s}_imu")
for _j in ("lumbar_extension", "lumbar_bending", "lumbar_rotation"):
    JOINT_SEGMENTS[_j] = ("pelvis_imu", "torso_imu")


# --------------------------------------------------------------------------------------------- trials

@dataclass
class Trial:
    """One recording on one time base.

    time_s (N,) [s]; rate_hz [Hz]; joints: names of the columns of ``imu_angles`` / ``true_angles``;
    imu_angles (N, J) [deg]: IMU-derived angles (inputs); true_angles (N, J) [deg] or None (targets;
    None: the targets are the future values of ``imu_angles``); sensors and quats (N, S, 4): the
    measured IMU orientations (scalar-first, sensor to IMU world) or None; subject, name, activity:
    labels; path: the file it came from, for error messages.
    """

    time_s: np.ndarray
    rate_hz: float
    joints: list[str]
    imu_angles: np.ndarray
    true_angles: np.ndarray | None = None
    sensors: list[str] = field(default_factory=list)
    quats: np.ndarray | None = None
    subject: str = "user"
    name: str = "trial"
    activity: str = "unknown"
    path: str | None = None

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])

    def angles(self, joints, *, truth: bool = False) -> np.ndarray:
        """(N, len(joints)) IMU-derived (or, with ``truth``, true) angles of ``joints`` [deg]."""
        src = self.true_angles if truth and self.true_angles is not None else self.imu_angles
        idx = []
        for j in joints:
            if j not in self.joints:
                raise InputError(f"no joint angle '{j}' (has: {', '.join(self.joints)})", path=self.path,
                                 hint="choose joints the file has (--joints) or use another file")
            idx.append(self.joints.index(j))
        return src[:, idx]

    def orientations(self, sensors) -> np.ndarray:
        """(N, len(sensors), 4) measured orientations of ``sensors``."""
        if self.quats is None:
            raise InputError("has no IMU orientations: the pure-LSTM model (lstm-raw) needs them", path=self.path,
                             hint="pass the orientations .sto beside the angles (--orientations)")
        missing = [s for s in sensors if s not in self.sensors]
        if missing:
            raise InputError(f"no orientation column for {', '.join(missing)} (has: {', '.join(self.sensors)})",
                             path=self.path, hint="lstm-raw needs the IMUs of the two segments beside each joint")
        return self.quats[:, [self.sensors.index(s) for s in sensors]]


@dataclass
class Dataset:
    """Trials of one or more subjects, and how they were made (``info``)."""

    trials: list[Trial]
    info: dict = field(default_factory=dict)

    @property
    def subjects(self) -> list[str]:
        out: list[str] = []
        for t in self.trials:
            if t.subject not in out:
                out.append(t.subject)
        return out

    def of(self, subject: str, activity: str | None = None) -> list[Trial]:
        return [t for t in self.trials if t.subject == subject and (activity in (None, "all") or t.activity == activity)]


def stitch(trials: list[Trial], name: str | None = None) -> Trial:
    """One trial made of ``trials`` end to end (time continues at the common rate), as the thesis's
    protocol stitches its 10 trials."""
    if not trials:
        raise InputError("no trials to stitch")
    first = trials[0]
    for t in trials[1:]:
        if abs(t.rate_hz - first.rate_hz) > 1e-9 * first.rate_hz or t.joints != first.joints:
            raise InputError(f"trial '{t.name}' has another rate or other joints than '{first.name}'; cannot stitch",
                             path=t.path)
    truth = None if any(t.true_angles is None for t in trials) else np.concatenate([t.true_angles for t in trials])
    quats = None
    if all(t.quats is not None and t.sensors == first.sensors for t in trials):
        quats = np.concatenate([t.quats for t in trials])
    n = sum(t.n_frames for t in trials)
    return Trial(np.arange(n) / first.rate_hz, first.rate_hz, list(first.joints),
                 np.concatenate([t.imu_angles for t in trials]), truth, list(first.sensors) if quats is not None else [],
                 quats, first.subject, name or "+".join(t.name for t in trials), first.activity, first.path)


def resample(trial: Trial, rate_hz: float | None, phase: int = 0) -> Trial:
    """``trial`` at ``rate_hz`` by keeping every k-th frame (k = trial rate / rate_hz, a whole number).

    Plain decimation, no filtering: a causal predictor must not see filtered (future-smoothed) inputs.
    """
    if rate_hz is None or abs(rate_hz - trial.rate_hz) <= 1e-6 * trial.rate_hz:
        return trial
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"rate {rate_hz!r} Hz must be positive")
    k = trial.rate_hz / rate_hz
    if k < 1 - 1e-9 or abs(k - round(k)) > 1e-6:
        raise InputError(f"cannot resample {trial.rate_hz:g} Hz to {rate_hz:g} Hz by keeping every k-th frame",
                         path=trial.path, hint=f"use a rate that divides {trial.rate_hz:g} Hz (e.g. "
                                               f"{trial.rate_hz / 2:g}, {trial.rate_hz / 5:g} or {trial.rate_hz / 10:g})")
    k = int(round(k))
    sl = slice(phase % k, None, k)
    return replace(trial, time_s=trial.time_s[sl], rate_hz=trial.rate_hz / k, imu_angles=trial.imu_angles[sl],
                   true_angles=None if trial.true_angles is None else trial.true_angles[sl],
                   quats=None if trial.quats is None else trial.quats[sl])


def horizon_samples(horizon_ms: float, rate_hz: float) -> int:
    """The prediction horizon in whole samples; InputError when shorter than one sample or not whole."""
    if not (np.isfinite(horizon_ms) and horizon_ms > 0):
        raise InputError(f"prediction horizon {horizon_ms!r} ms must be a positive number of milliseconds")
    s = horizon_ms * rate_hz / 1000.0
    dt = 1000.0 / rate_hz
    if s < 1 - 1e-6:
        raise InputError(f"prediction horizon {horizon_ms:g} ms is shorter than one sample at {rate_hz:g} Hz "
                         f"({dt:g} ms)", hint=f"use a horizon of at least {dt:g} ms or a higher rate (--rate)")
    if abs(s - round(s)) > 1e-6:
        raise InputError(f"prediction horizon {horizon_ms:g} ms is not a whole number of samples at {rate_hz:g} Hz "
                         f"({dt:g} ms each)", hint=f"use a multiple of {dt:g} ms")
    return int(round(s))


def window_samples(window_ms: float, rate_hz: float) -> int:
    """Input window [samples] (at least 2) for a window of ``window_ms``."""
    if not (np.isfinite(window_ms) and window_ms > 0):
        raise InputError(f"window {window_ms!r} ms must be positive")
    return max(2, int(round(window_ms * rate_hz / 1000.0)))


def check_finite(x: np.ndarray, labels, *, path=None, time_s=None, what: str = "column") -> None:
    """InputError naming the first column with NaN/inf values (a gap), where it starts and how long it is."""
    x = np.asarray(x, float)
    bad = ~np.isfinite(x.reshape(x.shape[0], -1))
    if not bad.any():
        return
    col = int(np.flatnonzero(bad.any(axis=0))[0])
    rows = np.flatnonzero(bad[:, col])
    lab = labels[col] if col < len(labels) else str(col)
    at = f" (t = {time_s[rows[0]]:.3f} s)" if time_s is not None else ""
    raise InputError(f"{what} '{lab}' has {rows.size} missing values (NaN gap) from row {int(rows[0])}{at}",
                     path=path, hint="fill short gaps first (imukin.signal.fill_gaps) or cut the trial; "
                                     "predictors need gap-free input")


def trial_from_mot(path, joints=None, *, truth=None, orientations=None, subject: str = "user",
                   activity: str = "unknown") -> Trial:
    """A trial from a user's .mot of (IMU-derived) joint angles.

    joints: the columns to keep (default: every column); truth: an optional .mot of the true angles on
    the same time base (else targets are the future values of the same angles); orientations: an
    optional quaternion .sto on the same time base (needed by lstm-raw). Angles are taken as degrees
    unless the header says ``inDegrees=no`` (then converted). Missing joints and NaN gaps are InputErrors.
    """
    from imukin.io import read_mot, read_sto

    mot = read_mot(path)
    labels = list(mot.labels)
    joints = list(labels if joints is None else joints)
    for j in joints:
        if j not in labels:
            raise InputError(f"no column '{j}' (has: {', '.join(labels)})", path=path,
                             hint="choose an existing joint with --joints")
    vals = np.column_stack([mot.column(j) for j in joints]) if joints else np.empty((mot.time_s.size, 0))
    if _radians(mot):
        vals = np.degrees(vals)
    check_finite(vals, joints, path=path, time_s=mot.time_s)
    rate = _file_rate(mot, path)
    tr = None
    if truth is not None:
        tm = read_mot(truth)
        for j in joints:
            if j not in tm.labels:
                raise InputError(f"no column '{j}' in the truth file (has: {', '.join(tm.labels)})", path=truth)
        tr = np.column_stack([tm.column(j) for j in joints])
        if _radians(tm):
            tr = np.degrees(tr)
        _same_time(mot.time_s, tm.time_s, path, truth)
        check_finite(tr, joints, path=truth, time_s=tm.time_s)
    sensors, quats = [], None
    if orientations is not None:
        table = read_sto(orientations)
        _same_time(mot.time_s, table.time_s, path, orientations)
        sensors = list(table.names)
        quats = table.orientations(sensors)
        check_finite(quats.reshape(quats.shape[0], -1), [f"{s}[{c}]" for s in sensors for c in "wxyz"],
                     path=orientations, time_s=table.time_s, what="orientation")
    return Trial(np.asarray(mot.time_s, float), rate, joints, vals, tr, sensors, quats, subject, Path(path).stem,
                 activity, str(path))


def _radians(mot) -> bool:
    """Only an explicit ``inDegrees=no`` means radians (SIMM-era .mot files have no such key and hold degrees)."""
    key = next((k for k in mot.header if k.lower() == "indegrees"), None)
    return key is not None and mot.header[key].strip().lower() in ("no", "false", "0")


def _file_rate(mot, path) -> float:
    t = mot.time_s
    if t.size < 2:
        raise InputError(f"has {t.size} row(s): too few frames for prediction", path=path)
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise InputError("time is not increasing", path=path)
    mean_dt = (t[-1] - t[0]) / (t.size - 1)
    if np.max(np.abs(dt - mean_dt)) > 0.1 * mean_dt:     # time stamps rounded to 1 ms still pass
        raise InputError("time steps are not uniform (a prediction horizon needs a fixed rate)", path=path,
                         hint="resample the motion to a constant rate first")
    hdr = mot.header.get("DataRate")
    try:
        r = float(hdr) if hdr else 0.0
    except ValueError:
        r = 0.0
    est = 1.0 / float(mean_dt)
    return r if r > 0 and abs(r - est) < 0.01 * est else est


def _same_time(t0, t1, p0, p1):
    if t0.shape != t1.shape or np.max(np.abs(np.asarray(t0) - np.asarray(t1))) > 1e-6 + 1e-3 * np.median(np.diff(t0)):
        raise InputError(f"time base differs from {p0} ({t1.size} vs {t0.size} rows)", path=p1,
                         hint="give files recorded together (same rows, same times)")


# ------------------------------------------------------------------------------- features and targets

def raw_sensors_for(joints) -> list[str]:
    """The IMUs of the two segments beside each joint (ordered, without repeats)."""
    out: list[str] = []
    for j in joints:
        if j not in JOINT_SEGMENTS:
            raise InputError(f"no segment pair known for joint '{j}' (lstm-raw knows: {', '.join(JOINT_SEGMENTS)})")
        for s in JOINT_SEGMENTS[j]:
            if s not in out:
                out.append(s)
    return out


def msk_features(trial: Trial, input_joints) -> np.ndarray:
    """(N, J_in) IMU-derived joint angles [deg]: the input of LSTM+MSK and ANN+MSK."""
    x = trial.angles(list(input_joints))
    check_finite(x, list(input_joints), path=trial.path, time_s=trial.time_s)
    return np.ascontiguousarray(x, dtype=float)


def canonical_quats(q: np.ndarray) -> np.ndarray:
    """(N, S, 4) quaternions made sign-continuous in time with w >= 0 at the first frame (the rule a
    stream can follow: flip a sample when its dot product with the previous one is negative)."""
    q = np.array(q, float, copy=True)
    if q.shape[0] == 0:
        return q
    q[0] *= np.where(q[0, :, :1] < 0, -1.0, 1.0)
    for i in range(1, q.shape[0]):
        flip = np.sum(q[i] * q[i - 1], axis=-1) < 0
        q[i, flip] *= -1.0
    return q


def raw_features(trial: Trial, sensors) -> np.ndarray:
    """(N, 4 S) measured orientations of ``sensors`` (sign-continuous quaternions, w x y z per sensor):
    the input of the pure LSTM (thesis: 8 features, the two segments' IMUs)."""
    q = trial.orientations(list(sensors))
    check_finite(q.reshape(q.shape[0], -1), [f"{s}[{c}]" for s in sensors for c in "wxyz"], path=trial.path,
                 time_s=trial.time_s, what="orientation")
    return canonical_quats(q).reshape(q.shape[0], -1)


def targets(trial: Trial, joints, horizons) -> np.ndarray:
    """(N, H, J) targets: the true angle (or, without truth, the same angle) ``h`` samples after each
    frame, NaN where t + h is past the end."""
    y = trial.angles(list(joints), truth=True)
    n = y.shape[0]
    out = np.full((n, len(horizons), y.shape[1]), np.nan)
    for k, h in enumerate(horizons):
        if h < n:
            out[: n - h, k] = y[h:]
    return out


def sliding_windows(x: np.ndarray, w: int) -> np.ndarray:
    """(N - w + 1, w, F) windows of (N, F) ``x``, the last row of window i being frame i + w - 1."""
    from numpy.lib.stride_tricks import sliding_window_view
    if x.shape[0] < w:
        return np.empty((0, w) + x.shape[1:])
    return np.moveaxis(sliding_window_view(x, w, axis=0), -1, 1)


@dataclass
class Normaliser:
    """Per-column mean and standard deviation (fitted on training data only)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, arrays, floor: float = 1e-6) -> "Normaliser":
        x = np.concatenate([np.asarray(a, float).reshape(-1, np.asarray(a).shape[-1]) for a in arrays])
        ok = np.isfinite(x)
        n = ok.sum(axis=0)
        if np.any(n == 0):
            raise InputError("no training values for some column: cannot normalise")
        mean = np.where(ok, x, 0.0).sum(axis=0) / n
        var = np.where(ok, (x - mean) ** 2, 0.0).sum(axis=0) / np.maximum(n - 1, 1)
        return cls(mean, np.maximum(np.sqrt(var), floor))

    def apply(self, x):
        return (np.asarray(x, float) - self.mean) / self.std

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d) -> "Normaliser":
        return cls(np.asarray(d["mean"], float), np.asarray(d["std"], float))


# --------------------------------------------------------------------------------------- simulation

@dataclass
class ImuErrorModel:
    """Errors put on the simulated IMU orientations before calibration and IK.

    white_deg: white rotation noise per axis [deg] (sensor frame); sta_gain_sd: SD of the soft-tissue
    artefact gains [rad of sensor rotation per rad of the adjacent joints' flexion] (a random 3 x k
    matrix per subject and sensor: the skin-mounted IMU turns on its segment as the joints bend);
    drift_deg_sqrt_s: heading random walk per sensor [deg / sqrt(s)] about the vertical (tilt drifts a
    quarter of it); static_pose_sd_deg: how far the subject's calibration pose is from the model's
    default pose (SD of hip/ankle flexion, pelvis tilt; the knee is 0..2 SD flexed) [deg];
    raw: "auto" (default) simulate raw gyroscope / accelerometer / magnetometer signals with
    ``imukin.simulate.simulate_imu`` (sensor errors ``raw_noise``, band-limited soft-tissue motion of
    ``raw_sta_deg`` RMS) and fuse them with ``imukin.fusion.estimate(method=fusion)`` (9D) when that
    simulator exists, else fall back to orientation level; "off": orientation level only
    (``simulate_orientations`` + white noise + drift). The movement-correlated artefact
    (``sta_gain_sd``) and the imperfect calibration pose apply in both cases.
    """

    white_deg: float = 0.5
    sta_gain_sd: float = 0.05
    drift_deg_sqrt_s: float = 0.3
    static_pose_sd_deg: float = 2.0
    raw: str = "auto"
    raw_noise: str = "mems-industrial"
    raw_sta_deg: float = 1.0
    fusion: str = "vqf"

    def __post_init__(self):
        for k in ("white_deg", "sta_gain_sd", "drift_deg_sqrt_s", "static_pose_sd_deg"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"ImuErrorModel.{k} = {v!r} must be a non-negative number")
        if self.raw not in ("auto", "off"):
            raise InputError(f"ImuErrorModel.raw must be 'auto' or 'off', not {self.raw!r}")


@dataclass
class SubjectSpec:
    """What differs between simulated subjects (drawn from ``seed`` by :func:`simulate_subjects`)."""

    name: str
    height_m: float
    mass_kg: float
    gait: object            # GaitParams
    heading_deg: float
    seed: int


#: Adjacent joints whose flexion moves each IMU on its segment (soft-tissue artefact).
_STA_JOINTS = {"pelvis_imu": ("hip_flexion_r", "hip_flexion_l"), "torso_imu": ("lumbar_extension",),
               "femur_r_imu": ("hip_flexion_r", "knee_angle_r"), "tibia_r_imu": ("knee_angle_r", "ankle_angle_r"),
               "calcn_r_imu": ("ankle_angle_r",), "femur_l_imu": ("hip_flexion_l", "knee_angle_l"),
               "tibia_l_imu": ("knee_angle_l", "ankle_angle_l"), "calcn_l_imu": ("ankle_angle_l",)}

_SO = (-np.pi / 2, 0.0, 0.0)   # IMU world z-up -> OpenSim y-up, as in imukin demo


def default_cache_dir() -> Path:
    """The user's cache folder for generated data sets: $IMUKIN_CACHE, else $XDG_CACHE_HOME/imukin or
    ~/.cache/imukin (never inside the package)."""
    env = os.environ.get("IMUKIN_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "imukin"


def subject_specs(n_subjects: int, seed: int):
    from imukin.simulate import GaitParams
    specs = []
    for s in range(n_subjects):
        rng = np.random.default_rng([seed, s, 17])
        h = float(rng.uniform(1.60, 1.90))
        m = float(22.5 * h * h * rng.uniform(0.9, 1.2))
        gp = GaitParams(speed_m_s=float(np.clip(rng.normal(1.30, 0.12), 0.9, 1.7)),
                        cadence_steps_min=float(np.clip(rng.normal(110.0, 6.0), 95.0, 125.0)),
                        stride_cv=0.03, amplitude_scale=float(np.clip(rng.normal(1.0, 0.08), 0.8, 1.2)),
                        amplitude_sd=0.08, offset_sd_deg=2.5, timing_jitter=0.015, seed=int(seed * 1000 + s))
        specs.append(SubjectSpec(f"S{s + 1}", h, m, gp, float(rng.uniform(-180, 180)), int(seed * 1000 + s)))
    return specs


def _rotvec_matrices(v: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def _raw_available() -> bool:
    try:
        from imukin.simulate.imu import simulate_imu  # noqa: F401
        from imukin.fusion.api import estimate  # noqa: F401
        return True
    except ImportError:
        return False


def _fused(truth_model, motion, sensors, em: ImuErrorModel, seed: int, heading_deg: float) -> np.ndarray:
    """Orientations (N, S, 4) sensor -> ENU earth fused from simulated raw signals; the subject walks
    ``heading_deg`` away from magnetic north (the earth field's declination), so each session's IMU
    world differs from the model's ground by its own heading, as in real recordings."""
    from imukin.fusion.api import estimate
    from imukin.simulate.imu import SimulationSettings, simulate_imu
    from imukin.simulate.magnetic import EarthField, MagneticField
    from imukin.simulate.noise import SoftTissueArtefact

    st = SimulationSettings(noise=em.raw_noise, seed=seed, soft_tissue=SoftTissueArtefact(rotation_deg=em.raw_sta_deg),
                            field=MagneticField(EarthField(declination_deg=heading_deg)))
    sim = simulate_imu(truth_model, motion, list(sensors), st)
    m = sim.measured
    if m.n_frames != motion.time_s.size:
        raise InputError("the IMU simulator dropped samples; cannot align with the truth")
    out = []
    for s in sensors:
        d = m.sensors[s]
        out.append(estimate(d.gyr_rad_s, d.acc_m_s2, d.mag, rate_hz=m.rate_hz, method=em.fusion).quat)
    return np.stack(out, axis=1)


def _simulate_measured(truth_model, motion, sensors, spec, em: ImuErrorModel, sta, rng, raw: bool = False):
    """Measured orientations (N, S, 4) sensor -> IMU world for ``motion``, with the error model applied
    (``raw``: fused from simulated raw signals, the IMU world being ENU)."""
    from imukin.rotation import matrix_to_quat, quat_continuous, quat_to_matrix
    from imukin.simulate import simulate_orientations
    from imukin.simulate.orientations import world_from_ground

    seed = int(rng.integers(2**31))
    if raw:
        R = quat_to_matrix(_fused(truth_model, motion, sensors, em, seed, spec.heading_deg))
    else:
        table = simulate_orientations(truth_model, motion, sensors, heading_deg=spec.heading_deg,
                                      sensor_to_opensim_rad=_SO, noise_deg=em.white_deg, seed=seed)
        R = quat_to_matrix(table.orientations(sensors))                    # (N, S, 3, 3)
    n = R.shape[0]
    # soft-tissue artefact: a rotation in the sensor frame, linear in the adjacent joints' flexion
    rv = np.zeros((n, len(sensors), 3))
    for k, s in enumerate(sensors):
        cols = [np.radians(motion.column(j)) for j in _STA_JOINTS.get(s, ())]
        if cols:
            rv[:, k] = np.column_stack(cols) @ sta[s].T
    R = R @ _rotvec_matrices(rv)
    # drift: a random walk about the IMU world's vertical (heading), a quarter of it in tilt
    if em.drift_deg_sqrt_s > 0 and n > 1 and not raw:
        up = world_from_ground(spec.heading_deg, _SO) @ np.array([0.0, 1.0, 0.0])
        dt = 1.0 / motion.rate_hz
        sd = np.radians(em.drift_deg_sqrt_s) * np.sqrt(dt)
        steps = rng.standard_normal((n, len(sensors), 3)) * sd * np.array([0.25, 0.25, 0.25])
        steps += rng.standard_normal((n, len(sensors), 1)) * sd * up
        steps[0] = 0.0
        R = _rotvec_matrices(np.cumsum(steps, axis=0)) @ R
    q = matrix_to_quat(R)
    return np.stack([quat_continuous(q[:, k]) for k in range(len(sensors))], axis=1)


def _pose_offsets(motion, rng, sd, t_static: float, fade_s: float = 1.0):
    """The truth with the subject's imperfect calibration pose during the static part, faded out after."""
    from imukin.simulate.gait import _smootherstep
    vals = motion.values.copy()
    t = motion.time_s
    w = 1.0 - _smootherstep((t - t_static) / fade_s)
    off = {}
    for side in "rl":
        off[f"knee_angle_{side}"] = abs(rng.normal(0, sd))
        off[f"hip_flexion_{side}"] = rng.normal(0, sd)
        off[f"ankle_angle_{side}"] = rng.normal(0, sd)
    off["pelvis_tilt"] = rng.normal(0, sd)
    for j, d in off.items():
        vals[:, motion.labels.index(j)] += d * w
    return replace(motion, values=vals)


def _with_lead_in(chunk, static_row: np.ndarray, rate_hz: float, blend_s: float, lead_s: float):
    """[``lead_s`` of the static pose][``chunk`` faded in from it over ``blend_s``] (as
    :func:`imukin.simulate.trial` does, forward progression integrated), so that a recording starts at
    rest like a real one (sensor fusion initialises there). Returns (motion, first frame of ``chunk``)."""
    from imukin.simulate.gait import _smootherstep
    n = chunk.time_s.size
    lead = int(round(lead_s * rate_hz))
    t = np.arange(n) / rate_hz
    w = _smootherstep(t / blend_s)[:, None] if blend_s > 0 else np.ones((n, 1))
    vals = static_row[None] + w * (chunk.values - static_row[None])
    if "pelvis_tx" in chunk.labels and n > 1:
        k = chunk.labels.index("pelvis_tx")
        dx = np.diff(chunk.values[:, k])
        vals[:, k] = static_row[k] + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:, 0] + w[:-1, 0]) * dx)])
    allv = np.concatenate([np.repeat(static_row[None], lead, axis=0), vals])
    return replace(chunk, time_s=np.arange(lead + n) / rate_hz, values=allv), lead


def _sit_to_stand_available():
    try:
        from imukin.simulate.movements import SitToStandParams, sit_to_stand  # noqa: F401
        return True
    except ImportError:
        return False


def _sts_motion(spec, rate_hz, rng):
    from imukin.simulate.movements import SitToStandParams, sit_to_stand
    scale = float(rng.uniform(0.85, 1.2))
    knee = float(np.clip(rng.normal(90, 6), 75, 110))
    hip = float(np.clip(rng.normal(88, 5), 70, 105))
    p = SitToStandParams(seated_knee_deg=knee, seated_ankle_deg=float(np.clip(rng.normal(12, 3), 0, 25)),
                         seated_hip_deg=hip, lean_hip_deg=float(min(hip + rng.normal(16, 4), 120)),
                         lean_trunk_deg=float(np.clip(rng.normal(35, 6), 15, 55)),
                         seated_s=float(rng.uniform(1.0, 1.8)), lean_s=0.9 * scale, rise_s=1.4 * scale,
                         stand_s=float(rng.uniform(1.5, 2.5)))
    return sit_to_stand(rate_hz, p, height_m=spec.height_m, repetitions=1)


def _dataset_key(cfg: dict) -> str:
    from imukin import __version__
    blob = json.dumps({"cfg": cfg, "version": __version__, "format": 3}, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def simulate_subjects(n_subjects: int = 6, *, n_walking: int = 10, n_sit_to_stand: int = 4, walk_s: float = 12.0,
                      rate_hz: float = 100.0, errors: ImuErrorModel | None = None, seed: int = 0,
                      cache: bool = False, cache_dir=None, progress=None) -> Dataset:
    """Simulated subjects through the pipeline (see the module docstring).

    Each subject: a calibration recording (2 s static pose, imperfect, then 6 s walking) -> static-pose
    calibration with horizontal heading, refined on the walking; ``n_walking`` walking trials of
    ``walk_s`` s (consecutive stretches of one walk, each recorded from a 2 s standing start and faded
    in over one stride; the standing start is cut off) and ``n_sit_to_stand`` sit-to-stand-to-sit trials
    (when :mod:`imukin.simulate.movements` is there), each its own recording with fresh noise and drift,
    through orientation IK on the calibrated model. ``cache``: keep/reuse the result under
    :func:`default_cache_dir` (or ``cache_dir``). ``progress(done, total)`` after each subject.
    """
    em = errors or ImuErrorModel()
    if n_subjects < 1 or n_walking < 0 or n_sit_to_stand < 0 or n_walking + n_sit_to_stand < 1:
        raise InputError("need at least one subject and one trial")
    sts_ok = _sit_to_stand_available()
    raw = em.raw == "auto" and _raw_available()
    cfg = {"raw_signals": raw, "n_subjects": n_subjects, "n_walking": n_walking, "n_sit_to_stand": n_sit_to_stand if sts_ok else 0,
           "walk_s": walk_s, "rate_hz": rate_hz, "errors": asdict(em), "seed": seed}
    path = None
    if cache:
        path = Path(cache_dir).expanduser() if cache_dir else default_cache_dir() / "predict"
        path = path / f"subjects-{_dataset_key(cfg)}.npz"
        if path.exists():
            return _load_dataset(path)
    from imukin.calibration import CalibrationSettings, apply_calibration, refine_heading
    from imukin.ik import OrientationIK
    from imukin.model import load_osim
    from imukin.rotation import quat_to_matrix
    from imukin.simulate import lower_limb_osim, static_pose, trial as gait_trial, walking
    from imukin.simulate.demo import _forward_axis

    trials: list[Trial] = []
    errs = []
    specs = subject_specs(n_subjects, seed)
    sensors = list(IMU_SENSORS)
    with tempfile.TemporaryDirectory(prefix="imukin-predict-") as tmp:
        for si, spec in enumerate(specs):
            rng = np.random.default_rng([seed, si, 23])
            p_true = Path(tmp) / f"{spec.name}_imus.osim"
            p_gen = Path(tmp) / f"{spec.name}.osim"
            p_true.write_text(lower_limb_osim(spec.height_m, spec.mass_kg, imus=True))
            p_gen.write_text(lower_limb_osim(spec.height_m, spec.mass_kg, imus=False))
            truth_model, generic = load_osim(p_true), load_osim(p_gen)
            sta = {s: rng.normal(0.0, em.sta_gain_sd, (3, len(_STA_JOINTS[s]))) for s in sensors}
            # calibration recording
            cal_truth = gait_trial(static_s=2.0, walk_s=6.0, rate_hz=rate_hz, params=spec.gait, height_m=spec.height_m)
            cal_truth = _pose_offsets(cal_truth, rng, em.static_pose_sd_deg, 2.0)
            q_cal = _simulate_measured(truth_model, cal_truth, sensors, spec, em, sta, rng, raw)
            from imukin.io.table import ImuTable, SensorData
            table = ImuTable(cal_truth.time_s, rate_hz, {s: SensorData(quat=q_cal[:, k]) for k, s in enumerate(sensors)})
            st = CalibrationSettings(_SO, "pelvis_imu", _forward_axis(truth_model, "pelvis_imu"),
                                     static_window_s=(0.2, 1.8))
            import warnings
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cal = refine_heading(generic, table, st, sensors, movement_s=(2.0, 8.0)).calibration
            ik = OrientationIK(apply_calibration(generic, cal), sensors)
            motions = []
            if n_walking:
                n = int(round(walk_s * rate_hz))
                long = walking(n_walking * walk_s + 1.0, rate_hz, spec.gait, height_m=spec.height_m)
                still = static_pose(0.1, rate_hz, height_m=spec.height_m).values[0]
                for k in range(n_walking):
                    sl = slice(k * n, (k + 1) * n)
                    chunk = replace(long, time_s=np.arange(n) / rate_hz, values=long.values[sl].copy())
                    mot, first_frame = _with_lead_in(chunk, still, rate_hz, 1.0 / spec.gait.stride_hz, 2.0)
                    motions.append(("walking", f"walk{k + 1:02d}", mot, first_frame))
            if sts_ok:
                for k in range(n_sit_to_stand):
                    motions.append(("sit_to_stand", f"sts{k + 1:02d}", _sts_motion(spec, rate_hz, rng), 0))
            for activity, name, mot, a in motions:
                q = _simulate_measured(truth_model, mot, sensors, spec, em, sta, rng, raw)
                R = cal.R_world_to_ground @ quat_to_matrix(q)
                res = ik.solve(mot.time_s, R)
                est = np.column_stack([res.coordinate(j) for j in STORED_JOINTS])[a:]
                tru = np.column_stack([mot.column(j) for j in STORED_JOINTS])[a:]
                errs.append(est - tru)
                trials.append(Trial(np.asarray(mot.time_s[a:] - mot.time_s[a], float), float(rate_hz),
                                    list(STORED_JOINTS), est, tru, list(sensors), q[a:].astype(np.float64),
                                    spec.name, name, activity, None))
            if progress:
                progress(si + 1, n_subjects)
    e = np.concatenate(errs)
    info = {"generator": "imukin.predict.data.simulate_subjects", **cfg,
            "sit_to_stand": "imukin.simulate.movements.sit_to_stand" if sts_ok else
                            "not available (imukin.simulate.movements missing): walking only",
            "imu_simulation": (f"raw signals (imukin.simulate.simulate_imu, noise '{em.raw_noise}', soft tissue "
                               f"{em.raw_sta_deg:g} deg RMS) fused with {em.fusion} (9D), plus a movement-correlated "
                               "skin artefact" if raw else
                               "orientation level (simulate_orientations + white noise, movement-correlated skin "
                               "artefact, heading drift); no raw-signal fusion"),
            "subjects": [{"name": s.name, "height_m": round(s.height_m, 3), "mass_kg": round(s.mass_kg, 1),
                          "cadence_steps_min": round(s.gait.cadence_steps_min, 1),
                          "speed_m_s": round(s.gait.speed_m_s, 2), "heading_deg": round(s.heading_deg, 1),
                          "gait_seed": s.gait.seed} for s in specs],
            "imu_angle_rmse_deg": {j: float(np.sqrt(np.mean(e[:, k] ** 2))) for k, j in enumerate(STORED_JOINTS)}}
    ds = Dataset(trials, info)
    if path is not None:
        _save_dataset(ds, path)
    return ds


def _save_dataset(ds: Dataset, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    meta = []
    for i, t in enumerate(ds.trials):
        arrays[f"t{i}_time"] = t.time_s
        arrays[f"t{i}_imu"] = t.imu_angles
        if t.true_angles is not None:
            arrays[f"t{i}_true"] = t.true_angles
        if t.quats is not None:
            arrays[f"t{i}_quats"] = t.quats
        meta.append({"rate_hz": t.rate_hz, "joints": t.joints, "sensors": t.sensors, "subject": t.subject,
                     "name": t.name, "activity": t.activity})
    arrays["meta"] = np.array(json.dumps({"trials": meta, "info": ds.info}))
    fd, tmp = tempfile.mkstemp(prefix=".ds.", suffix=".npz", dir=path.parent)
    os.close(fd)
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _load_dataset(path: Path) -> Dataset:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        trials = []
        for i, m in enumerate(meta["trials"]):
            trials.append(Trial(z[f"t{i}_time"], m["rate_hz"], m["joints"], z[f"t{i}_imu"],
                                z[f"t{i}_true"] if f"t{i}_true" in z else None, m["sensors"],
                                z[f"t{i}_quats"] if f"t{i}_quats" in z else None, m["subject"], m["name"],
                                m["activity"], None))
    info = dict(meta["info"])
    info["cache"] = str(path)
    return Dataset(trials, info)
