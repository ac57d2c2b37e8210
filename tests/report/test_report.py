"""imukin report without a browser: gait events against the simulator's, the stick figure against OpenSim,
the page's numbers against the files, and bad input (docs/report.md)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imukin.cli.main import is_progress_line
from imukin.errors import InputError, ModelError

ENV_SRC = str(Path(__file__).resolve().parents[2] / "src")


def cli(*args):
    import os
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", *map(str, args)], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": ENV_SRC})
    return p.returncode, p.stdout, p.stderr


def page_data(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="imukin-data">(.*?)</script>', html, re.S)
    return json.loads(m.group(1))


# --- heel strikes: the simulator's gait phase is the reference (0 = right heel strike) ----------------------

@pytest.mark.parametrize("cadence", [90.0, 110.0, 125.0])
def test_heel_strikes_match_the_simulated_gait_phase(cadence):
    from imukin.report import gait_cycles
    from imukin.simulate import GaitParams
    from imukin.simulate.gait import trial
    p = GaitParams(cadence_steps_min=cadence, stride_cv=0.0, timing_jitter=0.0, seed=2)
    static_s, walk_s = 1.0, 10.0
    m = trial(static_s, walk_s, 100.0, params=p)
    cols = {c: np.radians(m.column(c)) for c in m.labels if not c.startswith("pelvis_t")}
    g = gait_cycles(m.time_s, cols)
    period = 1.0 / p.stride_hz
    for side, shift in (("r", 0.0), ("l", 0.5)):
        truth = static_s + (np.arange(0, 20) + shift) * period
        cyc = np.asarray(g.cycles_s[side])
        assert len(cyc) >= int(walk_s / period) - 2            # every stride but the fade-in one
        starts = cyc[:, 0]
        err = np.abs(starts[:, None] - truth[None, :]).min(axis=1)
        assert err.max() <= 0.03, (side, err.max())            # within 3 frames at 100 Hz (3 % of a cycle)
        np.testing.assert_allclose(np.diff(cyc, axis=1).ravel(), period, atol=0.02)


def test_no_gait_cycles_from_standing_still():
    from imukin.report import gait_cycles
    from imukin.simulate.gait import static_pose
    m = static_pose(5.0, 100.0)
    g = gait_cycles(m.time_s, {c: np.radians(m.column(c)) for c in m.labels})
    assert g.cycles_s == {} and len(g.notes) == 2


# --- the stick figure: body origins and IMU frames against OpenSim's forward kinematics ---------------------

def test_skeleton_points_match_opensim(opensim, tmp_path):
    from imukin.model import load_osim
    from imukin.report import skeleton
    from imukin.report.build import motion_q
    from imukin.simulate import lower_limb_osim
    from imukin.simulate.gait import trial
    path = tmp_path / "m.osim"
    path.write_text(lower_limb_osim(imus=True))
    model = load_osim(path)
    mot = trial(0.2, 2.0, 100.0)
    q, lacking = motion_q(model, mot, "walk.mot")
    assert lacking == []
    frames = [30, 120, 210]
    sk = skeleton(model, q[frames])
    om = opensim.Model(str(path))
    state = om.initSystem()
    cs = om.getCoordinateSet()
    for row, k in enumerate(frames):
        for i, c in enumerate(model.coordinates):
            cs.get(c.name).setValue(state, float(q[k, i]), False)
        om.realizePosition(state)
        for j, body in zip(sk.joints, sk.bodies):
            v = om.getBodySet().get(body).getPositionInGround(state)
            np.testing.assert_allclose(sk.points_m[row, j], [v.get(0), v.get(1), v.get(2)], atol=1e-9)
        for name, (o, ax, _, _) in zip(sk.imus, sk.imu_points):
            f = om.getComponent(f"/bodyset/{name[:-4]}/{name}")
            v = f.getPositionInGround(state)
            np.testing.assert_allclose(sk.points_m[row, o], [v.get(0), v.get(1), v.get(2)], atol=1e-9)
            R = f.getTransformInGround(state).R()
            x = np.array([R.get(r, 0) for r in range(3)])
            np.testing.assert_allclose(sk.points_m[row, ax] - sk.points_m[row, o], 0.06 * x, atol=1e-9)
    # every body but the root has a segment to its parent body's origin
    assert len([s for s in sk.segments if s[1] in sk.joints]) == len(sk.bodies) - 1


# --- the page's numbers against the files themselves ---------------------------------------------------------

def _mot_columns(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "endheader")
    return lines[k + 1].split("\t"), np.loadtxt(lines[k + 2:], ndmin=2)


def test_run_writes_a_report_with_the_files_numbers(run_dir):
    res = run_dir / "res"
    html = (res / "report.html").read_text()
    assert not re.search(r"<script[^>]*\bsrc=|<link\b|<img\b|@import", html)  # nothing loaded from elsewhere
    rec = json.loads((res / "imukin-run.json").read_text())
    assert rec["stages"]["report"]["status"] == "done" and "report.html" in rec["stages"]["report"]["outputs"]
    labels, vals = _mot_columns(res / "ik_orientations.mot")
    d = page_data(html)
    ids = {f["id"] for f in d["figures"]}
    assert {f"angle-{c}" for c in labels[1:]} <= ids and "orientation-errors" in ids
    knee = vals[:, labels.index("knee_angle_r")]
    assert f"<td>knee_angle_r</td><td>deg</td><td>{knee.min():.2f}</td><td>{knee.max():.2f}</td>" \
           f"<td>{knee.max() - knee.min():.2f}</td><td>0.00 … 120.00</td>" in html
    el, ev = _mot_columns(res / "ik_orientations_orientationErrors.sto")
    rms = np.degrees(np.sqrt(np.mean(ev[:, el.index("tibia_l_imu")] ** 2)))
    assert f"<td>tibia_l_imu</td><td>{rms:.3f}</td>" in html
    assert "static window</td><td>0.000 – 0.800 s" in html and "run.toml" in html
    # the 3-D data: the frames of the .mot decimated to at most 50 Hz, each with every point
    a = d["anim"]
    assert len(a["t"]) == len(range(0, vals.shape[0], 2)) and len(a["points"][0]) % 3 == 0
    assert len(a["imus"]) == 8


def test_report_command_on_a_run_folder_with_reference(run_dir, tmp_path):
    out = tmp_path / "r.html"
    code, so, e = cli("report", run_dir / "res", "-o", out, "--reference", run_dir / "truth.mot")
    assert code == 0, e
    html = out.read_text()
    d = page_data(html)
    assert any(f["id"] == "ba-knee_angle_r" for f in d["figures"]) and "Bland" in html
    assert "gait cycles: r" in so and f"report -> {out}" in so


# --- bad input -----------------------------------------------------------------------------------------------

def test_folder_with_nothing_imukin_wrote(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    code, _, e = cli("report", tmp_path, "-o", tmp_path / "r.html")
    assert code == 2 and "holds no imukin results" in e and "--model" in e and "Traceback" not in e
    assert not (tmp_path / "r.html").exists()
    code, _, e = cli("report", tmp_path / "nope", "-o", tmp_path / "r.html")
    assert code == 2 and "results folder not found" in e


def test_motion_with_coordinates_the_model_lacks(run_dir, tmp_path):
    from imukin.report import ReportInputs, build_report
    res = run_dir / "res"
    text = (res / "ik_orientations.mot").read_text().replace("knee_angle_r", "knee_r_flex").replace(
        "ankle_angle_l", "ankle_l_flex")
    bad = tmp_path / "bad.mot"
    bad.write_text(text)
    with pytest.raises(ModelError, match="2 column.* knee_r_flex, ankle_l_flex"):
        build_report(ReportInputs(model=res / "model_calibrated.osim", motion=bad))
    code, _, e = cli("report", "--model", res / "model_calibrated.osim", "--motion", bad, "-o", tmp_path / "r.html")
    assert code == 2 and "knee_r_flex" in e and not (tmp_path / "r.html").exists()


def test_existing_output_is_kept_without_overwrite(run_dir, tmp_path):
    out = tmp_path / "r.html"
    out.write_text("mine")
    code, _, e = cli("report", run_dir / "res", "-o", out)
    assert code == 2 and "--overwrite" in e and out.read_text() == "mine"
    code, _, e = cli("report", run_dir / "res", "-o", out, "--overwrite")
    assert code == 0, e
    assert out.read_text().startswith("<!DOCTYPE html>") and sorted(p.name for p in tmp_path.iterdir()) == ["r.html"]
    code, _, e = cli("report", run_dir / "res", "-o", tmp_path / "r.png")
    assert code == 2 and ".html" in e


def test_unfinished_run_record(tmp_path):
    (tmp_path / "imukin-run.json").write_text(json.dumps({"version": 1, "config": "c.toml", "stages": {
        "calibration": {"status": "done", "outputs": {"m_calibrated.osim": "x"}},
        "ik": {"status": "started", "outputs": {"ik_a.mot": None}}}}))
    from imukin.report import find_results
    with pytest.raises(InputError, match="no finished calibration and IK stage"):
        find_results(tmp_path)
    (tmp_path / "imukin-run.json").write_text("{not json")
    with pytest.raises(InputError, match="unreadable run record"):
        find_results(tmp_path)


def test_run_without_report(run_dir, tmp_path):
    import shutil
    shutil.copytree(run_dir / "res", tmp_path / "res")
    (tmp_path / "res" / "report.html").unlink()
    cfg = tmp_path / "run.toml"
    cfg.write_text((run_dir / "run.toml").read_text().replace('"model.osim"', f'"{run_dir / "model.osim"}"')
                   .replace('"sim/', f'"{run_dir}/sim/'))
    code, so, e = cli("run", cfg, "--no-report")
    assert code == 0, e
    assert not (tmp_path / "res" / "report.html").exists() and "report ->" not in so


def test_marker_errors_and_missing_coordinates(run_dir, tmp_path):
    from imukin.report import ReportInputs, build_report
    res = run_dir / "res"
    t = np.arange(50) / 100.0
    rms = 0.004 + 0.001 * np.sin(t * 7)
    (tmp_path / "ik_marker_errors.sto").write_text(
        "Marker Errors from IK\nversion=1\nnRows=50\nnColumns=4\ninDegrees=no\nendheader\n"
        "time\ttotal_squared_error\tmarker_error_RMS\tmarker_error_max\n"
        + "".join(f"{a:.2f}\t{30 * r * r:.8f}\t{r:.8f}\t{2 * r:.8f}\n" for a, r in zip(t, rms)))
    labels, vals = _mot_columns(res / "ik_orientations.mot")
    keep = [k for k, c in enumerate(labels) if c not in ("lumbar_bending", "lumbar_rotation")]
    short = tmp_path / "short.mot"
    head = (res / "ik_orientations.mot").read_text().split("endheader")[0] + "endheader\n"
    short.write_text(head + "\t".join(labels[k] for k in keep) + "\n"
                     + "".join("\t".join(f"{v:.8f}" for v in row[keep]) + "\n" for row in vals))
    rep = build_report(ReportInputs(model=res / "model_calibrated.osim", motion=short,
                                    marker_errors=tmp_path / "ik_marker_errors.sto"))
    assert "marker-errors" in rep.figure_ids
    mm = 1e3 * rms   # shown in mm: mean over frames, RMS over frames, max
    assert f"<td>marker_error_RMS</td><td>mm</td><td>{mm.mean():.3f}</td><td>{np.sqrt(np.mean(mm ** 2)):.3f}</td>" \
           f"<td>{mm.max():.3f}</td><td>0</td>" in rep.html
    fig = next(f for f in page_data(rep.html)["figures"] if f["id"] == "marker-errors")
    assert [tr["name"] for tr in fig["data"]] == ["RMS", "max"]   # total_squared_error [m²]: table only
    np.testing.assert_allclose(fig["data"][1]["y"], 2 * mm, atol=1e-4)
    assert any(ln.endswith("shown at their defaults: lumbar_bending, lumbar_rotation") for ln in rep.lines)
    assert "angle-lumbar_bending" not in rep.figure_ids and "orientation-errors" not in rep.figure_ids


# --- the calibration summary: the movement refinement from the calibrated model's record ---------------------

def test_calibration_shows_the_movement_refinement(run_dir, tmp_path):
    import html as H

    from imukin.model import read_calibration_record
    res = run_dir / "res"
    page = (res / "report.html").read_text()
    ref = read_calibration_record(res / "model_calibrated.osim")["refinement"]   # imukin run refines by default
    cal = page[page.index('<section id="calibration">'):page.index('<section id="provenance">')]
    w = ref["window_s"]
    # applied only when a mounting changed: on fused data the bias guard may keep every one (calibration/refine.py)
    if ref["applied"]:
        assert f"Applied over {w[0]:.2f}–{w[1]:.2f} s ({ref['n_frames']} frames" in cal
        assert f"{ref['residual_before_deg']:.3f} → {ref['residual_after_deg']:.3f} deg" in cal
    else:
        assert not any(v["refined"] for v in ref["sensors"].values())
        assert f"Not applied over {w[0]:.2f}–{w[1]:.2f} s: the static calibration is kept." in cal
    assert len(ref["sensors"]) == 8
    for name, v in ref["sensors"].items():
        assert (f"<td>{name}</td><td>{'refined' if v['refined'] else 'kept'}</td><td>{v['angle_deg']:.2f}</td>"
                in cal), name
        assert f"<td>{v['observed_dof']} of 3</td><td>{H.escape(v['reason'])}</td>" in cal, name
    for j in ref["joints"]:
        assert f"<td>{j['name']}</td>" in cal
    # a model calibrated without the refinement says so
    text = (res / "model_calibrated.osim").read_text()
    start = text.index("<!-- imukin-calibration")
    end = text.index("-->", start)
    rec = json.loads(text[start + len("<!-- imukin-calibration"):end].replace("-\\u002d", "--"))
    rec.pop("refinement")
    body = json.dumps(rec).replace("--", "-\\u002d")   # as the writer does: no "--" inside an XML comment
    (tmp_path / "m.osim").write_text(text[:start] + "<!-- imukin-calibration " + body + " " + text[end:])
    from imukin.report import ReportInputs, build_report
    rep = build_report(ReportInputs(model=tmp_path / "m.osim", motion=res / "ik_orientations.mot"))
    assert "Movement refinement</h3><p>None: the mountings are the static calibration" in rep.html


# --- imukin validate's results in the report -----------------------------------------------------------------

def test_validate_results_are_found_and_shown(run_dir, tmp_path):
    """`imukin validate` (offset mean) into a subfolder; `imukin report` finds its comparison.json and shows the
    same numbers (the defaults, offset none, would give others); --validation names one."""
    import shutil
    res = tmp_path / "res"
    shutil.copytree(run_dir / "res", res)
    code, so, e = cli("validate", res / "ik_orientations.mot", run_dir / "truth.mot", "-o", res / "validation",
                      "--offset", "mean", "--no-plots")
    assert code == 0, e
    comp = json.loads((res / "validation" / "comparison.json").read_text())
    code, so, e = cli("report", res, "-o", tmp_path / "r.html")
    assert code == 0, e
    # IMU IK leaves the pelvis translations at their defaults: the walker's metres of travel are not its error
    assert "largest RMSE" in so and " m (pelvis_t" not in so, so
    assert "3 coordinate(s) constant in the test, not estimated and not scored: pelvis_tx, pelvis_ty, pelvis_tz" in so
    html = (tmp_path / "r.html").read_text()
    assert "comparison.json (imukin validate)" in html and "offset mean" in html
    for c in comp["coordinates"]:
        row = (f"<td>{c['name']}</td><td>{c['unit']}</td><td>{c['n_frames']}</td><td>{c['rmse']:.2f}</td>"
               f"<td>{c['bias']:.2f}</td>")
        assert row in html, row
    ids = {f["id"] for f in page_data(html)["figures"]}
    assert {f"ba-{c['name']}" for c in comp["coordinates"]} <= ids
    # the same through --validation, from a folder that does not hold it
    code, so, e = cli("report", "--model", res / "model_calibrated.osim", "--motion", res / "ik_orientations.mot",
                      "--validation", res / "validation" / "comparison.json", "-o", tmp_path / "r2.html")
    assert code == 0, e
    knee = next(c for c in comp["coordinates"] if c["name"] == "knee_angle_r")
    assert f"<td>knee_angle_r</td><td>deg</td><td>{knee['n_frames']}</td><td>{knee['rmse']:.2f}</td>" in \
        (tmp_path / "r2.html").read_text()


def test_bad_validation_file(run_dir, tmp_path):
    bad = tmp_path / "comparison.json"
    bad.write_text('{"test": "x.mot"}')
    res = run_dir / "res"
    code, so, e = cli("report", res, "--validation", bad, "-o", tmp_path / "r.html")
    err = [ln for ln in e.splitlines() if not is_progress_line(ln)]
    assert code == 2 and len(err) == 1 and "not an `imukin validate` comparison.json (no 'sync' entry)" in err[0] \
        and str(bad) in err[0], e
    code, so, e = cli("report", res, "--validation", bad, "--reference", run_dir / "truth.mot",
                      "-o", tmp_path / "r.html")
    err = [ln for ln in e.splitlines() if not is_progress_line(ln)]
    assert code == 2 and len(err) == 1 and "not both" in err[0], e
    assert not (tmp_path / "r.html").exists()


# --- the model's markers in the 3-D view, against OpenSim ----------------------------------------------------

def test_skeleton_markers_match_opensim(opensim):
    from tests.conftest import SHARED, need

    from imukin.io import read_mot
    from imukin.model import load_osim
    from imukin.report import skeleton
    from imukin.report.build import motion_q
    path = need(SHARED / "gait2354" / "subject01_simbody.osim")
    model = load_osim(path)
    mot = read_mot(need(SHARED / "gait2354" / "subject01_walk1_ik.mot"))
    q, _ = motion_q(model, mot, "walk1_ik.mot")
    frames = [0, 40, 72]
    sk = skeleton(model, q[frames])
    assert len(sk.markers) == len(model.markers) == 39
    om = opensim.Model(str(path))
    state = om.initSystem()
    cs = om.getCoordinateSet()
    ms = om.getMarkerSet()
    for row, k in enumerate(frames):
        for i, c in enumerate(model.coordinates):
            cs.get(c.name).setValue(state, float(q[k, i]), False)
        om.realizePosition(state)
        for name, pi in zip(sk.markers, sk.marker_points):
            v = ms.get(name).getLocationInGround(state)
            np.testing.assert_allclose(sk.points_m[row, pi], [v.get(0), v.get(1), v.get(2)], atol=1e-9,
                                       err_msg=name)


def test_a_demo_folder_needs_only_the_motion(tmp_path):
    """An `imukin demo` folder holds two trials and one calibrated model: --motion alone picks the trial (it used
    to ask "which one?" for the model too); with neither, the question names both trials."""
    from imukin.errors import InputError
    from imukin.report import find_results
    for stem in ("ik_walk", "ik_sit_to_stand"):
        (tmp_path / f"{stem}.mot").write_text("x")
        (tmp_path / f"{stem}_orientationErrors.sto").write_text("x")
    (tmp_path / "model_calibrated.osim").write_text("x")
    inp = find_results(tmp_path, motion=tmp_path / "ik_walk.mot")
    assert inp.motion == tmp_path / "ik_walk.mot" and inp.model == tmp_path / "model_calibrated.osim"
    assert inp.errors == tmp_path / "ik_walk_orientationErrors.sto"
    with pytest.raises(InputError, match=r"ik_sit_to_stand\.mot, ik_walk\.mot.*which one"):
        find_results(tmp_path)


# --- the static pose the calibration used, from the calibrated model's record --------------------------------

@pytest.mark.parametrize("window", [(0.2, 0.7), None])
def test_calibration_section_shows_the_static_window_used(run_dir, tmp_path, window, capsys):
    from imukin.cli.main import main
    from imukin.io import read_sto
    from imukin.model import read_calibration_record
    from imukin.report import ReportInputs, build_report
    orient = run_dir / "sim" / "orientations.sto"
    cal = tmp_path / "cal.osim"
    argv = ["calibrate", "--model", str(run_dir / "model.osim"), "--orientations", str(orient), "--refine", "none",
            "--no-refine-heading", "-o", str(cal)] + (["--static-window", *map(str, window)] if window else [])
    assert main(argv) == 0
    assert main(["ik", "--model", str(cal), "--orientations", str(orient), "-o", str(tmp_path / "ik.mot")]) == 0
    capsys.readouterr()
    t = read_sto(orient).time_s
    rec = read_calibration_record(cal)["static"]
    rep = build_report(ReportInputs(model=cal, motion=tmp_path / "ik.mot"))
    sec = rep.html[rep.html.index('<section id="calibration">'):rep.html.index('<section id="provenance">')]
    if window:
        inside = t[(t >= window[0]) & (t <= window[1])]     # the samples of the file inside the window
        assert rec == {"method": "window mean", "window_s": list(window), "n_samples": inside.size,
                       "samples_s": [pytest.approx(inside[0], abs=1e-12), pytest.approx(inside[-1], abs=1e-12)]}
        assert (f"static window</td><td>{window[0]:.3f} – {window[1]:.3f} s (mean of {inside.size} samples, "
                f"{inside[0]:.3f} – {inside[-1]:.3f} s)") in sec
        assert "first sample" not in sec
    else:
        assert rec["method"] == "first sample" and rec["window_s"] is None and rec["n_samples"] == 1
        assert rec["samples_s"] == [pytest.approx(t[0], abs=1e-12)] * 2
        assert f"static window</td><td>first sample (OpenSense), at {t[0]:.3f} s" in sec


def test_a_record_without_the_static_window_still_reads(run_dir, tmp_path):
    """Models calibrated before the record kept the static window: read as before, the report says so."""
    from imukin.model import read_calibration_record
    from imukin.report import ReportInputs, build_report
    res = run_dir / "res"
    text = (res / "model_calibrated.osim").read_text()
    start = text.index("<!-- imukin-calibration")
    end = text.index("-->", start)
    rec = json.loads(text[start + len("<!-- imukin-calibration"):end].replace("-\\u002d", "--"))
    assert rec.pop("static")["window_s"] == [0.0, 0.8]     # run.toml's static_window_s
    body = json.dumps(rec).replace("--", "-\\u002d")
    (tmp_path / "m.osim").write_text(text[:start] + "<!-- imukin-calibration " + body + " " + text[end:])
    assert "static" not in read_calibration_record(tmp_path / "m.osim")
    rep = build_report(ReportInputs(model=tmp_path / "m.osim", motion=res / "ik_orientations.mot"))
    assert "static window</td><td>not recorded (calibrated before imukin recorded it" in rep.html


# --- an imukin batch trial folder ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def batch_out(tmp_path_factory) -> Path:
    """``OUT`` of `imukin batch` on a synthetic study of 1 subject x 1 trial (no reports), beside its ``root``."""
    from imukin.apps.batch import run_batch
    from imukin.apps.batch_synth import write_synthetic_study
    d = tmp_path_factory.mktemp("batchreport")
    root = write_synthetic_study(d / "root", 1, 1)
    res = run_batch(root, d / "out", workers=1, report=False)
    assert not res.failed, res.failed
    return d / "out"


def _trial_dir(out: Path) -> Path:
    (t,) = [p for p in (out / "sub-01").iterdir() if p.is_dir() and p.name != "calibration"]
    return t


def test_report_reads_a_batch_trial_folder(batch_out, tmp_path):
    import tomllib

    from imukin.io.files import file_digest
    from imukin.report import find_results
    trial = _trial_dir(batch_out)
    inp = find_results(trial)
    (cal,) = (batch_out / "sub-01" / "calibration").glob("*_calibrated.osim")   # the layout docs/batch.md states
    assert inp.model == cal and inp.motion == trial / f"ik_{trial.name}.mot"
    assert inp.errors == trial / f"ik_{trial.name}_orientationErrors.sto"
    study = batch_out.parent / "root" / "study.toml"
    assert inp.config == study and inp.settings == {"study subject": "sub-01", "trial": trial.name}
    rec = json.loads((trial / "imukin-batch-trial.json").read_text())
    assert rec["inputs"]["calibrated model"] == file_digest(cal)   # the digest the report checks is the record's
    out = tmp_path / "r.html"
    code, so, e = cli("report", trial, "-o", out)
    assert code == 0, e
    html = out.read_text()
    assert f"<title>imukin batch: sub-01/{trial.name}" in html
    sec = html[html.index('<section id="calibration">'):html.index('<section id="provenance">')]
    w = tomllib.loads(study.read_text())["calibration"]["static_window_s"]   # what the study asked for
    assert f"static window</td><td>{w[0]:.3f} – {w[1]:.3f} s (mean of" in sec and "first sample" not in sec
    assert "orientation-errors" in {f["id"] for f in page_data(html)["figures"]}


def test_batch_folders_that_are_not_one_finished_trial(batch_out, tmp_path):
    import shutil

    from imukin.report import find_results
    out = tmp_path / "out"
    shutil.copytree(batch_out, out)
    trial = _trial_dir(out)
    with pytest.raises(InputError, match="an `imukin batch` output folder, not one trial's"):
        find_results(out)
    with pytest.raises(InputError, match="subject's calibration folder, not a trial's"):
        find_results(out / "sub-01" / "calibration")
    # the calibration redone since the trial ran: its model is not the one the IK used
    (cal,) = (out / "sub-01" / "calibration").glob("*_calibrated.osim")
    good = cal.read_text()
    cal.write_text(good.replace("<Model", "<!-- edited -->\n<Model", 1))
    with pytest.raises(InputError, match="changed since the trial sub-01/.* ran"):
        find_results(trial)
    assert find_results(trial, model=cal).model == cal      # named by hand: taken as given
    cal.write_text(good)
    rec = json.loads((trial / "imukin-batch-trial.json").read_text())
    (trial / "imukin-batch-trial.json").write_text(json.dumps({**rec, "status": "started"}))
    with pytest.raises(InputError, match="did not finish \\(status started\\)"):
        find_results(trial)
