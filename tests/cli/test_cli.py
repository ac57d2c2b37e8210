"""The CLI contract: OpenSense drop-in commands, native commands, one-line errors, no clobbering."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from imukin.cli.main import is_progress_line, main
from imukin.io import read_mot
from tests.conftest import REFERENCE, need


def run(*args, cwd=None):
    """Exit code, stdout and stderr without the progress lines (a loaded machine shows some before an error)."""
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", *args], capture_output=True, text=True, cwd=cwd)
    return p.returncode, p.stdout, "".join(ln for ln in p.stderr.splitlines(True) if not is_progress_line(ln))


def test_opensense_calibrate_then_ik_matches_reference(example_dir):
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml")]) == 0
    cal = example_dir / "Rajagopal_2015_calibrated.osim"
    assert cal.exists()
    assert main(["opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"), "--solver", "opensense"]) == 0
    out = example_dir / "IKResults" / "ik_MT_012005D6_009-001_orientations.mot"
    err = example_dir / "IKResults" / "ik_MT_012005D6_009-001_orientations_orientationErrors.sto"
    assert out.exists() and err.exists()
    ours, ref = read_mot(out), read_mot(need(REFERENCE / "ik_7.25-15s.mot"))
    assert ours.values.shape == ref.values.shape and ours.in_degrees
    # every coordinate, the arms no sensor moves included (the setup's -1.570796 against the reference's -pi/2
    # moves OpenSense itself by up to 0.12 deg)
    for lab in ref.labels:
        d = ours.column(lab) - ref.column(lab)
        d = np.degrees(d) if lab.endswith("_beta") else d
        assert np.sqrt(np.mean(d ** 2)) < 0.25 and np.abs(d).max() < 1.0, lab
    # the coupled coordinate in radians, as OpenSim writes it and as its Storage reads it back
    np.testing.assert_allclose(ours.column("knee_angle_r_beta"), np.radians(ours.column("knee_angle_r")), atol=1e-9)
    # a second run must not clobber the first
    code, _, e = run("opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"))
    assert code == 2 and "exists already" in e and len(e.strip().splitlines()) == 1


def test_missing_time_range_means_whole_trial(example_dir):
    s = (example_dir / "myIMUIK_Setup.xml").read_text().replace("<time_range>7.25 15</time_range>", "")
    (example_dir / "myIMUIK_Setup.xml").write_text(s)
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml")]) == 0
    assert main(["opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"), "--results-dir", str(example_dir / "r"),
                 "--solver", "exact"]) == 0
    assert read_mot(example_dir / "r" / "ik_MT_012005D6_009-001_orientations.mot").values.shape[0] == 2432


def test_calibrated_model_runs_in_opensim(example_dir, opensim):
    """OpenSim 4.6 loads imukin's calibrated model and its IK on it gives imukin's angles, every coordinate."""
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml"), "-o",
                 str(example_dir / "cal.osim")]) == 0
    tool = opensim.IMUInverseKinematicsTool()
    tool.set_model_file(str(example_dir / "cal.osim"))
    tool.set_orientations_file(str(example_dir / "MT_012005D6_009-001_orientations.sto"))
    tool.set_sensor_to_opensim_rotations(opensim.Vec3(-1.570796, 0, 0))  # as in the setup file
    tool.set_time_range(0, 7.25)
    tool.set_time_range(1, 8.25)
    tool.set_results_directory(str(example_dir / "osim"))
    tool.run(False)
    ref = read_mot(example_dir / "osim" / "ik_MT_012005D6_009-001_orientations.mot")
    s = (example_dir / "myIMUIK_Setup.xml").read_text().replace("7.25 15", "7.25 8.25")
    (example_dir / "myIMUIK_Setup.xml").write_text(s)
    assert main(["opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"), "--model", str(example_dir / "cal.osim"),
                 "--results-dir", str(example_dir / "ours"), "--solver", "opensense"]) == 0
    ours = read_mot(example_dir / "ours" / "ik_MT_012005D6_009-001_orientations.mot")
    assert ours.values.shape == ref.values.shape
    for lab in ref.labels:
        d = ours.column(lab) - ref.column(lab)   # same units column by column: OpenSim's (beta in radians)
        assert np.abs(np.degrees(d) if lab.endswith("_beta") else d).max() < 2e-5, lab   # docs/benchmarks.md: 6.7e-6 deg (3x margin)
    # the exact solver: same cost minimum where OpenSense converged, lower cost where it stopped early
    assert main(["opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"), "--model", str(example_dir / "cal.osim"),
                 "--results-dir", str(example_dir / "exact"), "--solver", "exact"]) == 0
    ex = read_mot(example_dir / "exact" / "ik_MT_012005D6_009-001_orientations.mot")
    for lab in ("hip_flexion_r", "hip_adduction_l", "knee_angle_r", "ankle_angle_r", "lumbar_extension"):
        d = ex.column(lab) - ref.column(lab)
        assert np.sqrt(np.mean(d ** 2)) < 0.25 and np.abs(d).max() < 1.0, lab


@pytest.mark.parametrize("args,needle", [
    (["opensense", "ik", "/no/such/setup.xml"], "setup file not found"),
    (["inspect", "/no/such/file.sto"], "file not found"),
    (["ik", "--model", "/no/m.osim", "--orientations", "/no/o.sto", "-o", "x.mot"], "not found"),
])
def test_errors_are_one_line(args, needle, tmp_path):
    code, out, err = run(*args, cwd=tmp_path)
    assert code == 2
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_wrong_setup_type(example_dir):
    code, _, err = run("opensense", "ik", str(example_dir / "myIMUPlacer_Setup.xml"))
    assert code == 2 and "no <IMUInverseKinematicsTool>" in err


def test_convert_without_rate_or_files(example_dir, tmp_path):
    code, _, err = run("opensense", "convert", str(example_dir / "myIMUMappings.xml"), "--data-dir", str(tmp_path),
                       "-o", str(tmp_path / "o.sto"))
    assert code == 2 and "Traceback" not in err and str(tmp_path) in err


def test_run_config_rejects_unknown_keys(tmp_path):
    (tmp_path / "c.toml").write_text('[trial]\nmodel = "m.osim"\norientations = "o.sto"\n[ik]\ntyme_s = [0, 1]\n')
    code, _, err = run("run", str(tmp_path / "c.toml"))
    assert code == 2 and "unknown key 'tyme_s' in [ik]" in err


@pytest.mark.parametrize("section, text, expect", [
    ("[ik]", 'method = "exakt"', ["c.toml:7", "[ik] method = 'exakt'", "did you mean 'exact'"]),
    ("[fusion]", 'method = "madgwik"', ["c.toml:7", "[fusion] method = 'madgwik'", "did you mean 'madgwick'"]),
    ("[ik]", "time_s = [5, 2]", ["c.toml:7", "[ik] time_s", "t0 must be before t1"]),
    ("[calibration]", "static_window_s = [1.0, 1.0]", ["c.toml:7", "static_window_s", "t0 must be before t1"]),
    ("[calibration]", 'base_heading = "w"', ["c.toml:7", "[calibration] base_heading = 'w' is not one of 'x', '-x'"]),
    ("[calibration]", 'heading = "horizontl"', ["c.toml:7", "[calibration] heading = 'horizontl'",
                                                "did you mean 'horizontal'"]),
])
def test_run_config_checks_values_before_any_stage(tmp_path, section, text, expect):
    """A bad value in a later stage's section is one error with its line before anything runs: nothing written
    (it used to surface after the calibration had been written)."""
    (tmp_path / "c.toml").write_text(f'[trial]\nmodel = "m.osim"\norientations = "o.sto"\n[output]\ndir = "res"\n'
                                     f'{section}\n{text}\n')
    code, out, err = run("run", str(tmp_path / "c.toml"))
    line = [l for l in err.splitlines() if l.startswith("imukin: error:")]
    assert code == 2 and len(line) == 1 and "Traceback" not in err, err
    for e in expect:
        assert e in line[0], (e, line[0])
    assert not (tmp_path / "res").exists()


def test_opensense_ik_defaults_to_exact_and_says_how_it_relates_to_opensense(example_dir):
    """The default is the exact solver (header and summary say so); --solver opensense reports its early stops."""
    s = (example_dir / "myIMUIK_Setup.xml").read_text().replace("<time_range>7.25 15</time_range>",
                                                                 "<time_range>7.25 7.75</time_range>")
    (example_dir / "myIMUIK_Setup.xml").write_text(s)
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml")]) == 0
    code, out, err = run("opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"),
                         "--results-dir", str(example_dir / "d"))
    mot = example_dir / "d" / "ik_MT_012005D6_009-001_orientations.mot"
    assert code == 0 and "imukin_solver=exact" in mot.read_text()[:2000], err
    summary = out + err
    assert "(exact solver)" in summary and "exact minimum of OpenSense's cost" in summary
    assert "--solver opensense" in summary
    code, out, err = run("opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"),
                         "--results-dir", str(example_dir / "o"), "--solver", "opensense")
    mot = example_dir / "o" / "ik_MT_012005D6_009-001_orientations.mot"
    assert code == 0 and "imukin_solver=opensense" in mot.read_text()[:2000], err
    summary = out + err
    assert "(OpenSense solver)" in summary
    assert "OpenSense's solver stopped short of the minimum on" in summary or "reached the minimum on every" in summary


def test_report_errors_false_writes_no_errors_file(example_dir):
    s = (example_dir / "myIMUIK_Setup.xml").read_text().replace(
        "<time_range>7.25 15</time_range>", "<time_range>7.25 7.5</time_range><report_errors>false</report_errors>")
    (example_dir / "myIMUIK_Setup.xml").write_text(s)
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml")]) == 0
    assert main(["opensense", "ik", str(example_dir / "myIMUIK_Setup.xml")]) == 0
    res = example_dir / "IKResults"
    assert (res / "ik_MT_012005D6_009-001_orientations.mot").exists()
    assert not list(res.glob("*orientationErrors*"))


def test_bad_report_errors_and_solver_are_one_line(example_dir):
    s = (example_dir / "myIMUIK_Setup.xml").read_text().replace(
        "<time_range>7.25 15</time_range>", "<time_range>7.25 15</time_range><report_errors>maybe</report_errors>")
    (example_dir / "myIMUIK_Setup.xml").write_text(s)
    code, _, err = run("opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"))
    assert code == 2 and "report_errors" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    from imukin.errors import ConfigError
    from imukin.workflow import opensense_ik
    with pytest.raises(ConfigError, match="solver must be"):
        opensense_ik(example_dir / "myIMUIK_Setup.xml", solver="ipopt")


class _Log:
    """A non-terminal stderr (a log file) that keeps what was written."""

    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return False


def test_progress_in_logs_starts_at_once_and_beats_while_idle():
    """Not a terminal: plain lines, the phase named, a line every few seconds even while nothing reports."""
    import time
    from imukin.cli.main import _Progress
    log = _Log()
    with _Progress("ik", "frames", every_s=0.2, first_s=0.05, stream=log) as p:
        p.phase("loading the IK kernels")
        time.sleep(0.7)  # nothing reports (numba compiling): the heartbeat still writes
        p(100, 400)
        p(400, 400)
    lines = log.text.splitlines()
    assert all(is_progress_line(ln) for ln in lines), lines
    kernels = [ln for ln in lines if "loading the IK kernels" in ln]
    assert len(kernels) >= 2, lines  # the phase, repeated by the heartbeat
    assert lines[-1].startswith("imukin ik: 400 frames done"), lines
    n = len(lines)
    time.sleep(0.5)
    assert len(log.text.splitlines()) == n  # the heartbeat stops with the command



def test_run_from_raw_xsens_trial_through_the_mapping(example_dir):
    """`imukin run` with [trial] mapping: the raw Xsens exports read through myIMUMappings.xml give OpenSim's
    own orientations table (the reference .sto was made by OpenSim's XsensDataReader), then calibrate and IK."""
    from imukin.io import read_sto
    from tests.conftest import EXAMPLE
    imu = need(EXAMPLE / "IMUData")
    (example_dir / "c.toml").write_text(
        f'[trial]\nmodel = "Rajagopal_2015.osim"\nmapping = "myIMUMappings.xml"\norientations = "{imu}"\n'
        '[calibration]\nbase_imu = "pelvis_imu"\nsensor_to_opensim_deg = [-90, 0, 0]\n'
        '[ik]\ntime_s = [7.25, 7.5]\n[output]\ndir = "out"\n')
    assert main(["run", str(example_dir / "c.toml")]) == 0
    out = example_dir / "out"
    got = read_sto(out / "MT_012005D6_009-001_orientations.sto")
    ref = read_sto(need(REFERENCE / "MT_012005D6_009-001_orientations.sto"))
    assert got.names == ref.names and got.n_frames == ref.n_frames
    np.testing.assert_allclose(got.time_s, ref.time_s, atol=1e-9)
    a, b = got.orientations(), ref.orientations()
    b = b * np.sign(np.sum(a * b, axis=-1, keepdims=True))  # q and -q are one rotation
    assert np.abs(a - b).max() < 1e-6  # the exports hold 6-digit matrices (as tests/io/test_xsens.py)
    mot = read_mot(out / "ik_MT_012005D6_009-001_orientations.mot")
    assert mot.time_s[0] == pytest.approx(7.25) and mot.time_s[-1] == pytest.approx(7.5)
    assert (out / "Rajagopal_2015_calibrated.osim").exists()


def test_run_mapping_errors_are_one_line(tmp_path):
    (tmp_path / "a.xml").write_text('<OpenSimDocument><APDMDataReaderSettings><ExperimentalSensors>'
                                    '<ExperimentalSensor name="Upper"><name_in_model>pelvis_imu</name_in_model>'
                                    '</ExperimentalSensor></ExperimentalSensors></APDMDataReaderSettings>'
                                    '</OpenSimDocument>')
    (tmp_path / "c.toml").write_text('[trial]\nmodel = "m.osim"\nmapping = "a.xml"\n')
    code, _, err = run("run", str(tmp_path / "c.toml"))
    assert code == 2 and "names no data file" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "d.toml").write_text('[trial]\nmodel = "m.osim"\n')
    code, _, err = run("run", str(tmp_path / "d.toml"))
    assert code == 2 and "orientations is required (or mapping" in err


