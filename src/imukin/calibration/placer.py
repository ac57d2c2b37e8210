"""Sensor-to-segment calibration from a static pose (OpenSense IMUPlacer semantics).

Steps (OpenSim 4.6 ``IMUPlacer``): rotate the data by ``sensor_to_opensim``
(space-fixed X-Y-Z angles); optionally correct heading so the base IMU's
heading axis points along the base segment's +X in ground; put the model in
its default pose; for each sensor ``<body>_imu`` set R_BS = R_GB^T R_GS.

imukin differs from OpenSense only where asked: ``heading="opensense"``
reproduces its 3-D angle between the axes (wrong when the axis is tilted);
``heading="horizontal"`` uses the angle between their horizontal projections.
Averaging over a static window replaces the single first sample when given.
"""

from __future__ import annotations

import difflib
import warnings
from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError
from imukin.io.table import ImuTable
from imukin.model import Model
from imukin.rotation import axis_rotation, matrix_to_quat, quat_to_matrix, space_fixed_xyz, quat_continuous, quat_angle, quat_mul, quat_conj
from imukin.rotation import check_angle_unit, matrix_to_body_fixed_xyz

_Y_AXIS = np.array([0.0, 1.0, 0.0])   # OpenSim's vertical: heading turns about it

__all__ = ["CalibrationSettings", "Calibration", "calibrate", "heading_rotation", "average_quaternions"]

_AXES = {"x": (0, 1.0), "-x": (0, -1.0), "y": (1, 1.0), "-y": (1, -1.0), "z": (2, 1.0), "-z": (2, -1.0)}


@dataclass
class CalibrationSettings:
    """sensor_to_opensim_rad: space-fixed X-Y-Z angles [rad] from IMU world to OpenSim ground;
    base_imu: label of the heading reference IMU (None: no heading correction);
    base_heading_axis: 'x', '-x', 'y', '-y', 'z' or '-z' of the base IMU;
    heading: 'opensense' (3-D angle, as OpenSim 4.6) or 'horizontal' (projection);
    static_window_s: (t0, t1) to average over, or None for the first sample (OpenSense);
    still_threshold_deg: warn when a sensor turns more than this inside the window;
    sensor_heading_rad: per-sensor rotation [rad] about the IMU world's vertical applied to that sensor's data
    first (6D data: every sensor's earth frame has its own heading; see refine_sensor_headings)."""

    sensor_to_opensim_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_imu: str | None = None
    base_heading_axis: str = "z"
    heading: str = "horizontal"
    static_window_s: tuple[float, float] | None = None
    still_threshold_deg: float = 2.0
    sensor_heading_rad: dict[str, float] | None = None

    def __post_init__(self):
        if self.base_heading_axis.lower() not in _AXES:
            raise InputError(f"base heading axis {self.base_heading_axis!r} is not one of x, -x, y, -y, z, -z")
        if self.heading not in ("opensense", "horizontal"):
            raise InputError(f"heading method {self.heading!r} must be 'opensense' or 'horizontal'")
        if len(tuple(self.sensor_to_opensim_rad)) != 3:
            raise InputError(f"sensor_to_opensim_rad must be 3 angles [rad], got {self.sensor_to_opensim_rad!r}")
        self.sensor_to_opensim_rad = check_angle_unit(self.sensor_to_opensim_rad, "rad",
                                                      what="CalibrationSettings.sensor_to_opensim_rad")


@dataclass
class Calibration:
    """Result: per-sensor rotation of the sensor in its body (3,3), the heading angle [rad]
    applied about ground Y, the rotation R_data (IMU world -> model ground incl. heading), and a report."""

    body_of: dict[str, str]
    R_body_sensor: dict[str, np.ndarray]
    heading_rad: float
    R_world_to_ground: np.ndarray
    sensor_to_opensim_rad: tuple[float, float, float]
    heading_method: str
    base_imu: str | None
    base_heading_axis: str
    axis_tilt_deg: float | None = None
    motion_deg: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    sensor_heading_rad: dict[str, float] = field(default_factory=dict)
    refinement: dict | None = None   # what a movement refinement changed (MovementRefinement.record())
    # the static pose used: the window asked for (t0, t1) [s], None for the first sample (OpenSense); the times
    # [s] of the first and last sample it held (the same time twice for the first sample) and their count
    static_window_s: tuple[float, float] | None = None
    static_samples_s: tuple[float, float] | None = None
    static_samples: int = 0

    def data_rotation(self, sensor: str) -> np.ndarray:
        """(3,3) rotation taking this sensor's data from its IMU world frame to model ground."""
        psi = self.sensor_heading_rad.get(sensor, 0.0)
        if psi == 0.0:
            return self.R_world_to_ground
        return self.R_world_to_ground @ world_vertical_rotation(self.sensor_to_opensim_rad, psi)

    def report_lines(self) -> list[str]:
        out = []
        if self.base_imu:
            out.append(f"heading correction {np.degrees(self.heading_rad):+.2f} deg about ground Y "
                       f"(base {self.base_imu} axis {self.base_heading_axis}, method {self.heading_method}"
                       + (f", axis {self.axis_tilt_deg:.1f} deg from horizontal" if self.axis_tilt_deg is not None else "")
                       + ")")
        else:
            out.append("no heading correction (no base IMU)")
        for s, R in self.R_body_sensor.items():
            e = np.degrees(matrix_to_body_fixed_xyz(R))
            mv = self.motion_deg.get(s)
            out.append(f"{s:>16s} on {self.body_of[s]:<12s} X-Y-Z {e[0]:8.2f} {e[1]:8.2f} {e[2]:8.2f} deg"
                       + (f"  (moved {mv:.2f} deg in window)" if mv is not None else ""))
        out.extend(self.notes)
        return out


