"""imukin bench dual-imu: the joint-angle split against analytic joints, and the bench on a real trial."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.apps.dual_imu_bench import joint_angles, joint_frame, run_trial
from imukin.cli.main import main
from imukin.io import read_mot
from tests.conftest import SHARED, need

DATA = SHARED / "dual_imu_joint"


def rx(a):
    return Rotation.from_euler("x", np.asarray(a)[..., None]).as_matrix()


def ry(a):
    return Rotation.from_euler("y", np.asarray(a)[..., None]).as_matrix()


def test_hinge_angles_of_a_universal_joint_without_gimbal_lock():
    A = Rotation.random(random_state=1).as_matrix()
    R0 = Rotation.random(random_state=2).as_matrix()
    t = np.linspace(0, 10, 800)
    a1, a2 = np.radians(170) * np.sin(t), np.radians(89) * np.sin(1.3 * t + 0.4)   # through ±89 deg
    R = A @ rx(a1) @ ry(a2) @ A.T @ R0
    got = joint_angles(R, A, R0, 2)
    np.testing.assert_allclose(got[:, 0], np.degrees(a1), atol=1e-9)
    np.testing.assert_allclose(got[:, 1], np.degrees(a2), atol=1e-9)


def test_euler_angles_of_a_three_dof_joint():
    A = Rotation.random(random_state=3).as_matrix()
    R0 = np.eye(3)
    ang = np.radians(np.column_stack([np.linspace(-60, 60, 50), np.linspace(40, -40, 50), np.linspace(-30, 70, 50)]))
    R = A @ Rotation.from_euler("XYZ", ang).as_matrix() @ A.T
    np.testing.assert_allclose(joint_angles(R, A, R0, 3)[:, :3], np.degrees(ang), atol=1e-9)


def test_universal_joint_axes_identified_from_the_relative_orientations():
    j1 = np.array([0.0, 1.0, 0.0])
    C = Rotation.from_euler("x", 0.3).as_matrix() @ Rotation.from_euler("z", 0.5).as_matrix()
    j2 = C.T @ np.array([0.0, 0.0, 1.0])               # perpendicular to j1 at the zero pose (C j2 = z)
    t = np.linspace(0, 20, 1000)
    a, b = 1.2 * np.sin(t) * np.sin(0.31 * t), 0.9 * np.sin(0.7 * t)
    R = np.stack([Rotation.from_rotvec(j1 * x).as_matrix() @ C @ Rotation.from_rotvec(j2 * y).as_matrix()
                  for x, y in zip(a, b)])
    A, R0 = joint_frame(R, 2)
    assert abs(abs(A[:, 0] @ j1) - 1) < 1e-6 and abs(abs(A[:, 1] @ (C @ j2)) - 1) < 1e-6
    got = joint_angles(R, A, R0, 2)
    s1, s2 = np.sign(A[:, 0] @ j1), np.sign(A[:, 1] @ (C @ j2))
    np.testing.assert_allclose(got[:, 0], s1 * np.degrees(a - a[0]), atol=1e-5)
    np.testing.assert_allclose(got[:, 1], s2 * np.degrees(b - b[0]), atol=1e-5)


def test_real_hinge_trial_through_compare():
    tr = run_trial(need(DATA / "data_1D_01.mat"))
    c = tr.comparison
    assert tr.n_dof == 1 and c.names == ["dof1", "rotation_angle"]
    assert abs(c.lag_s) < 0.02                       # one clock: xcorr finds no lag worth a sample (20 ms)
    # the Vicon hinge angle is the signed rotation since the first frame (scipy, from the raw quaternions)
    import scipy.io as sio
    d = sio.loadmat(DATA / "data_1D_01.mat", squeeze_me=True, struct_as_record=False)["data"]
    q1, q2 = (Rotation.from_quat(d.ref[:, k:k + 4], scalar_first=True) for k in (0, 4))
    rel = q1.inv() * q2
    rv = (rel * rel[0].inv()).as_rotvec()
    mag = np.degrees(np.linalg.norm(rv, axis=1))
    np.testing.assert_allclose(np.abs(tr.optical.column("dof1")), mag, atol=0.1 + 0.02 * mag.max())
    np.testing.assert_allclose(tr.optical.column("rotation_angle"), mag, atol=1e-6)
    s = c.stats("dof1")
    assert s.r2 > 0.99 and s.rmse < 4.0                   # measured 3.47 deg (a 4-frame Vicon glitch at 14.9 s)


def test_bench_cli_bad_trial_named_others_written(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    (data / "data_1D_01.mat").symlink_to(need(DATA / "data_1D_01.mat"))
    (data / "data_2D_09.mat").write_bytes(b"not a mat file")
    out = tmp_path / "out"
    assert main(["bench", "dual-imu", str(data), "-o", str(out), "--json"]) == 2
    so, err = capsys.readouterr()
    errs = [ln for ln in err.splitlines() if ln.startswith("imukin: error:")]
    assert len(errs) == 2 and "data_2D_09.mat" in errs[0] and "1 of 2 trials not scored" in errs[1]
    doc = json.loads((out / "dual_imu.json").read_text())
    assert [t["trial"] for t in doc["trials"]] == ["data_1D_01"] and "data_2D_09.mat" in doc["failed"][0]
    imu = read_mot(out / "data_1D_01" / "imu_angles.mot")
    assert imu.labels == ["dof1", "rotation_angle"] and (out / "data_1D_01" / "overlay_dof1.png").exists()
    assert so == ""


def test_bench_cli_json_purity(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    (data / "data_1D_01.mat").symlink_to(need(DATA / "data_1D_01.mat"))
    assert main(["bench", "dual-imu", str(data), "-o", str(tmp_path / "o"), "--json"]) == 0
    so, err = capsys.readouterr()
    doc = json.loads(so)
    assert doc["trials"][0]["comparison"]["coordinates"][0]["name"] == "dof1" and "dof1: RMSE" in err
