"""imukin batch: a small synthetic study (2 subjects x 2 short trials, raw Xsens exports) on a local Dask
cluster: the angles against the simulator's truth, reruns (skip / redo), a failing trial, a killed worker,
Ctrl-C of the CLI, and bad studies (all problems listed, nothing run)."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from imukin.apps.batch import STUDY_RECORD, TRIAL_RECORD, load_study, run_batch, task_of
from imukin.apps.batch_synth import write_synthetic_study
from imukin.cli.main import is_progress_line
from imukin.errors import ConfigError, ImukinError
from imukin.io import read_mot
from tests.conftest import missing, require

ROOT = Path(__file__).resolve().parents[2]
JOINTS = ("hip_flexion_r", "knee_angle_r", "ankle_angle_r", "hip_flexion_l", "knee_angle_l", "ankle_angle_l")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    # refine_heading off: the heading refinement is the slow part of a calibration and not batch's business
    return write_synthetic_study(tmp_path_factory.mktemp("study") / "s", n_subjects=2, n_trials=2, walk_s=3.0,
                                 refine_heading=False)


@pytest.fixture(scope="module")
def first_run(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "o"
    return out, run_batch(study, out, workers=2)


def _table(out: Path) -> dict[tuple[str, str], dict]:
    with open(out / "study.csv") as fh:
        return {(r["subject"], r["trial"]): r for r in csv.DictReader(fh)}


def _no_temporaries(out: Path):
    left = [p for p in out.rglob(".*") if p.is_file()]
    assert not left, left


def test_every_trial_runs_and_matches_the_truth(study, first_run):
    out, res = first_run
    assert [r["status"] for r in res.rows] == ["done"] * 6, res.lines
    tab = _table(out)
    assert len(tab) == 6
    for sub in ("sub-01", "sub-02"):
        for trial in ("walk_run-01", "walk_run-02"):
            truth = read_mot(study / sub / "truth" / f"{trial}.mot")
            est = read_mot(out / sub / trial / f"ik_{trial}.mot")
            row = tab[(sub, trial)]
            assert int(row["frames"]) == len(truth.time_s)
            assert float(row["duration_s"]) == pytest.approx(truth.time_s[-1] - truth.time_s[0], abs=1e-6)
            # the IK residual of the table is the errors file's mean per-frame RMS over the sensors
            err = read_mot(out / sub / trial / f"ik_{trial}_orientationErrors.sto")
            e = np.degrees(err.values) if not err.in_degrees else err.values
            assert float(row["mean_ik_residual_deg"]) == pytest.approx(np.mean(np.sqrt(np.mean(e**2, axis=1))),
                                                                       rel=2e-3)
            walk = truth.time_s >= 1.5   # after the standing start (VQF settles)
            for j in JOINTS:
                rmse = np.sqrt(np.mean((est.column(j)[walk] - truth.column(j)[walk]) ** 2))
                assert rmse < 6.0, (sub, trial, j, rmse)   # docs/batch.md: the pipeline's usual few degrees
    rec = json.loads((out / "sub-01" / "walk_run-01" / TRIAL_RECORD).read_text())
    assert rec["status"] == "done" and set(rec["outputs"]) >= {"ik_walk_run-01.mot"}
    assert all(len(v) == 64 for v in rec["inputs"].values())
    _no_temporaries(out)


def test_batch_equals_imukin_run_on_the_same_recording(study, first_run, tmp_path):
    """The calibration job gives the calibration `imukin run` gives on the calibration recording (its raw
    Xsens folder read through its mapping and fused), and an IK job the angles of `imukin ik` on it."""
    from imukin.config import run_config
    from imukin.model.writer import read_calibration_record
    from imukin.workflow import native_ik
    out, _ = first_run
    static = study / "sub-01" / "motion" / "sub-01_task-static"
    cal = study.joinpath("study.toml").read_text().split("[calibration]")[1].split("[fusion]")[0]
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[trial]\nmodel = "{study}/sub-01/sub-01_model.osim"\norientations = "{static}"\n'
                   f'mapping = "{next(static.glob("*mappings.xml"))}"\n\n[calibration]{cal}[fusion]\nmethod = "vqf"\n\n'
                   f'[output]\ndir = "{tmp_path / "run"}"\n')
    run_config(cfg)
    ours = read_calibration_record(out / "sub-01" / "calibration" / "sub-01_model_calibrated.osim")
    theirs = read_calibration_record(tmp_path / "run" / "sub-01_model_calibrated.osim")
    np.testing.assert_allclose(ours["R_world_to_ground"], theirs["R_world_to_ground"], atol=1e-12)
    assert ours["heading_rad"] == pytest.approx(theirs["heading_rad"], abs=1e-12)
    trial = out / "sub-01" / "walk_run-01"
    native_ik(tmp_path / "run" / "sub-01_model_calibrated.osim", trial / "walk_run-01_orientations.sto",
              tmp_path / "ik.mot")
    a, b = read_mot(trial / "ik_walk_run-01.mot"), read_mot(tmp_path / "ik.mot")
    assert a.labels == b.labels
    np.testing.assert_allclose(a.values, b.values, atol=1e-6)


def test_cohort_is_mean_and_sd_across_subjects(first_run):
    out, _ = first_run
    assert task_of("walk_run-01") == "walk" and task_of("walk02") == "walk" and task_of("static") == "static"
    with open(out / "cohort_walk.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 101
    # independent recomputation from the .mot files: per subject the mean of its trials on 0-100 %
    u = np.linspace(0, 1, 101)
    subj = []
    for sub in ("sub-01", "sub-02"):
        curves = []
        for t in ("walk_run-01", "walk_run-02"):
            m = read_mot(out / sub / t / f"ik_{t}.mot")
            s = (m.time_s - m.time_s[0]) / (m.time_s[-1] - m.time_s[0])
            curves.append(np.interp(u, s, m.column("knee_angle_r")))
        subj.append(np.mean(curves, axis=0))
    got_mean = np.array([float(r["knee_angle_r_mean"]) for r in rows])
    got_sd = np.array([float(r["knee_angle_r_sd"]) for r in rows])
    np.testing.assert_allclose(got_mean, np.mean(subj, axis=0), atol=1e-4)
    np.testing.assert_allclose(got_sd, np.std(subj, axis=0, ddof=1), atol=1e-4)
    assert not (out / "cohort_walk.png").exists()   # with the cohort report: its panels, no PNG


def _cohort_data(page: str) -> dict:
    import re
    m = re.search(r'<script type="application/json" id="cohort-data">(.*?)</script>', page, re.S)
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_cohort_report_holds_the_csv_curves_and_opens_offline(first_run):
    out, res = first_run
    html = out / "cohort_report.html"
    assert html in res.outputs
    page = html.read_text()
    assert "<script src=" not in page and "<link" not in page   # self-contained: plotly.js inlined
    assert "Plotly" in page and len(page) > 1_000_000
    figs = _cohort_data(page)["figures"]
    assert [f["task"] for f in figs] == ["walk"]
    with open(out / "cohort_walk.csv") as fh:
        rows = list(csv.DictReader(fh))
    traces = {t["name"]: t for t in figs[0]["data"]}
    for c in ("knee_angle_r", "hip_flexion_l"):   # the band is mean -/+ SD of the CSV (its own numbers)
        mean = np.array([float(r[f"{c}_mean"]) for r in rows])
        sd = np.array([float(r[f"{c}_sd"]) for r in rows])
        np.testing.assert_allclose(traces[f"{c} mean"]["y"], mean, atol=1e-4)
        np.testing.assert_allclose(traces[f"{c} +SD"]["y"], mean + sd, atol=2e-4)
        np.testing.assert_allclose(traces[f"{c} -SD"]["y"], mean - sd, atol=2e-4)
    assert "pelvis_tx mean" not in traces   # translations are not plotted in degrees
    for sub in ("sub-01", "sub-02"):
        assert f"<td>{sub}</td>" in page
        for t in ("walk_run-01", "walk_run-02"):   # each trial's own report (imukin.report), linked, recorded
            rep = out / sub / t / "report.html"
            assert rep.stat().st_size > 1_000_000 and "<script src=" not in rep.read_text()
            assert f'href="{sub}/{t}/report.html"' in page
            assert "report.html" in json.loads((out / sub / t / TRIAL_RECORD).read_text())["outputs"]
    assert not (out / "sub-01" / "calibration" / "report.html").exists()


def test_cohort_report_draws_in_a_browser(first_run, tmp_path):
    """Headless Debian chromium: no console error, no request leaving the file, every panel drawn."""
    sync = require("playwright.sync_api")
    import shutil as _sh
    exe = _sh.which("chromium") or missing("Debian's chromium (apt-get install chromium)")
    out, _ = first_run
    errors, requests = [], []
    with sync.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, timeout=120_000,
                               args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        try:
            page = b.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(300_000)
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))

            def route(r):   # offline: anything but the file itself is refused and recorded
                if r.request.url.startswith(("file:", "data:", "blob:")):
                    r.continue_()
                else:
                    requests.append(r.request.url)
                    r.abort()
            page.route("**/*", route)
            page.goto((out / "cohort_report.html").as_uri(), wait_until="commit")
            page.wait_for_function("document.body && document.body.dataset.ready")
            assert page.evaluate("document.body.dataset.ready") == "1", errors
            n_panels = page.evaluate("document.querySelectorAll('#cohort-walk .cartesianlayer .subplot').length")
            n_lines = page.evaluate("document.querySelectorAll('#cohort-walk .scatterlayer .js-line').length")
            page.screenshot(path=str(tmp_path / "cohort_report.png"), full_page=True)
        finally:
            b.close()
    assert not errors and not requests, (errors, requests)
    figs = _cohort_data((out / "cohort_report.html").read_text())["figures"]
    assert n_panels == len(figs[0]["data"]) // 3 and n_panels >= 10
    assert n_lines == len(figs[0]["data"])   # every trace drew its path
    assert (tmp_path / "cohort_report.png").stat().st_size > 50_000


def test_rerun_skips_unchanged_redoes_changed_and_reports_a_failure(study, first_run, tmp_path):
    out0, _ = first_run
    out = tmp_path / "o"
    shutil.copytree(out0, out)
    s2 = tmp_path / "s"
    shutil.copytree(study, s2)
    again = run_batch(s2, out, workers=2)   # nothing changed: no cluster is even started
    assert {r["status"] for r in again.rows} == {"skipped"}
    assert not any("Dask worker" in s for s in again.lines)
    # a deleted output is redone; a changed [ik] setting redoes every trial but not the calibrations;
    # a broken recording fails alone, with its error in the table
    (out / "sub-02" / "walk_run-02" / "ik_walk_run-02.mot").unlink()
    toml = s2 / "study.toml"
    toml.write_text(toml.read_text() + "\n[ik]\ntime_s = [0.0, 2.5]\n")
    bad = next((s2 / "sub-01" / "motion" / "sub-01_task-walk_run-01").glob("*_00B50001.txt"))
    bad.write_text(bad.read_text()[:300])
    res = run_batch(s2, out, workers=2)
    st = {(r["subject"], r["trial"]): r for r in res.rows}
    assert st[("sub-01", "calibration")]["status"] == "skipped"
    assert st[("sub-02", "calibration")]["status"] == "skipped"
    assert st[("sub-01", "walk_run-01")]["status"] == "failed"
    assert "00B50001" in st[("sub-01", "walk_run-01")]["error"] or "sub-01_task-walk_run-01" in \
        st[("sub-01", "walk_run-01")]["error"]
    for k in (("sub-01", "walk_run-02"), ("sub-02", "walk_run-01"), ("sub-02", "walk_run-02")):
        assert st[k]["status"] == "done", st[k]
        assert st[k]["why"] in ("settings changed, redone", "output missing (ik_walk_run-02.mot), redone")
        assert read_mot(out / k[0] / k[1] / f"ik_{k[1]}.mot").time_s[-1] <= 2.5 + 1e-9
    tab = _table(out)
    assert tab[("sub-01", "walk_run-01")]["status"] == "failed" and tab[("sub-01", "walk_run-01")]["error"]
    assert any(s.startswith("failed: sub-01/walk_run-01: ") for s in res.lines)
    _no_temporaries(out)


def test_cli_exit_status_is_1_when_a_job_failed(study, first_run, tmp_path, capsys):
    """The others run and are written, but a script must see that the study is not complete: exit status 1 and
    a last line saying how many jobs failed (exit 0 when every job is done or skipped)."""
    from imukin.cli.main import main
    out0, _ = first_run
    out = tmp_path / "o"
    shutil.copytree(out0, out)
    s2 = tmp_path / "s"
    shutil.copytree(study, s2)
    assert main(["batch", str(s2), "-o", str(out), "--workers", "1"]) == 0   # all skipped
    bad = next((s2 / "sub-01" / "motion" / "sub-01_task-walk_run-01").glob("*_00B50001.txt"))
    bad.write_text(bad.read_text()[:300])
    capsys.readouterr()
    assert main(["batch", str(s2), "-o", str(out), "--workers", "1"]) == 1
    err = capsys.readouterr().err
    assert "1 of " in err and "job(s) failed" in err and "exit status 1" in err, err


def test_a_killed_worker_loses_nothing(study, tmp_path):
    import psutil
    out = tmp_path / "o"
    killed = []

    def progress(event, key, done, total):
        # once a trial is under way, SIGKILL a worker process (children of this process: the local cluster)
        if event != "trials" and key.endswith("walk_run-01") and not killed:
            kids = [p for p in psutil.Process().children(recursive=True) if "python" in p.name().lower()]
            workers = [p for p in kids if any("distributed" in c or "multiprocessing" in c for c in p.cmdline())]
            if workers:
                workers[-1].send_signal(signal.SIGKILL)
                killed.append(workers[-1].pid)
    res = run_batch(study, out, workers=2, progress=progress, report=False)
    assert killed, "no worker was killed: the test did not test anything"
    # a job the killed worker had finished and recorded, but not yet returned, is retried by Dask and found
    # complete: skipped, not lost
    st = [r["status"] for r in res.rows]
    assert set(st) <= {"done", "skipped"} and len(st) == 6 and st.count("skipped") <= 1, res.lines
    assert not list(out.rglob("*.html"))   # report=False: no trial report, no cohort report
    png = (out / "cohort_walk.png").read_bytes()  # ... but the cohort's picture
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    for r in res.rows:
        rec = json.loads((out / r["subject"] / r["trial"] / TRIAL_RECORD).read_text())
        assert rec["status"] == "done"
        for name in rec["outputs"]:
            assert (out / r["subject"] / r["trial"] / name).stat().st_size > 0
    _no_temporaries(out)


def test_ctrl_c_of_the_cli_then_resume(tmp_path):
    import psutil
    # its own study, with enough jobs left after the first finished trial that the Ctrl-C lands while the
    # batch runs even on a loaded machine (6 jobs of 0.2 s could all end between the check and the signal)
    study = write_synthetic_study(tmp_path / "s", n_subjects=2, n_trials=4, walk_s=3.0, refine_heading=False)
    out = tmp_path / "o"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    # its own session and process group, Ctrl-C sent to the whole group: as a terminal does, so the local
    # cluster's worker processes get the SIGINT too (they must ignore it, the CLI process shuts them down)
    proc = subprocess.Popen([sys.executable, "-m", "imukin.cli.main", "batch", str(study), "-o", str(out),
                             "--workers", "2"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 300:   # wait for a finished trial, then Ctrl-C
        recs = [json.loads(p.read_text()) for p in out.glob(f"*/walk*/{TRIAL_RECORD}")] if out.exists() else []
        st = [r.get("status") for r in recs]
        if "done" in st or proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the batch ended before the Ctrl-C: the test did not test anything"
    workers = [p for p in psutil.Process(proc.pid).children(recursive=True)]
    assert len(workers) >= 2, workers
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGINT, err
    assert "interrupted (SIGINT)" in err and "rerun `imukin batch" in err
    assert re.search(r"\d+ of 10 job\(s\) of this run had finished and are recorded", err), err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    gone, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive, f"worker processes left running: {alive}"
    # a job stopped mid-way may leave an atomic write's hidden temporary, never a partial output: the rerun
    # removes the temporaries, redoes the unfinished jobs and skips (digests checked) the finished ones
    done_before = {p.parent.name + "/" + p.parent.parent.name for p in out.glob(f"*/*/{TRIAL_RECORD}")
                   if json.loads(p.read_text())["status"] == "done"}
    unfinished = {p.parent.name + "/" + p.parent.parent.name for p in out.glob(f"*/*/{TRIAL_RECORD}")
                  if json.loads(p.read_text())["status"] != "done"}
    assert done_before
    res = run_batch(study, out, workers=2)
    assert all(r["status"] in ("done", "skipped") for r in res.rows), res.lines
    skipped = {r["trial"] + "/" + r["subject"] for r in res.rows if r["status"] == "skipped"}
    assert done_before <= skipped
    redone = {r["trial"] + "/" + r["subject"]: r["why"] for r in res.rows if r["status"] == "done"}
    assert unfinished <= set(redone) and all("before, redone" in redone[k] for k in unfinished), redone
    _no_temporaries(out)


def test_bad_study_lists_every_problem_before_running(study, tmp_path):
    toml = tmp_path / "bad.toml"
    toml.write_text(f"""