def average_quaternions(q: np.ndarray) -> np.ndarray:
    """Markley's average of (N,4) unit quaternions (eigenvector of sum q q^T); NaN rows skipped."""
    q = q[np.all(np.isfinite(q), axis=1)]
    if q.shape[0] == 0:
        raise InputError("no valid orientation samples in the static window")
    M = q.T @ q
    w, v = np.linalg.eigh(M)
    out = v[:, -1]
    return out if out[0] >= 0 else -out


def world_vertical_rotation(sensor_to_opensim_rad, psi: float) -> np.ndarray:
    """Rotation by ``psi`` [rad] about the IMU world's vertical (the axis that sensor_to_opensim maps to ground Y)."""
    from scipy.spatial.transform import Rotation
    v = space_fixed_xyz(sensor_to_opensim_rad).T @ np.array([0.0, 1.0, 0.0])
    return Rotation.from_rotvec(v * psi).as_matrix()


def heading_rotation(R_base_ground: np.ndarray, axis: str, segment_x_ground: np.ndarray, method: str):
    """Angle [rad] about ground Y that turns the base IMU's heading axis onto the segment's +X.

    OpenSense: angle = acos(a . x) with the sign of (a x x)_y, 3-D vectors.
    Horizontal: the same on the projections onto the ground X-Z plane.
    Returns (angle, tilt of the axis from horizontal in degrees)."""
    k, sgn = _AXES[axis.lower()]
    a = sgn * R_base_ground[:, k]
    x = np.asarray(segment_x_ground, float)
    tilt = float(np.degrees(np.arcsin(np.clip(abs(a[1]) / np.linalg.norm(a), 0, 1))))
    if method == "horizontal":
        a = np.array([a[0], 0.0, a[2]])
        x = np.array([x[0], 0.0, x[2]])
        if np.linalg.norm(a) < 1e-6:
            raise InputError(f"base IMU heading axis {axis} is vertical: it cannot give a heading",
                             hint="choose another --base-heading axis")
        a /= np.linalg.norm(a)
        x /= np.linalg.norm(x)
        ang = float(np.arctan2(np.cross(a, x)[1], np.dot(a, x)))
    else:
        ang = float(np.arccos(np.clip(np.dot(a, x), -1.0, 1.0)))
        if np.cross(a, x)[1] < 0:
            ang = -ang
    return ang, tilt



