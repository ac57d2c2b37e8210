"""Native calibrate + IK on synthetic walking with a known truth and a tilted, turned base IMU."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.calibration import CalibrationSettings, apply_calibration, calibrate
from imukin.ik import OrientationIK
from imukin.io import write_sto, read_mot
from imukin.io._files import atomic_write_text
from imukin.model import load_osim
from imukin.rotation import quat_to_matrix, space_fixed_xyz
from imukin.simulate import GaitParams, lower_limb_osim, simulate_orientations, trial
from imukin.workflow import native_calibrate, native_ik

JOINTS = ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
          "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l"]
SO = (-np.pi / 2, 0.0, 0.0)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("native")
    atomic_write_text(d / "truth.osim", lower_limb_osim(imus=True))
    atomic_write_text(d / "model.osim", lower_limb_osim(imus=False))
    truth = load_osim(d / "truth.osim")
    # pelvis IMU whose x axis (the heading axis) is tilted 30 deg up and turned 14 deg out of the sagittal plane
    R_bs = (Rotation.from_euler("y", 14, degrees=True) * Rotation.from_euler("z", 30, degrees=True)
            * Rotation.from_euler("x", 20, degrees=True)).as_matrix()
    truth = truth.with_sensor_frames({"pelvis_imu": ("pelvis", R_bs, np.array([-0.1, 0.0, 0.0]))})
    motion = trial(static_s=2.0, walk_s=8.0, rate_hz=100.0, params=GaitParams(seed=4))
    return d, truth, motion


def _rms(mot, motion):
    return np.array([np.sqrt(np.mean((mot.column(j) - motion.column(j)) ** 2)) for j in JOINTS])


def _opensense(d, truth, motion, table, base_imu="pelvis_imu"):
    """OpenSense's method: 3-D heading angle from the first sample; IK ignores the heading."""
    model = load_osim(d / "model.osim")
    cal = calibrate(model, table, CalibrationSettings(SO, base_imu, "x", heading="opensense"))
    m = apply_calibration(model, cal)
    ik = OrientationIK(m, table.names)
    res = ik.solve(table.time_s, space_fixed_xyz(SO) @ quat_to_matrix(table.orientations()))
    return res.to_motion()


def _native(d, name, table):
    write_sto(table, d / f"{name}.sto", overwrite=True)
    native_calibrate(d / "model.osim", d / f"{name}.sto", d / f"{name}_cal.osim", base_imu="pelvis_imu",
                     base_heading="x", sensor_to_opensim_deg=np.degrees(SO), static_window_s=(0.0, 1.5),
                     overwrite=True)
    native_ik(d / f"{name}_cal.osim", d / f"{name}.sto", d / f"{name}.mot", overwrite=True)
    return read_mot(d / f"{name}.mot")


def test_clean_data_recovers_truth(world):
    d, truth, motion = world
    table = simulate_orientations(truth, motion, heading_deg=40.0, sensor_to_opensim_rad=SO)
    rms = _rms(_native(d, "clean", table), motion)
    assert rms.max() < 0.1, dict(zip(JOINTS, rms.round(3)))
    # OpenSense's 3-D heading is wrong on the same data
    assert _rms(_opensense(d, truth, motion, table), motion).mean() > 2 * rms.mean()


def test_noisy_data_no_worse_than_opensense(world):
    d, truth, motion = world
    noisy = simulate_orientations(truth, motion, heading_deg=40.0, sensor_to_opensim_rad=SO, noise_deg=1.0, seed=7)
    ours = _rms(_native(d, "noisy", noisy), motion)
    theirs = _rms(_opensense(d, truth, motion, noisy), motion)
    # averaged over the joints imukin is better; per joint it is never more than 0.1 deg worse
    # (per-frame noise dominates; see the closing note of issue 2 for the one joint where it is worse)
    assert ours.mean() < theirs.mean(), (ours.round(3), theirs.round(3))
    assert np.all(ours <= theirs + 0.1), (ours.round(3), theirs.round(3))
    # OpenSense with the heading removed by hand: same noise, data already in the model's heading, no base IMU
    by_hand = simulate_orientations(truth, motion, heading_deg=0.0, sensor_to_opensim_rad=SO, noise_deg=1.0, seed=7)
    ideal = _rms(_opensense(d, truth, motion, by_hand, base_imu=None), motion)
    assert ours.mean() <= ideal.mean() + 0.1, (ours.mean(), ideal.mean())
