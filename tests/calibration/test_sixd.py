"""Whole-body 6D (no magnetometer): per-sensor headings from the joint-centre accelerations, against 9D on the
same simulated trial (raw signals from imukin.simulate.simulate_imu, fused by VQF; truth: the simulated motion)."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

import tests.calibration.mispose as M
import tests.calibration.sixd_sim as S
from imukin.calibration import CalibrationSettings, refine_sensor_headings
from imukin.calibration.joint_heading import joint_centre_heading
from imukin.errors import InputError
from imukin.rotation import quat_to_matrix, space_fixed_xyz


@pytest.fixture(scope="module")
def world():
    d = Path(tempfile.mkdtemp())
    truth, model = M.models(d)
    return truth, model, M.walking_motion(walk_s=10.0)


def _yaw_error(sim, tab, s, sel):
    """Heading [rad] of sensor s's fused earth frame relative to the simulator's ground (about ground Y)."""
    R_so = space_fixed_xyz(np.radians(S.SO_DEG))
    D = R_so @ quat_to_matrix(tab.sensors[s].quat[sel]) @ np.swapaxes(quat_to_matrix(sim.truth.sensors[s].quat[sel]), 1, 2)
    return np.arctan2(D[:, 0, 2], D[:, 2, 2]).mean()


@pytest.mark.parametrize("seed", [0, 1])
def test_6d_whole_body_within_1_5x_of_9d(world, seed):
    """Issue 13 item 3: per-sensor headings, 6D mean RMSE over hip, knee, ankle and lumbar coordinates at most
    1.5x the 9D mean on the same trial (both static + base-IMU heading; with the movement refinement of the
    mountings on top the ratio is not met on every seed, docs/calibration.md); without per-sensor headings the
    6D error is far larger."""
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        e9 = S.errors(model, truth, motion, seed, mag=True, sim=sim)
        e6 = S.errors(model, truth, motion, seed, mag=False, per_sensor="raw", sim=sim)
        e6_none = S.errors(model, truth, motion, seed, mag=False, per_sensor=None, sim=sim)
    assert e6.mean() <= 1.5 * e9.mean(), (e6.round(2), e9.round(2))
    assert e6_none.mean() > 3 * e9.mean(), (e6_none.round(2), e9.round(2))


def test_joint_centre_heading_matches_simulated_truth(world):
    """The relative heading of the pelvis and torso sensors (joined by the 3-DOF lumbar joint, which the
    orientations cannot resolve) and of the thigh and shank, against the headings the simulation gave the 6D
    filters' earth frames."""
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=3)
    tab = S.fused(sim, False)
    sel = tab.time_s > 2.0
    R_so = space_fixed_xyz(np.radians(S.SO_DEG))
    m = sim.measured
    for a, b, tol_deg in (("pelvis_imu", "torso_imu", 1.0), ("femur_r_imu", "tibia_r_imu", 0.5),
                          ("pelvis_imu", "femur_l_imu", 3.0)):
        jh = joint_centre_heading(R_so @ quat_to_matrix(tab.sensors[a].quat[sel]), m.sensors[a].gyr_rad_s[sel],
                                  m.sensors[a].acc_m_s2[sel], R_so @ quat_to_matrix(tab.sensors[b].quat[sel]),
                                  m.sensors[b].gyr_rad_s[sel], m.sensors[b].acc_m_s2[sel], m.rate_hz, joint=a + b)
        want = _yaw_error(sim, tab, a, sel) - _yaw_error(sim, tab, b, sel)
        err = np.degrees((jh.theta_rad - want + np.pi) % (2 * np.pi) - np.pi)
        assert abs(err) < tol_deg, (a, b, err)


def test_no_motion_named_and_static_heading_kept(world):
    """A trial without movement: the joint-centre heading refuses (naming the joint), refine_sensor_headings
    warns naming the sensor and the 3-DOF joint and keeps the torso at its parent's heading (offset 0)."""
    truth, model, _ = world
    from imukin.simulate import static_pose
    still = static_pose(6.0, 100.0)
    sim = S.raw_trial(truth, still, seed=0)
    tab = S.with_raw(S.fused(sim, False), sim)
    m = sim.measured
    R_so = space_fixed_xyz(np.radians(S.SO_DEG))
    G = {s: R_so @ quat_to_matrix(tab.sensors[s].quat) for s in ("pelvis_imu", "torso_imu")}
    with pytest.raises(InputError, match="joint back.*not observable"):
        joint_centre_heading(G["pelvis_imu"], m.sensors["pelvis_imu"].gyr_rad_s, m.sensors["pelvis_imu"].acc_m_s2,
                             G["torso_imu"], m.sensors["torso_imu"].gyr_rad_s, m.sensors["torso_imu"].acc_m_s2,
                             m.rate_hz, joint="back")
    st = CalibrationSettings(tuple(np.radians(S.SO_DEG)), "pelvis_imu", "x", static_window_s=(0.0, 1.5))
    with pytest.warns(UserWarning, match="torso_imu.*(back|lumbar)"):
        ps = refine_sensor_headings(model, tab, st)
    assert ps.sensor_heading_rad["torso_imu"] == 0.0
    assert "torso_imu" in ps.unobserved


