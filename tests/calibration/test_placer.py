"""Calibration against OpenSim 4.6's IMUPlacer output, and the heading methods on analytic cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.calibration import CalibrationSettings, average_quaternions, calibrate, heading_rotation
from imukin.io import read_sto
from imukin.model import load_osim
from imukin.rotation import rotation_angle
from tests.conftest import EXAMPLE, ORIENT, REFERENCE, need


def test_sensor_to_segment_matches_imuplacer():
    model = load_osim(need(EXAMPLE / "Rajagopal_2015.osim"))
    ref = load_osim(need(REFERENCE / "Rajagopal_2015_calibrated.osim"))
    table = read_sto(need(ORIENT))
    cal = calibrate(model, table, CalibrationSettings((-np.pi / 2, 0, 0), "pelvis_imu", "z", heading="opensense"))
    assert np.degrees(cal.heading_rad) == pytest.approx(113.31, abs=0.01)  # README: OpenSim applied 113.31 deg
    for s, R in cal.R_body_sensor.items():
        node = ref.nodes[ref.frame_index(s)]
        assert np.degrees(rotation_angle(R.T @ node.ops[0].R)) < 0.05
        np.testing.assert_allclose(node.ops[0].p, model.bodies[s[:-4]])


def test_heading_methods_on_tilted_axis():
    # base IMU's z axis: 40 deg heading, tilted 30 deg up out of the horizontal plane
    yaw, tilt = np.radians(40), np.radians(30)
    a = np.array([np.cos(tilt) * np.cos(yaw), np.sin(tilt), -np.cos(tilt) * np.sin(yaw)])
    # build a rotation whose z column is a
    z = a
    x = np.cross([0, 1, 0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    h, t = heading_rotation(R, "z", np.array([1.0, 0, 0]), "horizontal")
    assert np.degrees(h) == pytest.approx(-40.0, abs=1e-9) or np.degrees(h) == pytest.approx(40.0, abs=1e-9)
    assert t == pytest.approx(30.0, abs=1e-9)
    h3, _ = heading_rotation(R, "z", np.array([1.0, 0, 0]), "opensense")
    # OpenSense's 3-D angle: acos(cos(tilt) cos(yaw))
    assert abs(h3) == pytest.approx(np.arccos(np.cos(tilt) * np.cos(yaw)), abs=1e-12)
    # rotating the axis by the horizontal heading brings it into the X-Y plane
    Ry = Rotation.from_rotvec([0, h, 0]).as_matrix()
    assert abs((Ry @ a)[2]) < 1e-12 and (Ry @ a)[0] > 0


def test_average_quaternions_matches_scipy_mean():
    rng = np.random.default_rng(1)
    base = Rotation.from_rotvec([0.3, -0.2, 0.5])
    qs = (base * Rotation.from_rotvec(rng.normal(0, 0.02, (200, 3)))).as_quat(scalar_first=True)
    qs[::2] *= -1  # sign flips must not matter
    mean = average_quaternions(qs)
    ref = Rotation.from_quat(qs, scalar_first=True).mean().as_quat(scalar_first=True)
    assert min(np.abs(mean - ref).max(), np.abs(mean + ref).max()) < 1e-9


def test_bad_labels_and_base_imu():
    from imukin.errors import InputError
    model = load_osim(need(EXAMPLE / "Rajagopal_2015.osim"))
    table = read_sto(need(ORIENT))
    with pytest.raises(InputError, match="base IMU 'chest_imu'"):
        calibrate(model, table, CalibrationSettings(base_imu="chest_imu"))
    table.sensors["wrist"] = table.sensors["pelvis_imu"]
    with pytest.raises(InputError, match="'wrist' does not end in '_imu'"):
        calibrate(model, table)