def calibrate(model: Model, table: ImuTable, settings: CalibrationSettings | None = None,
              sensors: list[str] | None = None, heading_rad: float | None = None) -> Calibration:
    """Compute the sensor-to-segment rotations of ``sensors`` (default: every column of the table).

    ``heading_rad`` imposes the heading angle (used by :func:`refine_heading`)."""
    st = settings or CalibrationSettings()
    names = sensors or table.names
    body_of = {}
    for s in names:
        if not s.endswith("_imu"):
            raise InputError(f"sensor label '{s}' does not end in '_imu', so no body can be found for it",
                             path=table.source.get("path"), hint="name columns <body>_imu (OpenSense convention)")
        b = s[:-4]
        if b not in model.bodies:
            near = difflib.get_close_matches(s, [f"{x}_imu" for x in model.bodies], n=1)
            raise InputError(f"sensor '{s}': the model has no body '{b}'", path=table.source.get("path"),
                             hint=(f"did you mean '{near[0]}'? " if near else "") + f"bodies: {', '.join(model.bodies)}")
        body_of[s] = b
    if st.base_imu and st.base_imu not in table.sensors:
        raise InputError(f"base IMU '{st.base_imu}' is not in the orientation data (has: {', '.join(table.names)})",
                         path=table.source.get("path"))
    q_all = table.orientations(names)
    motion = {}
    if st.static_window_s is None:
        idx = np.array([0])
    else:
        t0, t1 = st.static_window_s
        idx = np.flatnonzero((table.time_s >= t0) & (table.time_s <= t1))
        if idx.size == 0:
            raise InputError(f"static window {t0}-{t1} s holds no samples (data span {table.time_s[0]:.3f}-"
                             f"{table.time_s[-1]:.3f} s)", path=table.source.get("path"))
    qs = {}
    notes = []
    for k, s in enumerate(names):
        qw = q_all[idx, k]
        if not np.all(np.isfinite(qw[0])) and idx.size == 1:
            raise InputError("orientation at the calibration sample is missing (NaN)", sensor=s,
                             path=table.source.get("path"), hint="give a static window with valid samples")
        qm = average_quaternions(quat_continuous(qw)) if idx.size > 1 else qw[0]
        if idx.size > 1:
            # block means (0.1 s) so that sensor noise is not mistaken for movement
            ok = qw[np.all(np.isfinite(qw), axis=1)]
            ok = ok * np.sign(ok @ qm)[:, None]
            nb = max(1, int(round(0.1 * table.rate_hz)))
            starts = range(0, max(len(ok) - nb, 0) + 1, nb)  # whole blocks only
            blocks = np.array([average_quaternions(ok[i:i + nb]) for i in starts])
            dev = quat_angle(quat_mul(quat_conj(qm[None]), blocks))
            motion[s] = float(np.degrees(dev.max()))
            if motion[s] > st.still_threshold_deg:
                notes.append(f"{s} moved up to {motion[s]:.1f} deg inside the static window; "
                             "the subject was probably not still")
                warnings.warn(notes[-1], stacklevel=2)
        qs[s] = qm
    R_so = space_fixed_xyz(st.sensor_to_opensim_rad)
    sh = {k: float(v) for k, v in (st.sensor_heading_rad or {}).items()}
    Rg = {s: R_so @ world_vertical_rotation(st.sensor_to_opensim_rad, sh.get(s, 0.0)) @ quat_to_matrix(qs[s])
          for s in names}
    q_def = model.default_q
    Rb, _ = model.forward_kinematics(q_def[None], list(model.bodies))
    Rbody = {b: Rb[0, i] for i, b in enumerate(model.bodies)}
    heading = 0.0
    tilt = None
    if st.base_imu:
        base_body = st.base_imu[:-4] if st.base_imu.endswith("_imu") else st.base_imu
        if base_body not in Rbody:
            raise InputError(f"base IMU '{st.base_imu}' names no body of the model")
        heading, tilt = heading_rotation(Rg[st.base_imu], st.base_heading_axis, Rbody[base_body][:, 0], st.heading)
        if st.heading == "opensense" and tilt > 10.0:
            notes.append(f"base IMU heading axis is {tilt:.1f} deg from horizontal; OpenSense's 3-D heading "
                         f"angle is then off by up to {abs(np.degrees(heading) - np.degrees(heading_rotation(Rg[st.base_imu], st.base_heading_axis, Rbody[base_body][:, 0], 'horizontal')[0])):.1f} deg "
                         "(use --horizontal-heading)")
            warnings.warn(notes[-1], stacklevel=2)
    if heading_rad is not None:
        heading = float(heading_rad)
    R_h = axis_rotation(_Y_AXIS, heading)
    R_bs = {s: Rbody[body_of[s]].T @ R_h @ Rg[s] for s in names}
    return Calibration(body_of, R_bs, heading, R_h @ R_so, tuple(st.sensor_to_opensim_rad), st.heading,
                       st.base_imu, st.base_heading_axis, tilt, motion, notes, {s: sh[s] for s in names if s in sh},
                       static_window_s=None if st.static_window_s is None else tuple(map(float, st.static_window_s)),
                       static_samples_s=(float(table.time_s[idx[0]]), float(table.time_s[idx[-1]])),
                       static_samples=int(idx.size))


def apply_calibration(model: Model, calibration: Calibration) -> Model:
    """The model with the calibrated ``<body>_imu`` frames (at each body's mass centre, as IMUPlacer)."""
    return model.with_sensor_frames({s: (calibration.body_of[s], R, model.bodies[calibration.body_of[s]])
                                     for s, R in calibration.R_body_sensor.items()})
