"""Mis-posed calibration scenarios with a known truth (shared by tests/calibration and benchmarks/bench_calibration.py).

Truth: imukin's built-in lower-limb model with its IMUs (the pelvis IMU's heading axis tilted 30 deg and turned
14 deg out of the sagittal plane, as in test_native_heading), a static default pose of ``static_s`` then walking
or sit-to-stand. Mis-pose: during the static part only, every sensor's orientation is turned by ``mispose_deg``
about a random axis (its own frame): the static calibration then carries that error into every frame, as when
a subject stands a few degrees off the model's default pose. Data noise: white ``noise_deg`` per axis;
magnetic disturbance: each sensor's heading wanders (a sum of two slow sines, up to ``mag_deg``).
"""

from __future__ import annotations


import numpy as np
from scipy.spatial.transform import Rotation

from imukin.calibration import CalibrationSettings, apply_calibration, calibrate, refine_heading
from imukin.calibration.refine import RefineSettings, refine_mountings
from imukin.ik import OrientationIK
from imukin.io.files import atomic_write_text
from imukin.model import load_osim
from imukin.rotation import matrix_to_quat, quat_continuous, quat_to_matrix, space_fixed_xyz
from imukin.simulate import GaitParams, lower_limb_osim, simulate_orientations, trial

SO = (-np.pi / 2, 0.0, 0.0)
JOINTS = ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
          "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l",
          "lumbar_extension", "lumbar_bending", "lumbar_rotation"]
STATIC_S = 2.0


def models(d):
    atomic_write_text(d / "truth.osim", lower_limb_osim(imus=True), overwrite=True)
    atomic_write_text(d / "model.osim", lower_limb_osim(imus=False), overwrite=True)
    R_bs = (Rotation.from_euler("y", 14, degrees=True) * Rotation.from_euler("z", 30, degrees=True)
            * Rotation.from_euler("x", 20, degrees=True)).as_matrix()
    truth = load_osim(d / "truth.osim").with_sensor_frames({"pelvis_imu": ("pelvis", R_bs, np.array([-0.1, 0, 0]))})
    return truth, load_osim(d / "model.osim")


def walking_motion(seed=4, walk_s=8.0):
    return trial(static_s=STATIC_S, walk_s=walk_s, rate_hz=100.0, params=GaitParams(seed=seed))


def sit_to_stand_motion(rate_hz=100.0):
    """Standing still (the calibration pose) for STATIC_S, then sit-to-stand-to-sit faded in from it."""
    from imukin.apps.subjects import _with_lead_in
    from imukin.simulate import sit_to_stand, static_pose
    sts = sit_to_stand(rate_hz)
    still = static_pose(1.0, rate_hz)
    row = np.array([still.values[0, still.labels.index(lab)] for lab in sts.labels])
    m, _ = _with_lead_in(sts, row, rate_hz, 1.0, STATIC_S)
    return m


def data(truth, motion, *, mispose_deg=3.0, seed=0, noise_deg=1.0, mag_deg=0.0, heading_deg=40.0):
    """The IMU table of ``motion`` with the static part mis-posed (see the module docstring)."""
    table = simulate_orientations(truth, motion, heading_deg=heading_deg, sensor_to_opensim_rad=SO,
                                  noise_deg=noise_deg, seed=seed)
    rng = np.random.default_rng(1000 + seed)
    t = table.time_s
    static = t <= 1.5   # the calibration window (0, 1.5) s
    up = space_fixed_xyz(SO).T @ np.array([0.0, 1.0, 0.0])   # ground Y in the IMU world
    for s in table.names:
        R = quat_to_matrix(table.sensors[s].quat)
        if mispose_deg:
            ax = rng.standard_normal(3)
            ax /= np.linalg.norm(ax)
            R[static] = R[static] @ Rotation.from_rotvec(ax * np.radians(mispose_deg)).as_matrix()
        if mag_deg:
            f = rng.uniform(0.05, 0.3, 2)
            ph = rng.uniform(0, 2 * np.pi, 2)
            psi = np.radians(mag_deg) * 0.5 * (np.sin(2 * np.pi * f[0] * t + ph[0]) + np.sin(2 * np.pi * f[1] * t + ph[1]))
            R = Rotation.from_rotvec(up[None] * psi[:, None]).as_matrix() @ R
        table.sensors[s].quat = quat_continuous(matrix_to_quat(R))
    return table


def rmse(res, motion, t0=STATIC_S + 0.5):
    sel = motion.time_s >= t0
    return np.array([np.sqrt(np.nanmean((res.coordinate(j)[sel] - motion.column(j)[sel]) ** 2)) for j in JOINTS])


def solve(model, table, cal):
    m = apply_calibration(model, cal)
    R = np.stack([cal.data_rotation(s) @ quat_to_matrix(table.sensors[s].quat) for s in table.names], axis=1)
    return OrientationIK(m, table.names).solve(table.time_s, R)


def methods(model, truth, motion, table, by_hand, refine_settings=None):
    """{method: (rmse per JOINTS, calibration)} for the four methods of the comparison."""
    st = CalibrationSettings(SO, "pelvis_imu", "x", heading="horizontal", static_window_s=(0.0, 1.5))
    out = {}
    static = calibrate(model, table, st)
    out["static"] = (rmse(solve(model, table, static), motion), static)
    head = refine_heading(model, table, st).calibration
    out["static+heading"] = (rmse(solve(model, table, head), motion), head)
    mv = refine_mountings(model, table, head, settings=refine_settings, static_window_s=st.static_window_s)
    out["static+heading+movement"] = (rmse(solve(model, table, mv.calibration), motion), mv)
    # OpenSense with the heading removed by hand: data in the model's heading, first sample, no base IMU
    os_cal = calibrate(model, by_hand, CalibrationSettings(SO, None, "x", heading="opensense"))
    out["opensense-by-hand"] = (rmse(solve(model, by_hand, os_cal), motion), os_cal)
    return out