def test_orientations_only_3dof_sensor_warned(world):
    """Without gyroscope and accelerometer data, a sensor joined only by a 3-DOF joint gets a warning naming it
    and the joint (its heading is not observable from orientations), and keeps its parent's heading."""
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=0)
    tab = S.fused(sim, False)
    st = CalibrationSettings(tuple(np.radians(S.SO_DEG)), "pelvis_imu", "x", static_window_s=(0.0, 1.5))
    with pytest.warns(UserWarning, match="heading of torso_imu relative to pelvis_imu is not observable"):
        ps = refine_sensor_headings(model, tab, st, max_frames=60)
    assert ps.sensor_heading_rad["torso_imu"] == 0.0


def test_native_calibrate_raw_recording(world, tmp_path, capsys):
    """``imukin calibrate --per-sensor-heading --raw FILE`` on a 6D trial: the torso's heading (3-DOF lumbar)
    comes from the accelerometers; without --raw it is named as not observable. A raw file of other rows, or
    --raw without --per-sensor-heading, is refused."""
    from imukin.cli.main import main
    from imukin.io import write_sto
    from imukin.io.csv import write_csv
    from imukin.io import read_mot
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=0)
    tab = S.fused(sim, False)
    write_sto(tab, tmp_path / "six.sto", overwrite=True)
    write_csv(sim.measured, tmp_path / "raw.csv", overwrite=True)
    M.models(tmp_path)
    common = ["calibrate", "--model", str(tmp_path / "model.osim"), "--orientations", str(tmp_path / "six.sto"),
              "--base-imu", "pelvis_imu",
              "--base-heading", "x", "--sensor-to-opensim", "-90", "0", "0", "--static-window", "0", "1.5",
              "--per-sensor-heading", "--refine", "none"]
    assert main(common + ["-o", str(tmp_path / "cal.osim"), "--raw", str(tmp_path / "raw.csv")]) == 0
    assert main(["ik", "--model", str(tmp_path / "cal.osim"), "--orientations", str(tmp_path / "six.sto"), "-o",
                 str(tmp_path / "ik.mot")]) == 0
    mot = read_mot(tmp_path / "ik.mot")
    sel = motion.time_s >= M.STATIC_S + 0.5
    lumbar = [np.sqrt(np.mean((mot.column(j)[sel] - motion.column(j)[sel]) ** 2))
              for j in ("lumbar_extension", "lumbar_bending", "lumbar_rotation")]
    assert max(lumbar) < 1.0, lumbar
    capsys.readouterr()
    assert main(common + ["-o", str(tmp_path / "cal2.osim")]) == 0
    assert "heading of torso_imu relative to pelvis_imu is not observable" in capsys.readouterr().err
    write_csv(sim.measured.select(np.arange(sim.measured.time_s.size) < 500), tmp_path / "short.csv", overwrite=True)
    assert main(common + ["-o", str(tmp_path / "cal3.osim"), "--raw", str(tmp_path / "short.csv")]) == 2
    assert "not the same samples" in capsys.readouterr().err
    assert main([c for c in common if c != "--per-sensor-heading"]
                + ["-o", str(tmp_path / "cal4.osim"), "--raw", str(tmp_path / "raw.csv")]) == 2
    assert "per-sensor headings are off" in capsys.readouterr().err


