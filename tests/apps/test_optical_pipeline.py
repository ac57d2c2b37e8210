"""``imukin opensim pipeline`` and ``imukin run`` with [markers]: the optical chain on OpenSim's gait2354 subject01
(static -> fill -> scale + MarkerPlacer -> walk1 -> fill -> marker IK) against the tools run one after the other,
OpenSim's shipped IK, the withheld marker positions of cut gaps; resuming; the bad inputs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from imukin.cli.main import is_progress_line
from imukin.io import read_mot
from imukin.io.markers import read_trc, write_trc
from imukin.model import load_osim
from tests.conftest import ROOT, SHARED, need

GAIT = SHARED / "gait2354"
SEGMENTS = ROOT / "docs" / "segments_gait2354.toml"
FILES = ("gait2354_simbody.osim", "gait2354_Scale_MarkerSet.xml", "subject01_Setup_Scale.xml",
         "subject01_Setup_IK.xml", "subject01_static.trc", "subject01_walk1.trc")
STAGES = ("fill-static", "scale", "fill-trial", "marker-ik", "report")   # report: report.html (docs/report.md)
SHIPPED_RMS_DEG, SHIPPED_MAX_DEG = 0.05, 0.2   # issue 11's tolerance for the walk IK vs subject01_walk1_ik.mot


def run(*args, cwd=None):
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", *map(str, args)], capture_output=True, text=True,
                       cwd=cwd)
    return p.returncode, p.stdout, "".join(ln for ln in p.stderr.splitlines(True) if not is_progress_line(ln))


def _subject(d):
    """The gait2354 inputs (no scaled model: the scale writes it) in a writable folder ``d``."""
    d.mkdir(parents=True, exist_ok=True)
    for f in FILES:
        shutil.copy(need(GAIT / f), d / f)
    return d


def _pipeline(d, out, *extra):
    return run("opensim", "pipeline", "--scale", d / "subject01_Setup_Scale.xml", "--ik", d / "subject01_Setup_IK.xml",
               "-o", out, *extra)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """The pipeline (--json) and, separately, `imukin opensim scale` then `imukin opensim ik` on the same files."""
    base = tmp_path_factory.mktemp("optical")
    d = _subject(base / "subject")
    out = base / "out"
    rc, so, se = _pipeline(d, out, "--json")
    assert rc == 0, se
    sep = _subject(base / "separate")
    rc2, _, se2 = run("opensim", "scale", sep / "subject01_Setup_Scale.xml")
    assert rc2 == 0, se2
    rc3, _, se3 = run("opensim", "ik", sep / "subject01_Setup_IK.xml", "--results-dir", sep / "ik")
    assert rc3 == 0, se3
    return {"dir": d, "out": out, "json": json.loads(so), "stderr": se, "separate": sep}


def _mot(path):
    m = read_mot(path)
    return m, {lab: m.values[:, k] for k, lab in enumerate(m.labels)}


def test_pipeline_equals_scale_then_ik(chain):
    out, sep = chain["out"], chain["separate"]
    assert {p.name for p in out.iterdir()} >= {"subject01_simbody.osim", "subject01_scaledOnly.osim",
                                               "subject01_scaleSet_applied.xml", "subject01_static_output.mot",
                                               "subject01_walk1_ik.mot", "subject01_ik_marker_errors.sto",
                                               "subject01_ik_marker_errors.png", "imukin-run.json"}
    a, b = load_osim(out / "subject01_simbody.osim"), load_osim(sep / "subject01_simbody.osim")
    mb = {m.name: m for m in b.markers}
    assert [m.name for m in a.markers] == [m.name for m in b.markers]
    for m in a.markers:   # the same numbers: the filled static trial of a complete trial is the trial
        assert m.frame == mb[m.name].frame and np.array_equal(m.location_m, mb[m.name].location_m), m.name
    for f in ("subject01_scaleSet_applied.xml", "subject01_scaledOnly.osim", "subject01_simbody.osim",
              "subject01_static_output.mot"):
        assert (out / f).read_text() == (sep / f).read_text(), f
    ma, ca = _mot(out / "subject01_walk1_ik.mot")
    mb_, cb = _mot(sep / "ik" / "subject01_walk1_ik.mot")
    assert ma.labels == mb_.labels
    np.testing.assert_array_equal(ma.values, mb_.values)
    ea, eb = read_mot(out / "subject01_ik_marker_errors.sto"), read_mot(sep / "ik" / "subject01_ik_marker_errors.sto")
    np.testing.assert_array_equal(ea.values, eb.values)


def test_summary_and_json(chain):
    js, se = chain["json"], chain["stderr"]
    assert set(js) >= {"model", "motion", "marker_errors", "plot", "markers_used", "gaps", "marker_error_rms_m",
                       "marker_error_max_m", "at_limits", "lines", "record"}
    # the markers used are the IK setup's applied marker tasks that the trial holds
    from imukin.io.marker_setup import read_marker_ik_setup
    st = read_marker_ik_setup(chain["dir"] / "subject01_Setup_IK.xml")
    walk = read_trc(chain["dir"] / "subject01_walk1.trc")
    assert set(js["markers_used"]) == {n for n in st.marker_weights if n in walk.names}
    assert js["gaps"]["static"]["gaps"] == 0 and js["gaps"]["trial"]["gaps"] == 0
    # RMS / max from the errors file the IK wrote (OpenSim's layout: marker_error_RMS, marker_error_max)
    err = read_mot(chain["out"] / "subject01_ik_marker_errors.sto")
    rms = err.values[:, err.labels.index("marker_error_RMS")]
    mx = err.values[:, err.labels.index("marker_error_max")]
    assert js["marker_error_rms_m"] == pytest.approx(rms.mean(), rel=1e-9)
    assert js["marker_error_max_m"] == pytest.approx(mx.max(), rel=1e-9)
    assert isinstance(js["at_limits"], dict)
    for k in ("summary:", "markers used in the IK", "marker error RMS", "coordinates at a limit", "scaled model ->"):
        assert k in se, k
    assert [ln.split("]")[0][1:] for ln in se.splitlines() if ln.startswith("[")] == list(STAGES)


def test_report_of_the_chain(chain):
    """report.html: OpenSim's scale factors (its subject01_scaleSet_applied.xml), the marker error of the errors
    file, the scaled model's markers in the 3-D view, no IMU or calibration section."""
    import re
    out = chain["out"]
    html = (out / "report.html").read_text()
    assert chain["json"]["report"] == str(out / "report.html")
    assert not re.search(r"<script[^>]*\bsrc=|<link\b|<img\b", html)   # offline
    ref = {}
    for m in re.finditer(r"<Scale>\s*<scales>([^<]+)</scales>\s*<segment>([^<]+)</segment>",
                         (GAIT / "subject01_scaleSet_applied.xml").read_text()):
        ref[m.group(2).strip()] = [float(v) for v in m.group(1).split()]
    got = {m.group(1): [float(m.group(k)) for k in (2, 3, 4)] for m in re.finditer(
        r"<tr><td>(\w+)</td><td>([\d.]+)</td><td>([\d.]+)</td><td>([\d.]+)</td></tr>",
        html[html.index('<section id="scaling">'):])}
    bodies = [b for b in ref if b != "ground"]
    assert set(got) == set(bodies)
    for b in bodies:
        np.testing.assert_allclose(got[b], ref[b], atol=2e-4, err_msg=b)   # 4 decimals shown
    err = read_mot(out / "subject01_ik_marker_errors.sto")
    d = json.loads(re.search(r'id="imukin-data">(.*?)</script>', html, re.S).group(1))
    fig = next(f for f in d["figures"] if f["id"] == "marker-errors")
    np.testing.assert_allclose(fig["data"][0]["y"], 1e3 * err.values[:, err.labels.index("marker_error_RMS")],
                               atol=1e-4)
    mot = read_mot(out / "subject01_walk1_ik.mot")
    assert {f"angle-{c}" for c in mot.labels} <= {f["id"] for f in d["figures"]}
    scaled = load_osim(out / "subject01_simbody.osim")
    assert d["anim"]["markers"] == [m.name for m in scaled.markers] and d["anim"]["imus"] == []
    assert len(d["anim"]["t"]) == len(range(0, mot.time_s.size, 2))   # 60 Hz shown at <= 50 Hz: every 2nd frame
    for k in ("Marker IK error", "Gap filling", "Scaling", "subject01_walk1_ik.mot", "measurement"):
        assert k in html, k
    assert 'id="calibration"' not in html and 'id="errors"' not in html


