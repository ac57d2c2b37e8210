"""Inputs that used to run with exit 0 and give a wrong answer without a word: rotations in the wrong unit
and data columns dropped at calibration (issue 10, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from imukin.calibration import CalibrationSettings
from imukin.cli.main import is_progress_line, main
from imukin.errors import ConfigError, InputError
from imukin.io import write_sto
from imukin.io.files import atomic_write_text
from imukin.io.table import ImuTable, SensorData
from imukin.model import load_osim
from imukin.simulate import GaitParams, lower_limb_osim, simulate_orientations, trial
from imukin.workflow import native_calibrate

SO = (-np.pi / 2, 0.0, 0.0)


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("silent")
    atomic_write_text(d / "truth.osim", lower_limb_osim(imus=True))
    atomic_write_text(d / "model.osim", lower_limb_osim(imus=False))
    truth = load_osim(d / "truth.osim")
    motion = trial(static_s=1.0, walk_s=1.0, rate_hz=50.0, params=GaitParams(seed=3))
    table = simulate_orientations(truth, motion, sensor_to_opensim_rad=SO)
    write_sto(table, d / "o.sto")
    return d, table


@pytest.mark.parametrize("values", [("-1.5708", "0", "0"), ("0", "0", "3.14159")])
@pytest.mark.parametrize("cmd", ["calibrate", "ik"])
def test_cli_sensor_to_opensim_in_radians_is_an_error(trial_dir, cmd, values, capsys):
    d, _ = trial_dir
    args = (["calibrate", "--model", str(d / "model.osim"), "--orientations", str(d / "o.sto"), "-o",
             str(d / "never.osim")] if cmd == "calibrate" else
            ["ik", "--model", str(d / "truth.osim"), "--orientations", str(d / "o.sto"), "-o", str(d / "never.mot")])
    assert main(args + ["--sensor-to-opensim", *values]) == 2
    err = "\n".join(ln for ln in capsys.readouterr().err.splitlines() if not is_progress_line(ln)) + "\n"
    assert "--sensor-to-opensim" in err and "takes degrees" in err and "looks like radians" in err
    fix = err.split("write ")[1].split(" (degrees)")[0].split()
    assert np.allclose([float(x) for x in fix], np.degrees([float(v) for v in values]), atol=1e-3)
    assert err.count("\n") == 1 and not (d / "never.osim").exists() and not (d / "never.mot").exists()


def test_cli_degrees_still_work(trial_dir, capsys):
    d, _ = trial_dir
    assert main(["calibrate", "--model", str(d / "model.osim"), "--orientations", str(d / "o.sto"),
                 "--sensor-to-opensim", "-90", "0", "0", "--base-imu", "pelvis_imu", "--base-heading", "x",
                 "-o", str(d / "deg.osim"), "--overwrite"]) == 0


def test_toml_sensor_to_opensim_in_radians_is_an_error(trial_dir, capsys):
    d, _ = trial_dir
    (d / "c.toml").write_text('[trial]\nmodel = "model.osim"\norientations = "o.sto"\n'
                              '[calibration]\nsensor_to_opensim_deg = [-1.5707963, 0, 0]\n')
    assert main(["run", str(d / "c.toml")]) == 2
    err = capsys.readouterr().err
    assert f"{d / 'c.toml'}: [calibration] sensor_to_opensim_deg" in err and "takes degrees" in err
    assert "write -90 0 0 (degrees)" in err


@pytest.mark.parametrize("so", [(-90.0, 0.0, 0.0), (0.0, 0.0, 180.0)])
def test_python_settings_in_degrees_are_an_error(so):
    with pytest.raises(ConfigError, match=r"CalibrationSettings.sensor_to_opensim_rad .* is in radians, and .* rad "
                                          r"looks like degrees; write .* \(radians\)"):
        CalibrationSettings(sensor_to_opensim_rad=so)
    assert CalibrationSettings(sensor_to_opensim_rad=np.radians(so)).sensor_to_opensim_rad == pytest.approx(
        tuple(np.radians(so)))


def _renamed(table, old, new):
    s = dict(table.sensors)
    s[new] = s.pop(old)
    return ImuTable(table.time_s, table.rate_hz, s, {})


def test_calibrate_names_dropped_columns_with_the_closest_name(trial_dir):
    d, table = trial_dir
    write_sto(_renamed(table, "femur_r_imu", "femurr_imu"), d / "typo.sto", overwrite=True)
    with pytest.warns(UserWarning, match="femurr_imu"):
        out = native_calibrate(d / "model.osim", d / "typo.sto", d / "typo.osim",
                               sensor_to_opensim_deg=(-90, 0, 0), overwrite=True)
    text = "\n".join(out.lines)
    assert "warning: 1 data column(s) not calibrated, no body of the model: femurr_imu (closest valid name: " \
           "femur_r_imu)" in text
    assert "femurr_imu" not in out.calibration.R_body_sensor and len(out.calibration.R_body_sensor) == 7


def test_calibrate_with_no_usable_column_is_an_error(trial_dir):
    d, table = trial_dir
    s = {f"{k}_sensor": v for k, v in table.sensors.items() if k == "pelvis_imu"}
    write_sto(ImuTable(table.time_s, table.rate_hz, s, {}), d / "none.sto", overwrite=True)
    with pytest.raises(InputError, match=r"no data column is named <body>_imu .*pelvis_imu_sensor \(closest valid "
                                         r"name: pelvis_imu\)"):
        native_calibrate(d / "model.osim", d / "none.sto", d / "none.osim", overwrite=True)


def test_opensense_calibrate_refuses_a_column_with_no_body_and_names_the_closest(trial_dir):
    """OpenSense's IMUPlacer path (every column is a sensor): an unknown body is an error, not a drop."""
    from imukin.calibration import calibrate
    d, table = trial_dir
    model = load_osim(d / "model.osim")
    with pytest.raises(InputError, match=r"sensor 'tibia_R_imu': the model has no body 'tibia_R'; did you mean "
                                         r"'tibia_r_imu'\?"):
        calibrate(model, _renamed(table, "tibia_r_imu", "tibia_R_imu"), CalibrationSettings(SO))


