"""`imukin demo` end to end: outputs exist, angles match the truth, earlier results are never overwritten."""

from __future__ import annotations

import numpy as np

from imukin.io import read_mot
from imukin.apps.demo import JOINTS, run_demo


def test_demo_outputs_and_no_clobbering(tmp_path):
    out = tmp_path / "demo"
    lines = run_demo(out, walk_s=4.0, predict=False)
    for f in ("model.osim", "model_calibrated.osim", "walk_orientations.sto", "ik_walk.mot", "ik_sit_to_stand.mot",
              "joint_angles_walk.png", "joint_angles_sit_to_stand.png", "summary.txt", "report.html"):
        assert (out / f).exists(), f
    assert len(list((out / "raw" / "walk").glob("*.txt"))) == 8
    est, truth = read_mot(out / "ik_walk.mot"), read_mot(out / "walk_truth.mot")
    rms = [np.sqrt(np.mean((est.column(j) - truth.column(j)) ** 2)) for j in JOINTS]
    assert max(rms) < 1.5
    assert any("RMSE" in line for line in lines)
    html = (out / "report.html").read_text()   # the walking against its truth: validation section and plots
    assert 'id="validation"' in html and '"ba-knee_angle_r"' in html and f"report -> {out / 'report.html'}" in lines
    before = (out / "summary.txt").read_text()
    run_demo(out, walk_s=4.0, predict=False)
    assert (out / "summary.txt").read_text() == before
    assert len(list(out.glob("run-*"))) == 1