def test_no_report(tmp_path):
    d = tmp_path / "s"
    d.mkdir()
    for f in ("subject01_simbody.osim", "subject01_Setup_IK.xml", "subject01_walk1.trc"):
        shutil.copy(need(GAIT / f), d / f)
    rc, so, se = run("opensim", "pipeline", "--ik", d / "subject01_Setup_IK.xml", "-o", tmp_path / "o", "--fill",
                     "none", "--no-report")
    assert rc == 0, se
    assert not (tmp_path / "o" / "report.html").exists() and "report ->" not in so and "[report]" not in so


def test_plot_exists_and_is_not_blank(chain):
    from matplotlib.image import imread
    img = imread(chain["out"] / "subject01_ik_marker_errors.png")
    assert img.shape[0] > 100 and img.shape[1] > 100
    rgb = img[..., :3]
    colourful = np.abs(rgb - rgb.mean(axis=2, keepdims=True)).max(axis=2) > 0.2   # the plotted lines, not grey
    assert colourful.sum() > 500


def test_rerun_skips_and_changed_setting_redoes(tmp_path):
    d, out = _subject(tmp_path / "s"), tmp_path / "out"
    rc, so, se = _pipeline(d, out)
    assert rc == 0, se
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    rc, so, se = _pipeline(d, out)
    assert rc == 0, se
    for st in STAGES:
        assert f"[{st}] skipped" in so, st
    after = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != "imukin-run.json"}
    assert all(after[k] == before[k] for k in after)
    # a changed fill setting redoes the fills; their output is the same complete trial, so scale and IK skip
    rc, so, se = _pipeline(d, out, "--max-gap-frames", "10")
    assert rc == 0, se
    assert "[fill-static] settings changed, redone" in so and "[fill-trial] settings changed, redone" in so
    assert "[scale] skipped" in so and "[marker-ik] skipped" in so
    # a changed input (the IK setup's time range) redoes the IK only
    ik = d / "subject01_Setup_IK.xml"
    ik.write_text(ik.read_text().replace("<time_range> 0.4 1.6", "<time_range> 0.5 1.5"))
    rc, so, se = _pipeline(d, out, "--max-gap-frames", "10")
    assert rc == 0, se
    assert "[scale] skipped" in so and "[marker-ik] input changed (subject01_Setup_IK.xml), redone" in so
    assert read_mot(out / "subject01_walk1_ik.mot").time_s[0] == pytest.approx(0.5, abs=1e-2)