[study]
model = "{study}/sub-01/sub-01_model.osim"
calibration = "static"
colour = "red"

[fusion]
method = "vqf"
cutoff_hz = -5

[subjects.S1]
trials = {{ static = "{study}/sub-01/motion/sub-01_task-static", walk = "nowhere/walk.sto" }}

[subjects.S2]
model = "missing.osim"
calibration = "stand"
trials = {{ walk = "{study}/sub-02/motion/sub-02_task-walk_run-01" }}
""")
    out = tmp_path / "o"
    with pytest.raises(ConfigError) as ei:
        run_batch(toml, out)
    msg = str(ei.value)
    assert "5 problem(s)" in msg, msg
    for what in ("unknown key 'colour'", "cutoff_hz = -5", "nowhere/walk.sto", "missing.osim", "'stand'"):
        assert what in msg, (what, msg)
    assert not out.exists()


def test_bad_ik_method_is_a_problem_before_running(study, tmp_path):
    """[ik] method misspelt: listed before anything runs (it used to start the cluster, calibrate every subject
    and fail every IK job)."""
    toml = tmp_path / "ik.toml"
    toml.write_text(f"""
[study]
model = "{study}/sub-01/sub-01_model.osim"
calibration = "static"

[ik]
method = "exakt"

[subjects.S1]
trials = {{ static = "{study}/sub-01/motion/sub-01_task-static", walk = "{study}/sub-01/motion/sub-01_task-static" }}
""")
    out = tmp_path / "o"
    with pytest.raises(ConfigError, match=r"\[ik\] method = 'exakt'.*did you mean 'exact'"):
        run_batch(toml, out)
    assert not out.exists()


def test_tree_discovery_names_stray_files(study, tmp_path):
    s2 = tmp_path / "s"
    shutil.copytree(study, s2)
    (s2 / "sub-01" / "motion" / "walking.sto").write_text("x")
    shutil.rmtree(s2 / "sub-02" / "motion")
    (s2 / "sub-02" / "motion").mkdir()
    with pytest.raises(ConfigError) as ei:
        load_study(s2)
    assert "walking.sto: not named sub-01" in str(ei.value)
    assert "sub-02: no recordings found" in str(ei.value)


def test_tree_recordings_beside_motion_are_problems(study, tmp_path):
    """A recording at a subject's (or session's) own level, beside motion/ where none is read, was silently
    dropped (exit 0, no trial); the same file inside motion/ was an error. Now each is listed, naming where it
    goes; sidecars, the model and folders without recordings (truth/) are passed over."""
    s2 = tmp_path / "s"
    shutil.copytree(study, s2)
    sub = s2 / "sub-01"
    run1 = sub / "motion" / "sub-01_task-walk_run-01"
    shutil.copytree(run1, sub / "sub-01_task-walk_run-03")                    # an export folder
    shutil.copy(next(run1.glob("*_00B50001.txt")), sub / "sub-01_task-walk_run-04_tracksys-imu.txt")
    (sub / "notes.txt").write_text("stray")
    shutil.copytree(run1, sub / "extra")                                      # a folder of recordings
    (sub / "sub-01_scans.tsv").write_text("x")                               # a sidecar: fine
    (sub / "anat").mkdir()                                                    # another BIDS datatype: fine
    # sessions: a recording beside a session's motion/, and a motion/ beside the session folders
    ses = s2 / "sub-02" / "ses-pre"
    shutil.move(s2 / "sub-02" / "motion", ses / "motion")
    (s2 / "sub-02" / "motion").mkdir()
    (s2 / "sub-02" / "motion" / "sub-02_task-walk_run-09.sto").write_text("x")
    (ses / "sub-02_ses-pre_task-walk_run-05.sto").write_text("x")
    with pytest.raises(ConfigError) as ei:
        load_study(s2)
    msg = str(ei.value)
    assert "6 problem(s)" in msg, msg
    for what in (f"{sub}/sub-01_task-walk_run-03: a recording beside motion/ is not read; recordings go in {sub}/motion/",
                 f"{sub}/sub-01_task-walk_run-04_tracksys-imu.txt: a recording beside motion/",
                 f"{sub}/notes.txt: a file beside motion/", f"{sub}/extra: a folder of recordings beside motion/",
                 f"{ses}/sub-02_ses-pre_task-walk_run-05.sto: a recording beside motion/ is not read; recordings "
                 f"go in {ses}/motion/",
                 f"{s2}/sub-02/motion: a folder of recordings beside the session folders"):
        assert what in msg, (what, msg)
    assert "truth" not in msg and "scans" not in msg and "anat" not in msg
    # the layout itself (sessions) is fine once the strays are gone
    for p in (sub / "sub-01_task-walk_run-03", sub / "extra", s2 / "sub-02" / "motion"):
        shutil.rmtree(p)
    for p in (sub / "sub-01_task-walk_run-04_tracksys-imu.txt", sub / "notes.txt",
              ses / "sub-02_ses-pre_task-walk_run-05.sto"):
        p.unlink()
    st = load_study(s2)
    assert {s.name: sorted(s.trials) for s in st.subjects} == {"sub-01": ["walk_run-01", "walk_run-02"],
                                                               "sub-02": ["walk_run-01", "walk_run-02"]}


def test_bad_calibration_value_is_a_problem_before_running(study, tmp_path, capsys):
    """[calibration] base_heading = "w": `imukin batch` started the cluster and failed every job; `imukin run`
    failed in the calibration stage without a line, after the read stage had written its outputs and its record.
    Both now name FILE:LINE before anything runs and write nothing."""
    from imukin.cli.main import main
    s2 = tmp_path / "s"
    shutil.copytree(study, s2)
    toml = s2 / "study.toml"
    text = re.sub(r'base_heading = "[^"]*"', 'base_heading = "w"', toml.read_text())
    toml.write_text(text)
    line = next(i for i, s in enumerate(text.splitlines(), 1) if s.startswith("base_heading"))
    out = tmp_path / "o"
    assert main(["batch", str(s2), "-o", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{toml}:{line}: [calibration] base_heading = 'w' is not one of 'x', '-x', 'y', '-y', 'z', '-z'" in err, err
    assert "Traceback" not in err and not out.exists()
    # imukin run on the calibration recording with the same [calibration]
    static = s2 / "sub-01" / "motion" / "sub-01_task-static"
    cfg = tmp_path / "run.toml"
    cal = text.split("[calibration]")[1].split("[fusion]")[0]
    cfg.write_text(f'[trial]\nmodel = "{s2}/sub-01/sub-01_model.osim"\norientations = "{static}"\n'
                   f'mapping = "{next(static.glob("*mappings.xml"))}"\n\n[calibration]{cal}[fusion]\nmethod = "vqf"\n\n'
                   f'[output]\ndir = "{tmp_path / "run"}"\n')
    line = next(i for i, s in enumerate(cfg.read_text().splitlines(), 1) if s.startswith("base_heading"))
    assert main(["run", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert f"{cfg}:{line}: [calibration] base_heading = 'w' is not one of" in err, err
    assert not (tmp_path / "run").exists()
    # the values the calibration itself accepts pass the check (any case, as it reads them), the others do not
    from imukin.calibration import CalibrationSettings
    from imukin.config import BASE_HEADINGS, HEADING_METHODS, check_config
    base = {"trial": {"model": "m.osim", "orientations": "o.sto"}}
    for v in (*BASE_HEADINGS, "Z", "-X"):
        CalibrationSettings(base_heading_axis=v)
        check_config({**base, "calibration": {"base_heading": v}}, cfg)
    for h in HEADING_METHODS:
        CalibrationSettings(heading=h)
        check_config({**base, "calibration": {"heading": h}}, cfg)
    for key, v in (("base_heading", "w"), ("base_heading", "+z"), ("heading", "Horizontal")):
        with pytest.raises(ImukinError):
            CalibrationSettings(**{"base_heading_axis" if key == "base_heading" else key: v})
        with pytest.raises(ConfigError, match=rf"\[calibration\] {key} = '{re.escape(v)}' is not one of"):
            check_config({**base, "calibration": {key: v}}, cfg)


def test_rerun_without_then_with_report_rebuilds_the_trial_report(tmp_path):
    """A run with reports, a settings change run with --no-report, then a run with reports: the last said
    "0 run, 2 skipped" and kept the first run's report.html (500 frames) beside the current .mot (251): the
    --no-report job had recorded every file of its folder as its outputs. A job now records only what it wrote
    and removes its stale outputs; files it does not know are left and not recorded."""
    s = write_synthetic_study(tmp_path / "R", n_subjects=1, n_trials=1, walk_s=3.0, refine_heading=False)
    out = tmp_path / "Rout"
    trial = out / "sub-01" / "walk_run-01"
    run_batch(s, out, workers=1)
    assert (trial / "report.html").is_file()
    (s / "study.toml").write_text((s / "study.toml").read_text() + "\n[ik]\ntime_s = [0.5, 3.0]\n")
    (trial / "notes.md").write_text("mine")
    res = run_batch(s, out, workers=1, report=False)
    assert [r["status"] for r in res.rows] == ["skipped", "done"], res.lines
    assert not (trial / "report.html").exists()   # the earlier run's: removed, not adopted
    rec = json.loads((trial / TRIAL_RECORD).read_text())
    assert set(rec["outputs"]) == {"ik_walk_run-01.mot", "ik_walk_run-01_orientationErrors.sto",
                                   "walk_run-01_orientations.sto"}, rec["outputs"]
    assert (trial / "notes.md").read_text() == "mine"
    res = run_batch(s, out, workers=1)
    assert [r["status"] for r in res.rows] == ["skipped", "done"], res.lines
    assert res.rows[1]["why"] == "report.html asked for, redone"
    mot = read_mot(trial / "ik_walk_run-01.mot")
    assert mot.time_s[0] == pytest.approx(0.5) and mot.time_s.size == 251
    page = (trial / "report.html").read_text()
    assert re.search(r" frames of (\d+)\.</p>", page).group(1) == str(mot.time_s.size)   # the 3-D view's frames
    assert '"time_s": [0.5, 3.0]' in page.replace("&quot;", '"')   # the [ik] setting the report shows
    assert "report.html" in json.loads((trial / TRIAL_RECORD).read_text())["outputs"]


def test_study_outputs_of_the_other_report_mode_are_removed(first_run, study, tmp_path):
    """--no-report after a run with the report left the earlier cohort_report.html standing as if current; a run
    with the report after a --no-report one left cohort_<task>.png. Both are removed, and the summary says so
    (every job skipped here: no cluster)."""
    out0, _ = first_run
    out = tmp_path / "o"
    shutil.copytree(out0, out)
    assert (out / "cohort_report.html").is_file() and not (out / "cohort_walk.png").exists()
    res = run_batch(study, out, report=False)
    assert {r["status"] for r in res.rows} == {"skipped"}
    assert not (out / "cohort_report.html").exists() and (out / "cohort_walk.png").is_file()
    assert any(s.startswith("removed cohort_report.html: batch's own cohort outputs of an earlier run")
               for s in res.lines), res.lines
    res = run_batch(study, out)
    assert {r["status"] for r in res.rows} == {"skipped"}
    assert (out / "cohort_report.html").is_file() and not (out / "cohort_walk.png").exists()
    assert any(s.startswith("removed cohort_walk.png: ") for s in res.lines), res.lines
    assert (out / "cohort_walk.csv").is_file()   # written by both
    # a PNG saved from the cohort report's toolbar has the same name, but it is the user's: kept
    (out / "cohort_walk.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    res = run_batch(study, out)
    assert (out / "cohort_walk.png").read_bytes() == b"\x89PNG\r\n\x1a\n" + bytes(64)
    assert not any(s.startswith("removed ") for s in res.lines), res.lines


def test_unreachable_scheduler_starts_nothing(study, tmp_path):
    out = tmp_path / "o"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", "batch", str(study), "-o", str(out),
                        "--scheduler", "tcp://127.0.0.1:9"], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [s for s in p.stderr.splitlines() if not is_progress_line(s)]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("imukin: error: cannot reach the Dask scheduler at tcp://127.0.0.1:9"), p.stderr
    assert not out.exists()
    assert time.monotonic() - t0 < 60


def test_foreign_output_folder_is_refused(study, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match=STUDY_RECORD):
        run_batch(study, out)
    assert (out / "notes.txt").read_text() == "mine"


def test_progress_lines_when_stderr_is_not_a_terminal():
    import io
    from imukin.cli.batch import _BatchProgress
    buf = io.StringIO()
    with _BatchProgress(stream=buf, every_s=0.0) as prog:
        prog.t0 -= 2.0   # past the first second, in which nothing is printed
        prog("dashboard", "http://127.0.0.1:41234/status", 0, 0)
        prog("trials", "", 0, 3)
        prog("frames", "S1/walk", 100, 500)
        prog("trials", "S1/walk", 1, 3)
        prog("frames", "S1/walk", 500, 500)   # a late event of a finished job
        prog("trials", "S1/run", 3, 3)
    lines = buf.getvalue().splitlines()
    assert lines[0] == "imukin batch: Dask dashboard at http://127.0.0.1:41234/status"   # --dashboard only
    assert all(is_progress_line(s) for s in lines[1:]), lines
    assert lines[2].startswith("imukin batch: 0/3 jobs, running S1/walk 100/500 frames, ")
    assert "running" not in lines[-1] and lines[-1].startswith("imukin batch: 3/3 jobs, ")


def test_ctrl_c_while_the_cluster_closes_waits_for_it(study, tmp_path, monkeypatch):
    """After the last job the cluster closes in a thread while the tables and cohort are written. A Ctrl-C then
    (here: while waiting for the close) must still let the close finish before it propagates: left half-closed,
    distributed's exit hook closed it again and printed a traceback (Python 3.11's Thread.join, interrupted,
    also took the closing thread for stopped)."""
    import threading

    import imukin.apps.batch as B
    real, seen = B._close, {}

    def slow_close(client, cluster, closed=None):
        seen["cluster"] = cluster
        threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()   # the Ctrl-C, mid-close
        time.sleep(2.0)
        real(client, cluster, closed)

    monkeypatch.setattr(B, "_close", slow_close)
    with pytest.raises(KeyboardInterrupt):
        run_batch(study, tmp_path / "o", workers=1)
    assert seen["cluster"].status.name == "closed"   # closed before the interrupt reached the caller
    assert (tmp_path / "o" / "cohort_report.html").is_file()   # the tail was written (before the Ctrl-C)