def test_inspect_model_json_as_opensim(opensim, capsys):
    """`imukin inspect MODEL.osim --json`: bodies, coordinates with ranges (deg / m), IMU frames and couplers,
    checked against OpenSim 4.6's own reading of the calibrated example model; stdout holds only the JSON."""
    import json
    path = need(REFERENCE / "Rajagopal_2015_calibrated.osim")
    assert main(["inspect", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    m = opensim.Model(str(path))
    m.initSystem()
    assert d["bodies"] == [m.getBodySet().get(i).getName() for i in range(m.getBodySet().getSize())]
    cs = m.getCoordinateSet()
    assert [c["name"] for c in d["coordinates"]] == [cs.get(i).getName() for i in range(cs.getSize())]
    for c in d["coordinates"]:
        oc = cs.get(c["name"])
        rot = oc.getMotionType() != 2  # Rotational (1) or Coupled (3, the patella's rotation); 2 Translational
        assert rot == (c["motion_type"] == "rotational"), c["name"]
        f = np.degrees if rot else (lambda v: v)
        key = "range_deg" if rot else "range_m"
        np.testing.assert_allclose(c[key], [f(oc.getRangeMin()), f(oc.getRangeMax())], rtol=1e-12)
        assert c["locked"] == oc.get_locked() and c["clamped"] == oc.get_clamped(), c["name"]
    imus = {f["name"]: f for f in d["imu_frames"]}
    assert len(imus) == 8
    for name, f in imus.items():
        fr = opensim.PhysicalOffsetFrame.safeDownCast(m.getComponent(f"/bodyset/{f['body']}/{name}"))
        o, t = fr.get_orientation(), fr.get_translation()
        T = fr.findTransformInBaseFrame()  # kept: R() is a view into it
        Rt = T.R()
        R = np.array([[Rt.get(i, j) for j in range(3)] for i in range(3)])
        from imukin.rotation import body_fixed_xyz
        np.testing.assert_allclose(body_fixed_xyz(np.radians(f["orientation_xyz_deg"])), R, atol=1e-12)
        np.testing.assert_allclose(f["translation_m"], [t.get(i) for i in range(3)], atol=1e-12)
        assert np.allclose(body_fixed_xyz([o.get(0), o.get(1), o.get(2)]), R, atol=1e-12)
    assert {(c["dependent"], c["independent"]) for c in d["couplers"]} == {
        ("knee_angle_r_beta", "knee_angle_r"), ("knee_angle_l_beta", "knee_angle_l")}
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "hip_flexion_r" in out and "-30 .. 120 deg" in out and "8 IMU frames" in out


def test_inspect_data_json_is_only_json(capsys):
    import json
    f = need(REFERENCE.parent / "apdm" / "imuData01.csv")
    assert main(["inspect", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["sensors"] == ["Static", "Upper", "Middle", "Lower"] and d["rate_hz"] == 128.0 and d["n_rows"] == 1024


def test_opensense_ik_names_zero_and_unmatched_weights(example_dir):
    """A zero weight is reported as 'not tracked'; a weight naming no sensor (misspelt) is a warning with the
    closest sensor name, not a silent no-op."""
    s = (example_dir / "myIMUIK_Setup.xml").read_text().replace(
        "<time_range>7.25 15</time_range>",
        '<time_range>7.25 7.3</time_range><OrientationWeightSet name="orientation_weights"><objects>'
        '<OrientationWeight name="calcn_r_imu"><weight>0</weight></OrientationWeight>'
        '<OrientationWeight name="femur_l_imuu"><weight>2</weight></OrientationWeight>'
        '</objects></OrientationWeightSet>').replace("Rajagopal_2015_calibrated.osim", str(
            need(REFERENCE / "Rajagopal_2015_calibrated.osim")))
    (example_dir / "myIMUIK_Setup.xml").write_text(s)
    code, out, err = run("opensense", "ik", str(example_dir / "myIMUIK_Setup.xml"), "--solver", "exact")
    assert code == 0, err
    assert "weight 0, not tracked" in out and "calcn_r_imu" in out
    assert "femur_l_imuu (did you mean femur_l_imu?)" in out and "femur_l_imuu" in err
    assert "ankle_angle_r" in out.split("unobserved")[1]