def test_ik_only_matches_opensims_walk1(tmp_path):
    """Without --scale the IK runs on the IK setup's model: OpenSim's subject01_simbody.osim."""
    d = tmp_path / "s"
    d.mkdir()
    for f in ("subject01_simbody.osim", "subject01_Setup_IK.xml", "subject01_walk1.trc"):
        shutil.copy(need(GAIT / f), d / f)
    rc, so, se = run("opensim", "pipeline", "--ik", d / "subject01_Setup_IK.xml", "-o", tmp_path / "out", "--json")
    assert rc == 0, se
    js = json.loads(so)
    assert js["model"] is None and set(js["gaps"]) == {"trial"}
    ours, oc = _mot(tmp_path / "out" / "subject01_walk1_ik.mot")
    ref, rc_ = _mot(need(GAIT / "subject01_walk1_ik.mot"))
    np.testing.assert_allclose(ours.time_s, ref.time_s, atol=5e-4)
    model = load_osim(d / "subject01_simbody.osim")
    checked = 0
    for c in model.coordinates:
        if c.name not in rc_ or c.opensim_motion_type != "rotational":
            continue
        dd = oc[c.name] - rc_[c.name]   # degrees in both files
        assert np.sqrt(np.mean(dd ** 2)) < SHIPPED_RMS_DEG and np.abs(dd).max() < SHIPPED_MAX_DEG, c.name
        checked += 1
    assert checked >= 15
    for c in ("pelvis_tx", "pelvis_ty", "pelvis_tz"):
        assert np.abs(oc[c] - rc_[c]).max() < 1e-3, c   # [m]


