"""``imukin opensim ik`` / ``imukin ik --markers`` and the InverseKinematicsTool setup reader: outputs as
OpenSim writes them, and one clear error (exit 2, nothing written) for each kind of bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from imukin.cli.main import main
from imukin.errors import ConfigError
from imukin.io import read_mot
from imukin.io.marker_setup import read_ik_task_set, read_marker_ik_setup
from tests.conftest import SHARED, need
from tests.ik.test_marker_ik import SHIPPED_MAX_DEG, SHIPPED_RMS_DEG

GAIT = SHARED / "gait2354"


@pytest.fixture
def trial(tmp_path):
    """The gait2354 IK setup with its model and walk1 beside it, in a writable folder."""
    for f in ("subject01_Setup_IK.xml", "subject01_simbody.osim", "subject01_walk1.trc"):
        shutil.copy(need(GAIT / f), tmp_path / f)
    return tmp_path


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_setup_reader():
    st = read_marker_ik_setup(need(GAIT / "subject01_Setup_IK.xml"))
    assert st.name == "subject01" and st.constraint_weight == 20 and st.accuracy == 1e-5
    assert st.time_range == (0.4, 1.6) and st.report_errors and not st.report_marker_locations
    assert st.model_file == GAIT / "subject01_simbody.osim" and st.marker_file == GAIT / "subject01_walk1.trc"
    assert st.output_motion_file == GAIT / "subject01_walk1_ik.mot"
    assert len(st.marker_weights) == 31 and st.marker_weights["R.ASIS"] == 10 and st.marker_weights["Top.Head"] == 0.1
    assert [(c.name, c.weight, c.value_type) for c in st.coordinate_tasks][:1] == [("subtalar_angle_r", 1000,
                                                                                     "default_value")]
    assert st.errors_file.name == "subject01_ik_marker_errors.sto"
    m, c = read_ik_task_set(GAIT / "subject01_Setup_IK.xml")
    assert len(m) == 31 and len(c) == 4


@pytest.mark.parametrize("old,new,match", [
    ("<constraint_weight>20</constraint_weight>", "<constraint_wieght>20</constraint_wieght>",
     r"unknown element <constraint_wieght>.*did you mean <constraint_weight>"),
    ("<weight>0.5</weight>", "<wieght>0.5</wieght>", r"unknown element <wieght> in <IKMarkerTask>.*<weight>"),
    ("<value_type>default_value</value_type>", "<value_type>default</value_type>",
     r"<value_type> 'default' is not one of"),
    ("<time_range> 0.4 1.6</time_range>", "<time_range> 1.6 0.4</time_range>", "end 0.4 is before start 1.6"),
    ("<accuracy>1e-005</accuracy>", "<accuracy>fine</accuracy>", "<accuracy> must be a number"),
])
def test_setup_errors_name_file_and_line(trial, old, new, match):
    p = trial / "subject01_Setup_IK.xml"
    p.write_text(p.read_text().replace(old, new, 1))
    with pytest.raises(ConfigError, match=match) as e:
        read_marker_ik_setup(p)
    assert str(p) in str(e.value) and e.value.line is not None


def test_opensim_ik_writes_opensims_files(trial, tmp_path, capsys):
    res = tmp_path / "res"
    rc, out, err = _run(["opensim", "ik", trial / "subject01_Setup_IK.xml", "--results-dir", res], capsys)
    assert rc == 0, err
    assert "73 frames 0.400-1.600 s" in out and "marker error RMS" in out and "no coordinate at a limit" in out
    mot = read_mot(res / "subject01_walk1_ik.mot")
    ref = read_mot(GAIT / "subject01_walk1_ik.mot")
    assert mot.labels == ref.labels and mot.in_degrees
    d = mot.values - ref.values   # rotational columns in degrees, translations in metres, as OpenSim writes
    rot = [k for k, lab in enumerate(ref.labels) if not lab.startswith("pelvis_t")]
    assert np.sqrt(np.mean(d[:, rot] ** 2, axis=0)).max() < SHIPPED_RMS_DEG
    assert np.abs(d[:, rot]).max() < SHIPPED_MAX_DEG
    e = read_mot(res / "subject01_ik_marker_errors.sto")
    assert e.labels == ["total_squared_error", "marker_error_RMS", "marker_error_max"]
    assert 0.01 < e.values[:, 1].mean() < 0.03  # metres, as OpenSim: ~21 mm on this trial
    assert not (res / "subject01_ik_model_marker_locations.sto").exists()  # report_marker_locations defaults off
    before = (res / "subject01_walk1_ik.mot").read_bytes()
    rc, out, err = _run(["opensim", "ik", trial / "subject01_Setup_IK.xml", "--results-dir", res], capsys)
    assert rc == 2 and "exists already" in err and "nothing was written" in err
    assert (res / "subject01_walk1_ik.mot").read_bytes() == before
    rc, out, err = _run(["opensim", "ik", trial / "subject01_Setup_IK.xml", "--results-dir", res, "--overwrite",
                         "--json"], capsys)
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["frames"] == 73 and 0.01 < doc["marker_error_rms_m"] < 0.03 and len(doc["markers"]) == 31


def test_opensim_ik_default_paths_and_marker_locations_load_in_opensim(trial, capsys, opensim):
    p = trial / "subject01_Setup_IK.xml"
    p.write_text(p.read_text().replace("</output_motion_file>", "</output_motion_file>\n\t\t<report_marker_locations>"
                                       "true</report_marker_locations>\n\t\t<results_directory>out"
                                       "</results_directory>"))
    rc, out, err = _run(["opensim", "ik", p], capsys)
    assert rc == 0, err
    assert (trial / "subject01_walk1_ik.mot").is_file()   # relative to the setup, as OpenSim writes it
    loc = trial / "out" / "subject01_ik_model_marker_locations.sto"
    tab = opensim.TimeSeriesTable(str(loc))
    assert tab.getNumRows() == 73 and list(tab.getColumnLabels())[:3] == ["R.ASIS_tx", "R.ASIS_ty", "R.ASIS_tz"]
    mot = opensim.Storage(str(trial / "subject01_walk1_ik.mot"))
    assert mot.getSize() == 73 and mot.isInDegrees()


def test_native_marker_ik(trial, capsys):
    out_mot = trial / "walk.mot"
    rc, out, err = _run(["ik", "--model", trial / "subject01_simbody.osim", "--markers", trial / "subject01_walk1.trc",
                         "--tasks", trial / "subject01_Setup_IK.xml", "-o", out_mot], capsys)
    assert rc == 0, err
    assert "151 frames" in out and (trial / "walk_marker_errors.sto").is_file()
    assert read_mot(out_mot).values.shape == (151, 23)
    # without tasks: every model marker in the file, weight 1 (OpenSim's default)
    rc, out, err = _run(["ik", "--model", trial / "subject01_simbody.osim", "--markers", trial / "subject01_walk1.trc",
                         "-o", trial / "all.mot"], capsys)
    assert rc == 0, err
    assert "markers" in out
    rc, out, err = _run(["ik", "--model", trial / "subject01_simbody.osim", "-o", trial / "x.mot"], capsys)
    assert rc == 2 and "give --orientations (IMU IK) or --markers (marker IK)" in err
    rc, out, err = _run(["ik", "--model", trial / "subject01_simbody.osim", "--markers", trial / "subject01_walk1.trc",
                         "--time", "1.6", "0.4", "-o", trial / "rev.mot"], capsys)
    assert rc == 2 and "the start must come before the end" in err and not (trial / "rev.mot").exists()


def _bad(trial, capsys, edit=None, trc_edit=None):
    p = trial / "subject01_Setup_IK.xml"
    if edit:
        p.write_text(edit(p.read_text()))
    if trc_edit:
        t = trial / "subject01_walk1.trc"
        t.write_text(trc_edit(t.read_text()))
    res = trial / "res"
    rc, out, err = _run(["opensim", "ik", p, "--results-dir", res], capsys)
    assert rc == 2, (out, err)
    assert not res.exists() or not any(res.iterdir())  # nothing half written
    assert len(err.strip().splitlines()) == 1 and err.startswith("imukin: error: ")
    return err


def test_unknown_marker_names_the_closest(trial, capsys):
    err = _bad(trial, capsys, edit=lambda s: s.replace('<IKMarkerTask name="R.Heel">', '<IKMarkerTask name="R.Hel">'))
    assert "marker task 'R.Hel'" in err and "R.Heel" in err and "subject01_Setup_IK.xml:" in err


def test_unknown_coordinate_task(trial, capsys):
    err = _bad(trial, capsys, edit=lambda s: s.replace('<IKCoordinateTask name="mtp_angle_r">',
                                                       '<IKCoordinateTask name="mtp_angle">'))
    assert "coordinate task 'mtp_angle'" in err and "mtp_angle_r" in err


def test_time_range_outside_the_data(trial, capsys):
    err = _bad(trial, capsys, edit=lambda s: s.replace("<time_range> 0.4 1.6</time_range>",
                                                       "<time_range> 5 6</time_range>"))
    assert "outside the marker data" in err


def test_millimetres_read_as_metres_is_a_unit_problem(trial, capsys):
    def to_m(text):
        lines = text.splitlines(keepends=True)
        lines[2] = lines[2].replace("\tmm\t", "\tm\t")
        return "".join(lines)
    err = _bad(trial, capsys, trc_edit=to_m)
    assert "unit problem" in err and "millimetres" in err


def test_markers_missing_from_the_whole_trial(trial, capsys):
    # a weighted marker renamed in the data: a warning naming it, the rest solved
    def rename(text):
        lines = text.splitlines(keepends=True)
        lines[3] = lines[3].replace("R.Shank.Front", "RShankFront")
        return "".join(lines)
    t = trial / "subject01_walk1.trc"
    t.write_text(rename(t.read_text()))
    rc, out, err = _run(["opensim", "ik", trial / "subject01_Setup_IK.xml", "--results-dir", trial / "r"], capsys)
    assert rc == 0, err
    assert "no data in the whole trial and are not tracked: R.Shank.Front" in err  # a warning: stderr
    assert "warning" not in out and "R.Shank.Front" not in out
    # all the markers of the right shank and foot gone: an error naming what cannot be determined
    def drop(text):
        lines = text.splitlines(keepends=True)
        for m in ("R.Shank.Upper", "R.Shank.Rear", "R.Heel", "R.Midfoot.Sup", "R.Midfoot.Lat", "R.Toe.Tip",
                  "R.Toe.Lat", "R.Toe.Med"):
            lines[3] = lines[3].replace(f"\t{m}\t", f"\tX{m}\t")
        return "".join(lines)
    t.write_text(drop(t.read_text()))
    err = _bad(trial, capsys)
    assert "too few markers remain" in err and "knee_angle_r" in err


def test_coordinate_task_from_file(trial, capsys):
    """value_type from_file: the coordinate_file (degrees) interpolated at the marker frames, in radians."""
    shutil.copy(GAIT / "subject01_walk1_ik.mot", trial / "coords.mot")
    p = trial / "subject01_Setup_IK.xml"
    text = p.read_text().replace("<coordinate_file></coordinate_file>", "<coordinate_file>coords.mot</coordinate_file>")
    task = ('<IKCoordinateTask name="knee_angle_r"><apply>true</apply><weight>100000</weight>'
            '<value_type>from_file</value_type><value>0</value></IKCoordinateTask>')
    p.write_text(text.replace("</objects>", task + "</objects>", 1))
    rc, out, err = _run(["opensim", "ik", p, "--results-dir", trial / "r"], capsys)
    assert rc == 0, err
    ours = read_mot(trial / "r" / "subject01_walk1_ik.mot")
    coords = read_mot(trial / "coords.mot")
    # held on the file's values [deg] by the heavy task, interpolated at the TRC's times (0.417 s against the
    # file's 0.41667 s: 0.1 deg apart on the swinging knee, so a sample-for-sample copy would fail this)
    file_knee = np.interp(ours.time_s, coords.time_s, coords.column("knee_angle_r"))
    assert np.abs(ours.column("knee_angle_r") - file_knee).max() < 0.03   # quintic, not linear, between samples
    assert np.abs(ours.column("knee_angle_r") - coords.column("knee_angle_r")).max() > 0.05
    # from_file without a coordinate_file: an error naming the task
    p.write_text(p.read_text().replace("<coordinate_file>coords.mot</coordinate_file>", "<coordinate_file />"))
    rc, out, err = _run(["opensim", "ik", p, "--results-dir", trial / "r2"], capsys)
    assert rc == 2 and "knee_angle_r" in err and "from_file" in err


def test_unknown_marker_unlike_any_lists_what_there_is(trial, capsys):
    """A marker task like no marker (ratio < 0.6): no unrelated 'closest' names, the counts and a few names."""
    err = _bad(trial, capsys, edit=lambda s: s.replace('<IKMarkerTask name="R.Heel">',
                                                       '<IKMarkerTask name="R.Shoulder">'))
    assert "marker task 'R.Shoulder'" in err and "R.Shank" not in err
    assert "in the marker file: none close; 41 markers: R.ASIS, L.ASIS" in err


def test_no_model_marker_in_the_data_names_both_sides(trial, capsys):
    """Every marker renamed (markers missing from the whole trial) and no task set: one line naming the
    model, the counts and a few names of each side; nothing written."""
    t = trial / "subject01_walk1.trc"
    lines = t.read_text().splitlines(keepends=True)
    lines[3] = "\t".join("X" + c if c.strip() and c not in ("Frame#", "Time") else c for c in lines[3].split("\t"))
    t.write_text("".join(lines))
    out = trial / "w.mot"
    rc, so, err = _run(["ik", "--model", trial / "subject01_simbody.osim", "--markers", t, "-o", out], capsys)
    assert rc == 2 and not out.exists() and not (trial / "w_marker_errors.sto").exists()
    assert len(err.strip().splitlines()) == 1 and err.startswith("imukin: error: ")
    assert "none of the 39 markers of model 'subject01'" in err and "41 markers: XR.ASIS, XL.ASIS" in err and "R.ASIS" in err


def test_opensim_ik_solver_option(trial, capsys):
    """--solver opensim names OpenSim's optimizer and the early stops in the summary and the .mot header;
    --solver exact (the default) says how it relates to OpenSim's; a wrong value is one line, exit 2."""
    p = trial / "subject01_Setup_IK.xml"
    p.write_text(p.read_text().replace("<time_range> 0.4 1.6</time_range>", "<time_range> 0.4 0.5</time_range>"))
    rc, out, err = _run(["opensim", "ik", p, "--results-dir", trial / "os", "--solver", "opensim", "--json"], capsys)
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["frames"] == 7
    assert any("OpenSim solver: Simbody's L-BFGS at accuracy 1e-05" in line for line in doc["summary"])
    assert any("OpenSim's solver" in line and ("stopped short" in line or "reached the minimum" in line)
               for line in doc["summary"])
    assert "imukin_solver=opensim" in (trial / "os" / "subject01_walk1_ik.mot").read_text()
    rc, out, err = _run(["opensim", "ik", p, "--results-dir", trial / "ex"], capsys)
    assert rc == 0, err
    assert "exact minimum of OpenSim's cost on every frame" in out and "--solver opensim reproduces" in out
    assert "imukin_solver=exact" in (trial / "ex" / "subject01_walk1_ik.mot").read_text()
    with pytest.raises(SystemExit) as ex:
        _run(["opensim", "ik", p, "--results-dir", trial / "bad", "--solver", "ipopt"], capsys)
    assert ex.value.code == 2 and "invalid choice: 'ipopt'" in capsys.readouterr().err
    assert not (trial / "bad").exists()
    from imukin.workflow import run_marker_ik_setup
    with pytest.raises(ConfigError, match="solver must be one of exact, opensim"):
        run_marker_ik_setup(p, results_dir=trial / "bad", solver="ipopt")
