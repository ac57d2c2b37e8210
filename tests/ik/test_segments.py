"""Segment-pair solving with each estimator on the OpenSense example and on simulated data."""

from __future__ import annotations

import numpy as np
import pytest

from imukin.ik import OrientationIK
from imukin.ik.estimators import METHODS, EstimatorParams
from imukin.ik.segments import segment_joints, solve_segments
from imukin.io import read_sto
from imukin.model import load_osim
from imukin.rotation import quat_to_matrix, space_fixed_xyz
from tests.conftest import ORIENT, REFERENCE, need


@pytest.fixture(scope="module")
def example():
    model = load_osim(need(REFERENCE / "Rajagopal_2015_calibrated.osim"))
    table = read_sto(need(ORIENT))
    S = sorted(table.names, key=model.frame_index)
    R = space_fixed_xyz([-np.pi / 2, 0, 0]) @ quat_to_matrix(table.orientations(S))[:400]
    return model, table.time_s[:400], S, R


def test_segment_pairs_of_rajagopal(example):
    model, _, S, _ = example
    pairs = {j.name: j.coordinates for j in segment_joints(model, S)}
    assert pairs["pelvis->femur_r"] == ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r"]
    assert pairs["femur_r->tibia_r"] == ["knee_angle_r"]
    assert pairs["tibia_r->calcn_r"] == ["ankle_angle_r"]  # subtalar is locked, the talus has no IMU
    assert pairs["ground->pelvis"] == ["pelvis_tilt", "pelvis_list", "pelvis_rotation"]


def test_each_method_on_the_example_reports_differences(example):
    model, t, S, R = example
    res = {m: solve_segments(model, t, R, S, m, EstimatorParams(learning_rate=0.1)) for m in METHODS}
    hips = [model.coord_index(c) for c in ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r")]
    for m in ("euler", "generalized"):  # 3-DOF: every target is inside the DOF, the methods agree
        np.testing.assert_allclose(res[m].q[:, hips], res["exact"].q[:, hips], atol=np.radians(1e-4))
    knee = model.coord_index("knee_angle_r")
    d = {m: np.degrees(np.sqrt(np.mean((res[m].q[:, knee] - res["exact"].q[:, knee]) ** 2))) for m in METHODS}
    # the cost on G counts off-axis motion as flexion; Euler's and BCH's projections stay close
    assert d["generalized"] > d["euler"] and d["euler"] < 2.0 and np.isfinite(list(d.values())).all()


def test_exact_segment_pairs_on_model_generated_data_match_truth(example):
    """Sensors moved by the model itself: every segment-pair angle is recovered (knee splines frozen aside)."""
    model, t, S, _ = example
    rng = np.random.default_rng(0)
    q = np.tile(model.default_q, (200, 1))
    for name in ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "ankle_angle_r", "lumbar_extension",
                 "pelvis_tilt", "pelvis_rotation"):
        q[:, model.coord_index(name)] = rng.uniform(-0.3, 0.3, 200)
    q = model.complete(q)
    Rs, _ = model.forward_kinematics(q, S)
    res = solve_segments(model, np.arange(200) / 100, Rs, S, "exact")
    for name in ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "ankle_angle_r", "lumbar_extension"):
        i = model.coord_index(name)
        np.testing.assert_allclose(res.q[:, i], q[:, i], atol=1e-9, err_msg=name)


def test_ik_cli_method_option(tmp_path):
    from imukin.cli.main import main
    from imukin.io import read_mot
    from imukin.apps.demo import run_demo
    run_demo(tmp_path / "d", walk_s=3.0, predict=False, report=False)
    d = tmp_path / "d"
    for m in ("euler", "generalized", "riemannian"):
        assert main(["ik", "--model", str(d / "model_calibrated.osim"), "--orientations", str(d / "walk_orientations.sto"),
                     "--method", m, "-o", str(tmp_path / f"{m}.mot")]) == 0
        est, truth = read_mot(tmp_path / f"{m}.mot"), read_mot(d / "walk_truth.mot")
        rms = np.sqrt(np.mean((est.column("knee_angle_r") - truth.column("knee_angle_r")) ** 2))
        assert rms < 2.0, (m, rms)