CUT_WALK = {"R.Thigh.Front": (60, 70), "R.Heel": (40, 100)}       # spline (10 frames), rigid (60: foot cluster)
CUT_STATIC = {"L.ASIS": (52, 64)}   # spline (12 frames, 0.87-1.05 s: over the MarkerPlacer's 1.0-1.01 s)


def _cut(src, dst, cuts):
    table = read_trc(src)
    p = table.positions_m.copy()
    for nm, (a, b) in cuts.items():
        p[a:b, table.index(nm)] = np.nan
    write_trc(table.with_positions(p), dst, overwrite=True)
    return table


def test_gaps_are_filled_and_reported_by_method(tmp_path):
    d = _subject(tmp_path / "s")
    true_walk = _cut(GAIT / "subject01_walk1.trc", d / "subject01_walk1.trc", CUT_WALK)
    _cut(GAIT / "subject01_static.trc", d / "subject01_static.trc", CUT_STATIC)
    out = tmp_path / "out"
    rc, so, se = _pipeline(d, out, "--segments", SEGMENTS, "--json")
    assert rc == 0, se
    js = json.loads(so)
    assert js["gaps"]["trial"]["gaps"] == 2 and js["gaps"]["trial"]["by_method"]["spline"] == 1
    assert js["gaps"]["trial"]["by_method"]["rigid"] == 1 and js["gaps"]["trial"]["missing_marker_frames"] == 0
    assert js["gaps"]["static"]["gaps"] == 1 and js["gaps"]["static"]["by_method"]["spline"] == 1
    rep = json.loads((out / "subject01_walk1_gaps.json").read_text())
    got = {(g["marker"], g["n_frames"], g["method"]) for g in rep["gaps"]}
    assert got == {("R.Thigh.Front", 10, "spline"), ("R.Heel", 60, "rigid")}
    assert "trial: subject01_walk1.trc: 2 gap(s); filled spline 1, rigid 1" in se
    # the report lists the gaps by method and each gap (the cuts made above)
    html = (out / "report.html").read_text()
    trial_part = html[html.index("<h3>trial: subject01_walk1.trc</h3>"):]
    assert "<td>spline</td><td>1</td>" in trial_part and "<td>rigid</td><td>1</td>" in trial_part
    a, b = CUT_WALK["R.Heel"]
    assert f"<td>R.Heel</td><td>{a + 1}–{b}</td><td>60</td>" in trial_part   # TRC frame numbers start at 1
    assert "gaps filled: 3 in 2 trial(s)" in se
    # the filled trial the IK read is the withheld truth within the fill's accuracy (docs/markers.md)
    filled = read_trc(out / "subject01_walk1_filled.trc")
    for nm, (a, b) in CUT_WALK.items():
        e = np.linalg.norm(filled.positions_m[a:b, filled.index(nm)] - true_walk.positions_m[a:b, true_walk.index(nm)],
                           axis=1)
        assert np.isfinite(e).all() and np.sqrt(np.mean(e ** 2)) < 0.01, (nm, e)   # RMS < 10 mm (docs/markers.md)
    assert np.isfinite(filled.positions_m).all()
    # and it is what `imukin markers fill` writes with the same settings
    rc, _, se2 = run("markers", "fill", d / "subject01_walk1.trc", "-o", tmp_path / "alone.trc", "--segments", SEGMENTS)
    assert rc == 0, se2
    np.testing.assert_array_equal(read_trc(tmp_path / "alone.trc").positions_m, filled.positions_m)


def _toml(d, body):
    p = d / "run.toml"
    p.write_text(body)
    return p