def test_run_6d_fusion_uses_the_raw_trial(world, tmp_path):
    """``imukin run`` fusing a raw trial without the magnetometer passes the raw signals to the calibration:
    the lumbar angles (torso heading across the 3-DOF lumbar joint) come out right."""
    from imukin.config import run_config
    from imukin.io import read_mot
    from imukin.io.csv import write_csv
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=2)
    write_csv(sim.measured, tmp_path / "walk.csv", overwrite=True)
    M.models(tmp_path)
    (tmp_path / "run.toml").write_text(f"""
[trial]
model = "model.osim"
orientations = "walk.csv"
rate_hz = {sim.measured.rate_hz}

[fusion]
method = "vqf"
use_mag = false

[calibration]
base_imu = "pelvis_imu"
base_heading = "x"
sensor_to_opensim_deg = [-90.0, 0.0, 0.0]
static_window_s = [0.0, 1.5]
refine = "none"

[output]
dir = "out"
""")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        run_config(tmp_path / "run.toml")
    mot = read_mot(next((tmp_path / "out").glob("ik_*.mot")))
    sel = motion.time_s >= M.STATIC_S + 0.5
    lumbar = [np.sqrt(np.mean((mot.column(j)[sel] - motion.column(j)[sel]) ** 2))
              for j in ("lumbar_extension", "lumbar_bending", "lumbar_rotation")]
    assert max(lumbar) < 1.0, lumbar


def test_batch_6d_fusion_calibrates_as_imukin_run(world, tmp_path):
    """``imukin batch`` fusing a raw calibration trial without the magnetometer calibrates exactly as ``imukin run``
    does: the raw signals reach the per-sensor headings (the torso's across the 3-DOF lumbar joint)."""
    from imukin.cli.main import main
    from imukin.config import run_config
    from imukin.io.csv import write_csv
    from imukin.model.writer import read_calibration_record
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=3)
    write_csv(sim.measured, tmp_path / "walk.csv", overwrite=True)
    M.models(tmp_path)
    cal = ('[calibration]\nbase_imu = "pelvis_imu"\nbase_heading = "x"\nsensor_to_opensim_deg = [-90.0, 0.0, 0.0]\n'
           'static_window_s = [0.0, 1.5]\nrefine = "none"\n\n[fusion]\nmethod = "vqf"\nuse_mag = false\n\n')
    (tmp_path / "run.toml").write_text(f'[trial]\nmodel = "model.osim"\norientations = "walk.csv"\n'
                                       f'rate_hz = {sim.measured.rate_hz}\n\n{cal}[output]\ndir = "run"\n')
    (tmp_path / "study.toml").write_text(f'[study]\nmodel = "model.osim"\ncalibration = "walk"\n'
                                         f'rate_hz = {sim.measured.rate_hz}\n\n{cal}'
                                         '[subjects.S01]\ntrials = { walk = "walk.csv", walk2 = "walk.csv" }\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        run_config(tmp_path / "run.toml")
        assert main(["batch", str(tmp_path / "study.toml"), "-o", str(tmp_path / "batch"), "--workers", "1",
                     "--no-report"]) == 0
    theirs = read_calibration_record(next((tmp_path / "run").glob("*_calibrated.osim")))
    ours = read_calibration_record(next((tmp_path / "batch").rglob("*_calibrated.osim")))
    a, b = ours["sensor_heading_rad"], theirs["sensor_heading_rad"]
    assert set(a) == set(b) and "torso_imu" in b
    for k in b:
        assert a[k] == pytest.approx(b[k], abs=1e-9), k
    np.testing.assert_allclose(ours["R_world_to_ground"], theirs["R_world_to_ground"], atol=1e-12)


def test_per_sensor_headings_leave_the_mountings_unrefined_unless_asked(world, tmp_path):
    """6D with per-sensor headings: the movement refinement (the default otherwise) is off unless asked for, and
    the calibration says so; asked for, it runs (docs/calibration.md: it takes heading errors for mountings)."""
    from imukin.io import write_sto
    from imukin.workflow import native_calibrate
    truth, model, motion = world
    sim = S.raw_trial(truth, motion, seed=0)
    write_sto(S.fused(sim, False), tmp_path / "six.sto", overwrite=True)
    M.models(tmp_path)
    kw = dict(base_imu="pelvis_imu", base_heading="x", sensor_to_opensim_deg=(-90, 0, 0), static_window_s=(0, 1.5),
              per_sensor_heading=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        off = native_calibrate(tmp_path / "model.osim", tmp_path / "six.sto", tmp_path / "a.osim", **kw)
        on = native_calibrate(tmp_path / "model.osim", tmp_path / "six.sto", tmp_path / "b.osim",
                              refine_mountings_mode="movement", **kw)
    assert off.movement is None and any("per-sensor (6D) headings are on" in n for n in off.calibration.notes)
    assert on.movement is not None
