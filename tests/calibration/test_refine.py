"""Movement refinement of the sensor mountings against the simulation's truth (the truth model's IMU frames)."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import tests.calibration.mispose as M
from imukin.calibration import CalibrationSettings, calibrate, refine_mountings
from imukin.calibration.refine import RefineSettings
from imukin.errors import ConfigError, InputError
from imukin.io import read_mot, write_sto
from imukin.model import read_calibration_record
from imukin.workflow import native_calibrate, native_ik

LEGS = ["femur_r_imu", "tibia_r_imu", "femur_l_imu", "tibia_l_imu"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("refine")
    truth, model = M.models(d)
    return d, truth, model, M.walking_motion()


def _static(model, table, base=None):
    return calibrate(model, table, CalibrationSettings(M.SO, base, "x", static_window_s=(0.0, 1.5)))


def _error_body(cal, truth, s):
    """Mounting error of sensor s as a rotation vector [deg] in its body frame (default pose: ground axes)."""
    Rt = truth.nodes[truth.frame_index(s)].ops[0].R
    return np.degrees(Rt @ Rotation.from_matrix(cal.R_body_sensor[s].T @ Rt).as_rotvec())


def test_observable_part_recovered_unobservable_kept(world):
    """Noise-free walking, 3 deg random mis-pose, heading exact (no data heading): the knee shows the femur's and
    the tibia's rotations off its axis (body X, Y); they go to ~0; the rotation about the knee axis (body Z) and
    the pelvis's and torso's mountings (3-DOF joints only) stay exactly at the static estimate."""
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=3.0, seed=0, noise_deg=0.0, heading_deg=0.0)
    static = _static(model, table)
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # walking excites every knee and ankle: no warning
        mv = refine_mountings(model, table, static, static_window_s=(0.0, 1.5))
    assert mv.applied and mv.residual_after_deg < 0.15 < 1.0 < mv.residual_before_deg
    for s in LEGS:
        e0, e1 = _error_body(static, truth, s), _error_body(mv.calibration, truth, s)
        assert np.hypot(*e0[:2]) > 0.5, (s, e0)
        assert np.hypot(*e1[:2]) < 0.2, (s, e1)
        assert e1[2] == pytest.approx(e0[2], abs=0.02)   # about the hinge axis: unobservable, kept
        assert mv.sensors[s].refined and mv.sensors[s].observed_dof == 2
    # pelvis and torso (3-DOF joints only): their own mountings unobservable, kept; only the common calibration
    # heading (about the vertical, the legs' mean; small here) turns them, both alike
    dy = []
    for s in ("pelvis_imu", "torso_imu"):
        e0, e1 = _error_body(static, truth, s), _error_body(mv.calibration, truth, s)
        assert e1[[0, 2]] == pytest.approx(e0[[0, 2]], abs=0.01)
        dy.append(e1[1] - e0[1])
    assert abs(dy[0]) < 1.0 and dy[0] == pytest.approx(dy[1], abs=0.01)


def test_no_op_without_motion(world):
    """A window inside the static pose: every joint named with the movement it needs, static calibration kept."""
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=0.0, seed=1)
    static = _static(model, table)
    with pytest.warns(UserWarning, match=r"joint knee_r \(knee_angle_r\) moved only \d\.\d deg.*flex and extend"):
        mv = refine_mountings(model, table, static, settings=RefineSettings(window_s=(0.0, 1.9)))
    assert not mv.applied and mv.calibration is static
    assert "static calibration kept" in mv.report_lines()[0] + " ".join(mv.notes)
    assert all(not s.refined and s.angle_deg == 0 for s in mv.sensors.values())


def test_no_op_with_tiny_motion(world):
    """Leg joints moving a tenth of normal walking (knee range ~6 deg < 15): not applied."""
    d, truth, model, motion = world
    small = dataclasses.replace(motion, values=motion.values.copy())
    for j in M.JOINTS + ["pelvis_tilt", "pelvis_list", "pelvis_rotation", "subtalar_angle_r", "subtalar_angle_l"]:
        k = small.labels.index(j)
        small.values[:, k] = small.values[0, k] + 0.1 * (small.values[:, k] - small.values[0, k])
    table = M.data(truth, small, mispose_deg=3.0, seed=2)
    static = _static(model, table)
    with pytest.warns(UserWarning, match="knee_l"):
        mv = refine_mountings(model, table, static, static_window_s=(0.0, 1.5))
    assert not mv.applied
    assert all(np.array_equal(mv.calibration.R_body_sensor[s], static.R_body_sensor[s]) for s in static.R_body_sensor)


def test_sensor_missing_in_the_window_is_kept(world):
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=3.0, seed=3, noise_deg=0.0, heading_deg=0.0)
    static = _static(model, table)
    q = table.sensors["calcn_l_imu"].quat
    q[table.time_s > 3.0] = np.nan
    # bias_margin=0: the plain least-squares estimate. Here the noise-free right leg keeps a 0.66 deg systematic
    # misfit, and the direction shared by both knees (with the common heading) does not clear the bias guard
    # (refine.py, bias_margin): the guard, on by default, holds it back (left tibia 1.3 deg off instead of 0)
    with pytest.warns(UserWarning, match=r"calcn_l_imu has data on only \d+% of the refinement window"):
        mv = refine_mountings(model, table, static, static_window_s=(0.0, 1.5),
                              settings=RefineSettings(bias_margin=0.0))
    assert mv.applied and not mv.sensors["calcn_l_imu"].refined
    assert np.array_equal(mv.calibration.R_body_sensor["calcn_l_imu"], static.R_body_sensor["calcn_l_imu"])
    # the left knee still refines its femur and tibia (the ankle joint drops out with the foot sensor)
    assert mv.sensors["tibia_l_imu"].refined and np.hypot(*_error_body(mv.calibration, truth, "tibia_l_imu")[:2]) < 0.3


@pytest.mark.parametrize("seed", [0, 4])
def test_perfect_pose_on_fused_data_not_made_worse(world, seed):
    """Issue 13 target on realistically fused data: raw IMU signals (mems-industrial errors) fused by VQF 9D,
    perfect calibration pose (tests/calibration/sixd_sim.py). Without the bias guard the refinement absorbs the
    fusion's gait-phase errors (seed 0: hip rotation 0.21 -> 1.08 deg, split halves of the window agree within
    0.1 deg, so no consistency test sees it); with it no coordinate is worse by more than 0.02 deg. Seed 0 was
    used while developing the guard, seed 4 was not."""
    import tests.calibration.sixd_sim as S
    from imukin.calibration import refine_heading
    _, truth, model, _ = world
    motion = M.walking_motion(walk_s=10.0)
    sim = S.raw_trial(truth, motion, seed=seed)
    tab = S.with_raw(S.fused(sim, True), sim)
    st = CalibrationSettings(tuple(np.radians(S.SO_DEG)), "pelvis_imu", "x", heading="horizontal",
                             static_window_s=(0.0, 1.5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        head = refine_heading(model, tab, st).calibration
        mv = refine_mountings(model, tab, head, static_window_s=st.static_window_s)
    e0 = M.rmse(M.solve(model, tab, head), motion)
    e1 = M.rmse(M.solve(model, tab, mv.calibration), motion)
    assert np.all(e1 - e0 <= 0.02), dict(zip(M.JOINTS, (e1 - e0).round(3)))
    rec = mv.record()
    assert rec["directions_observed"] >= 8 and rec["systematic_residual_deg"] > 0
    assert rec["directions_kept"] < rec["directions_observed"]
    assert "beyond the bias bound" in mv.report_lines()[0]
    # per sensor, the same figures: the legs' directions are observed (knee: 2 per sensor, the foot's 1) even
    # where the guard keeps them; pelvis and torso give the structural reason, not the guard's
    for s in LEGS:
        assert rec["sensors"][s]["observed_dof"] == 2 and rec["sensors"][s]["kept_dof"] <= 2
    for s in ("pelvis_imu", "torso_imu"):
        r = rec["sensors"][s]
        assert r["observed_dof"] == 0 and r["reason"].startswith("joined to the other sensors only by 3-DOF joints")
    for r in rec["sensors"].values():   # refined exactly when the mounting changed
        assert r["refined"] == (r["angle_deg"] > 0) and (r["kept_dof"] == 0 or r["refined"])
        if r["observed_dof"] and not r["kept_dof"]:
            assert "clears 2 x the bias" in r["reason"]
    assert rec["applied"] == any(r["refined"] for r in rec["sensors"].values())
    if not rec["applied"]:
        assert all(np.array_equal(mv.calibration.R_body_sensor[s], head.R_body_sensor[s]) for s in head.R_body_sensor)


def test_perfect_pose_not_made_worse(world):
    """Perfect calibration pose, noise 1 deg/axis and a 40 deg data heading (static + heading refinement first):
    with the refinement no coordinate is worse by more than 0.02 deg (the issue's target), 2 seeds."""
    d, truth, model, motion = world
    worse = []
    for seed in range(2):
        tab = M.data(truth, motion, mispose_deg=0.0, seed=seed)
        hand = M.data(truth, motion, mispose_deg=0.0, seed=seed, heading_deg=0.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            out = M.methods(model, truth, motion, tab, hand)
        worse.append(out["static+heading+movement"][0] - out["static+heading"][0])
    worse = np.mean(worse, axis=0)
    assert np.all(worse <= 0.02), dict(zip(M.JOINTS, worse.round(3)))


def test_native_calibrate_records_the_refinement(world, tmp_path):
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=3.0, seed=4)
    write_sto(table, tmp_path / "t.sto")
    kw = dict(base_imu="pelvis_imu", base_heading="x", sensor_to_opensim_deg=np.degrees(M.SO),
              static_window_s=(0.0, 1.5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        a = native_calibrate(d / "model.osim", tmp_path / "t.sto", tmp_path / "a.osim", refine_mountings_mode="none",
                             **kw)
        b = native_calibrate(d / "model.osim", tmp_path / "t.sto", tmp_path / "b.osim", refine_window_s=(2.0, 9.0),
                             refine_mountings_mode="movement", **kw)
    assert a.movement is None and "refinement" not in read_calibration_record(tmp_path / "a.osim")
    rec = read_calibration_record(tmp_path / "b.osim")["refinement"]
    assert rec["applied"] and rec["window_s"] == [2.0, 9.0]
    assert rec["sensors"]["tibia_r_imu"]["refined"] and rec["sensors"]["tibia_r_imu"]["angle_deg"] > 0.5
    assert "observed through knee_r" in rec["sensors"]["tibia_r_imu"]["reason"]
    assert any("knee_r" in line for line in b.lines)
    json.dumps(rec)
    # the written frames are the refined ones: the legs' off-axis mounting errors (against the truth's frames)
    # shrink, and IK through the file gives better hip adduction (what they feed; 3 deg random mis-pose)
    from imukin.model import load_osim
    ma, mb = load_osim(tmp_path / "a.osim"), load_osim(tmp_path / "b.osim")
    off = {}
    for name, m in (("a", ma), ("b", mb)):
        off[name] = np.mean([np.hypot(*_error_body(type("C", (), {"R_body_sensor": {
            s: m.nodes[m.frame_index(s)].ops[0].R}})(), truth, s)[:2]) for s in LEGS])
    assert off["b"] < 0.5 < 1.5 < off["a"], off
    errs = {}
    for name in ("a", "b"):
        native_ik(tmp_path / f"{name}.osim", tmp_path / "t.sto", tmp_path / f"{name}.mot")
        mot = read_mot(tmp_path / f"{name}.mot")
        sel = mot.time_s > 2.5
        errs[name] = np.mean([np.sqrt(np.mean((mot.column(j)[sel] - motion.column(j)[sel]) ** 2))
                              for j in ("hip_adduction_r", "hip_adduction_l")])
    assert errs["b"] < errs["a"] - 0.05, errs
    # the frame written is the static one turned by the recorded rotation
    ma, mb = load_osim(tmp_path / "a.osim"), load_osim(tmp_path / "b.osim")
    for s in ("tibia_r_imu", "femur_l_imu"):
        Rs = ma.nodes[ma.frame_index(s)].ops[0].R
        Rr = mb.nodes[mb.frame_index(s)].ops[0].R
        rot = Rotation.from_rotvec(np.radians(rec["sensors"][s]["rotation_deg"])).as_matrix()
        assert np.allclose(Rs @ rot, Rr, atol=1e-6)


def test_bad_settings(world, tmp_path):
    d, truth, model, motion = world
    with pytest.raises(InputError, match="t0 < t1"):
        RefineSettings(window_s=(5.0, 3.0))
    for bad in (-1.0, float("nan")):
        with pytest.raises(InputError, match="bias_margin"):
            RefineSettings(bias_margin=bad)
    table = M.data(truth, motion, mispose_deg=0.0, seed=0)
    with pytest.raises(InputError, match="holds 0 frames"):
        refine_mountings(model, table, _static(model, table), settings=RefineSettings(window_s=(50.0, 60.0)))
    write_sto(table, tmp_path / "t.sto")
    with pytest.raises(ConfigError, match="refinement is off"):
        native_calibrate(d / "model.osim", tmp_path / "t.sto", tmp_path / "x.osim", refine_mountings_mode="none",
                         refine_window_s=(2, 5))
    with pytest.raises(ConfigError, match="not one of"):
        native_calibrate(d / "model.osim", tmp_path / "t.sto", tmp_path / "x.osim", refine_mountings_mode="yes")


def test_config_keys_checked(tmp_path):
    from imukin.config import load_config
    for body, msg in (('refine = "movment"', "not one of 'movement', 'none'"),
                      ("refine_window_s = [5.0, 2.0]", "t0 must be before t1"),
                      ("refine_window_s = [1.0]", "must be 2 numbers"),
                      ('refine = "none"\nrefine_window_s = [1.0, 2.0]', "refine = \"none\"")):
        p = tmp_path / "c.toml"
        p.write_text(f'[trial]\nmodel = "m.osim"\norientations = "o.sto"\n[calibration]\n{body}\n')
        with pytest.raises(ConfigError, match=msg):
            load_config(p)
    p.write_text('[trial]\nmodel = "m.osim"\norientations = "o.sto"\n[calibration]\nrefine = "movement"\n'
                 "refine_window_s = [2.0, 9.5]\n")
    assert load_config(p)["calibration"]["refine_window_s"] == [2.0, 9.5]


def test_cli_refine_options(world, tmp_path, capsys):
    """`imukin calibrate --refine movement --refine-window`: refined and said so; a bad window is one error line,
    exit 2, nothing written."""
    from imukin.cli.main import is_progress_line, main
    d, truth, model, motion = world
    write_sto(M.data(truth, motion, mispose_deg=3.0, seed=5), tmp_path / "t.sto")
    base = ["calibrate", "--model", str(d / "model.osim"), "--orientations", str(tmp_path / "t.sto"),
            "--sensor-to-opensim", "-90", "0", "0", "--base-imu", "pelvis_imu", "--base-heading", "x",
            "--static-window", "0", "1.5"]
    for extra, msg in ((["--refine-window", "6", "3"], "t0 < t1"),
                       (["--refine", "none", "--refine-window", "2", "5"], "refinement is off")):
        assert main(base + extra + ["-o", str(tmp_path / "bad.osim")]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if not is_progress_line(ln)]
        assert len(err) == 1 and err[0].startswith("imukin: error:") and msg in err[0], err
        assert not (tmp_path / "bad.osim").exists()
    assert main(base + ["--refine", "movement", "--refine-window", "2", "9", "-o", str(tmp_path / "ok.osim")]) == 0
    out = capsys.readouterr().out
    assert "movement refinement over 2.00-9.00 s" in out and "tibia_r_imu: refined by" in out
    # a window reaching past the end: clipped, a warning on stderr, the summary gives the window used
    t1 = M.data(truth, motion, mispose_deg=3.0, seed=5).time_s[-1]
    assert main(base + ["--refine-window", "2", "30", "-o", str(tmp_path / "clip.osim")]) == 0
    cap = capsys.readouterr()
    assert f"2.00-30.00 s reaches outside the trial (0.00-{t1:.2f} s): clipped to 2.00-{t1:.2f} s" in cap.err
    assert f"movement refinement over 2.00-{t1:.2f} s" in cap.out and "over 2.00-30.00" not in cap.out
    assert read_calibration_record(tmp_path / "ok.osim")["refinement"]["applied"]


def test_record_per_sensor_consistent_with_the_joints(world):
    """3 deg mis-pose, noise 1 deg: every leg sensor has the directions its joints observe (femur/tibia through
    the knee 2, calcaneus through the ankle 1), refined ones say how many were kept, pelvis and torso give the
    structural reason first."""
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=3.0, seed=4)
    static = _static(model, table, base="pelvis_imu")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mv = refine_mountings(model, table, static, static_window_s=(0.0, 1.5))
    rec = mv.record()
    assert rec["applied"]
    dofs = {s: r["observed_dof"] for s, r in rec["sensors"].items()}
    assert dofs == {"pelvis_imu": 0, "torso_imu": 0, "femur_r_imu": 2, "tibia_r_imu": 2, "femur_l_imu": 2,
                    "tibia_l_imu": 2, "calcn_r_imu": 1, "calcn_l_imu": 1}, dofs
    # the run's directions mix sensors (one knee direction turns femur and tibia): per sensor, kept <= observed
    assert 0 < rec["directions_kept"] <= rec["directions_observed"] >= max(dofs.values())
    assert all(r["kept_dof"] <= r["observed_dof"] for r in rec["sensors"].values())
    for s, r in rec["sensors"].items():
        assert r["refined"] == (r["angle_deg"] > 0)
        if s in ("pelvis_imu", "torso_imu"):
            assert r["reason"].startswith("joined to the other sensors only by 3-DOF joints: its mounting is not "
                                          "observable"), r
        elif r["kept_dof"]:
            assert r["refined"] and r["reason"].startswith("observed through")
    lines = "\n".join(mv.report_lines())
    assert "0 of 3" not in lines and "tibia_r_imu: refined by" in lines and "2 of 3 directions observed" in lines


def test_nothing_changed_is_not_applied(world):
    """Perfect pose, noise-free data: the movement shows no mounting error; the refinement is not 'applied', the
    static mountings come back exactly, and no reason cites a bias bound of 0.000 deg."""
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=0.0, seed=0, noise_deg=0.0, heading_deg=0.0)
    static = _static(model, table)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mv = refine_mountings(model, table, static, static_window_s=(0.0, 1.5))
    rec = mv.record()
    assert not mv.applied and not rec["applied"] and rec["residual_after_deg"] == rec["residual_before_deg"]
    assert all(np.array_equal(mv.calibration.R_body_sensor[s], static.R_body_sensor[s]) for s in static.R_body_sensor)
    assert mv.calibration.refinement == rec
    for s in LEGS:
        r = rec["sensors"][s]
        assert not r["refined"] and r["observed_dof"] == 2 and r["kept_dof"] == 0
        assert "shows no error" in r["reason"] and "bias" not in r["reason"], r
    assert "not applied, no mounting changed" in mv.report_lines()[0]


def test_window_partly_outside_the_trial_is_clipped_and_said(world):
    d, truth, model, motion = world
    table = M.data(truth, motion, mispose_deg=3.0, seed=1)
    static = _static(model, table)
    t1 = table.time_s[-1]
    for asked, used in (((5.0, 30.0), (5.0, t1)), ((-5.0, 4.0), (0.0, 4.0))):
        with pytest.warns(UserWarning, match=rf"refinement window {asked[0]:.2f}-{asked[1]:.2f} s reaches outside "
                                             rf"the trial \(0\.00-{t1:.2f} s\): clipped to {used[0]:.2f}-{used[1]:.2f} s"):
            mv = refine_mountings(model, table, static, settings=RefineSettings(window_s=asked))
        assert mv.window_s == pytest.approx(used) and mv.record()["window_s"] == pytest.approx(list(used))
        assert f"over {used[0]:.2f}-{used[1]:.2f} s" in mv.report_lines()[0]
    with pytest.raises(InputError, match=rf"holds 0 frames of the trial \(0\.00-{t1:.2f} s\)"):
        refine_mountings(model, table, static, settings=RefineSettings(window_s=(t1 + 1, t1 + 5)))