def test_run_config_markers_only_equals_the_command(chain, tmp_path):
    d = chain["dir"]
    cfg = _toml(tmp_path, f'[markers]\nscale_setup = "{d / "subject01_Setup_Scale.xml"}"\n'
                          f'ik_setup = "{d / "subject01_Setup_IK.xml"}"\nfill = "auto"\nmax_gap_frames = 20\n'
                          '[output]\ndir = "res"\n')
    rc, so, se = run("run", cfg)
    assert rc == 0, se
    for st in STAGES:
        assert f"[{st}] not run before" in so, st
    a, b = read_mot(tmp_path / "res" / "subject01_walk1_ik.mot"), read_mot(chain["out"] / "subject01_walk1_ik.mot")
    np.testing.assert_array_equal(a.values, b.values)
    rec = json.loads((tmp_path / "res" / "imukin-run.json").read_text())
    assert list(rec["stages"]) == list(STAGES)
    rc, so, se = run("run", cfg)
    assert rc == 0 and all(f"[{st}] skipped" in so for st in STAGES), so + se


def test_run_config_without_setups(tmp_path):
    """[markers] model + trial (+ tasks): IK only, OpenSim's IK setup's task set, its time range."""
    shutil.copy(need(GAIT / "subject01_walk1.trc"), tmp_path / "walk.trc")
    cfg = _toml(tmp_path, f'[markers]\nmodel = "{need(GAIT / "subject01_simbody.osim")}"\ntrial = "walk.trc"\n'
                          f'tasks = "{need(GAIT / "subject01_Setup_IK.xml")}"\ntime_s = [0.4, 1.6]\nfill = "none"\n')
    rc, so, se = run("run", cfg)
    assert rc == 0, se
    assert "[marker-ik] not run before" in so and "[fill-trial]" not in so
    ours, oc = _mot(tmp_path / "results" / "walk_ik.mot")
    ref, rc_ = _mot(need(GAIT / "subject01_walk1_ik.mot"))
    assert ours.values.shape == ref.values.shape
    for c in ("hip_flexion_r", "knee_angle_l", "ankle_angle_r"):
        assert np.abs(oc[c] - rc_[c]).max() < SHIPPED_MAX_DEG, c


def test_run_config_with_trial_and_markers_runs_both(tmp_path):
    """[trial] (a simulated IMU trial) and [markers] (OpenSim's walk1 IK) in one TOML: every stage of both."""
    from imukin.simulate import lower_limb_osim
    from imukin.simulate.cli_simulate import run_simulate
    from imukin.simulate.gait import trial as gait_trial
    (tmp_path / "model.osim").write_text(lower_limb_osim(imus=False))
    run_simulate("builtin", gait_trial(1.0, 1.0, 100.0), None, tmp_path / "sim", formats=("sto",))
    cfg = _toml(tmp_path, '[trial]\nmodel = "model.osim"\norientations = "sim/orientations.sto"\n'
                          '[calibration]\nstatic_window_s = [0.0, 0.5]\n'
                          f'[markers]\nik_setup = "{need(GAIT / "subject01_Setup_IK.xml")}"\nfill = "none"\n')
    rc, so, se = run("run", cfg)
    assert rc == 0, se
    got = [ln.split("]")[0][1:] for ln in so.splitlines() if ln.startswith("[")]
    assert got == ["calibration", "ik", "marker-ik", "markers-report", "report"], got   # two reports, two names
    res = tmp_path / "results"
    assert (res / "ik_orientations.mot").is_file() and (res / "subject01_walk1_ik.mot").is_file()
    assert "calibrated model ->" in so and "summary:" in so
    assert "Orientation error of the IK fit" in (res / "report.html").read_text()
    assert "Marker IK error" in (res / "markers_report.html").read_text()


# ------------------------------------------------------------------------------------------------ bad input
def _one_line_error(rc, so, se, *words):
    assert rc == 2, (rc, so, se)
    errs = [ln for ln in se.splitlines() if ln.startswith("imukin: error:")]
    assert len(errs) == 1 and "Traceback" not in se, se
    for w in words:
        assert w in errs[0], (w, errs[0])


def test_missing_setup_file_is_one_line(tmp_path):
    out = tmp_path / "out"
    rc, so, se = run("opensim", "pipeline", "--scale", tmp_path / "nope.xml",
                     "--ik", need(GAIT / "subject01_Setup_IK.xml"), "-o", out)
    _one_line_error(rc, so, se, "nope.xml", "not found")
    assert not out.exists()