def test_cli_calibrate_warning_on_stderr_not_stdout(trial_dir, capsys):
    """The dropped column's warning reaches the user on stderr; stdout holds only the summary (a pipe or a log
    parser never takes a warning for a result)."""
    d, table = trial_dir
    write_sto(_renamed(table, "femur_r_imu", "femurr_imu"), d / "typo_cli.sto", overwrite=True)
    capsys.readouterr()
    code = main(["calibrate", "--model", str(d / "model.osim"), "--orientations", str(d / "typo_cli.sto"), "-o",
                 str(d / "typo_cli.osim"), "--sensor-to-opensim", "-90", "0", "0"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "femurr_imu (closest valid name: femur_r_imu)" in err and "warning:" in err
    assert "warning:" not in out and "femurr_imu" not in out and "calibrated" in out


def test_cli_negative_base_heading_axis_as_a_separate_word(trial_dir, capsys):
    """``--base-heading -z`` (as the help lists it) is the same as ``--base-heading=-z``; argparse alone took
    ``-z`` for an option and refused it."""
    d, _ = trial_dir
    outs = []
    for form in (["--base-heading", "-z"], ["--base-heading=-z"]):
        o = d / f"neg_{len(form)}.osim"
        code = main(["calibrate", "--model", str(d / "model.osim"), "--orientations", str(d / "o.sto"), "-o", str(o),
                     "--sensor-to-opensim", "-90", "0", "0", "--base-imu", "pelvis_imu", *form, "--overwrite"])
        assert code == 0, capsys.readouterr().err
        outs.append(o.read_text())
    assert outs[0] == outs[1]
    assert "axis -z" in capsys.readouterr().out