def test_unknown_markers_key_is_one_line(tmp_path):
    cfg = _toml(tmp_path, '[markers]\nik_setup = "x.xml"\nmax_gap_frame = 20\n')
    rc, so, se = run("run", cfg)
    _one_line_error(rc, so, se, "unknown key 'max_gap_frame' in [markers]", "max_gap_frames")
    assert not (tmp_path / "results").exists()


def test_unknown_marker_in_the_ik_setup_is_one_line_and_nothing_is_written(tmp_path):
    d = _subject(tmp_path / "s")
    ik = d / "subject01_Setup_IK.xml"
    text = ik.read_text()
    assert '<IKMarkerTask name="R.ASIS">' in text
    ik.write_text(text.replace('<IKMarkerTask name="R.ASIS">', '<IKMarkerTask name="R.ASISS">', 1))
    out = tmp_path / "out"
    rc, so, se = _pipeline(d, out)
    _one_line_error(rc, so, se, "R.ASISS", "R.ASIS", "subject01_Setup_IK.xml")
    assert not out.exists()
    assert sorted(p.name for p in d.iterdir()) == sorted(FILES)


def test_existing_foreign_output_is_refused(tmp_path):
    d = _subject(tmp_path / "s")
    out = tmp_path / "out"
    out.mkdir()
    (out / "subject01_walk1_ik.mot").write_text("mine\n")
    rc, so, se = _pipeline(d, out)
    _one_line_error(rc, so, se, "subject01_walk1_ik.mot", "--overwrite")
    assert sorted(p.name for p in out.iterdir()) == ["subject01_walk1_ik.mot"]
    assert (out / "subject01_walk1_ik.mot").read_text() == "mine\n"


def test_bad_fill_settings(tmp_path):
    rc, so, se = run("opensim", "pipeline", "--ik", need(GAIT / "subject01_Setup_IK.xml"), "-o", tmp_path / "o",
                     "--fill", "rigid")
    _one_line_error(rc, so, se, "rigid", "segments")
    cfg = _toml(tmp_path, f'[markers]\nik_setup = "{GAIT / "subject01_Setup_IK.xml"}"\nfill = "splin"\n')
    rc, so, se = run("run", cfg)
    _one_line_error(rc, so, se, "fill", "splin")
    cfg = _toml(tmp_path, '[markers]\nstatic = "s.trc"\ntrial = "w.trc"\nmodel = "m.osim"\n')
    shutil.copy(need(GAIT / "subject01_walk1.trc"), tmp_path / "w.trc")
    shutil.copy(need(GAIT / "subject01_walk1.trc"), tmp_path / "s.trc")
    shutil.copy(need(GAIT / "subject01_simbody.osim"), tmp_path / "m.osim")
    rc, so, se = run("run", cfg)
    _one_line_error(rc, so, se, "scale setup")
    assert not (tmp_path / "results").exists()


def test_time_range_outside_the_trial_is_refused_before_any_stage(tmp_path):
    d = _subject(tmp_path / "s")
    ik = d / "subject01_Setup_IK.xml"
    ik.write_text(ik.read_text().replace("<time_range> 0.4 1.6", "<time_range> 5 6"))
    out = tmp_path / "out"
    rc, so, se = _pipeline(d, out)
    _one_line_error(rc, so, se, "5-6 s", "outside", "subject01_walk1.trc")
    assert not out.exists()


def test_two_stages_writing_one_file_are_refused(tmp_path):
    """The static trial given as the walking trial too: both fills would write subject01_walk1_filled.trc."""
    d = _subject(tmp_path / "s")
    cfg = _toml(tmp_path, f'[markers]\nscale_setup = "{d / "subject01_Setup_Scale.xml"}"\n'
                          f'ik_setup = "{d / "subject01_Setup_IK.xml"}"\nstatic = "{d / "subject01_walk1.trc"}"\n')
    rc, so, se = run("run", cfg)
    _one_line_error(rc, so, se, "fill-static", "fill-trial", "subject01_walk1_filled.trc")
    assert not (tmp_path / "results").exists()
