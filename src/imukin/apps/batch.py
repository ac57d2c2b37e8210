"""``imukin batch STUDY -o OUT``: every trial of a study through the pipeline, on Dask.

A study is a TOML file naming subjects, their trials, the model and the calibration trial, with the
pipeline settings of ``imukin run`` ([calibration], [fusion], [ik]; checked by
:func:`imukin.config.check_config`), or a BIDS-motion-like folder tree found by :func:`discover_tree`
(``docs/batch.md`` describes both). Per subject one calibration job (read, fuse if asked, static-pose
calibration) and per trial one IK job (read, fuse if asked, IK on the subject's calibrated model) run on a
``dask.distributed`` cluster: a :class:`~distributed.LocalCluster` of single-threaded worker processes by
default, or a lab's scheduler.

Resumable: every job writes its outputs atomically into its own folder and then its record
(``imukin-batch-trial.json``: SHA-256 of its inputs, of its settings and of its outputs). A rerun skips
the jobs whose record is complete and current and redoes the others (interrupted, input or setting
changed, output missing or edited); a trial whose calibration was redone is redone only if the calibrated
model changed. A failing job is recorded with its error and the others go on.

Outputs of :func:`run_batch`: ``OUT/<subject>/calibration/`` (calibrated model), ``OUT/<subject>/<trial>/``
(``ik_<trial>.mot``, its ``_orientationErrors.sto``, the fused orientations when fused, the trial's
``report.html``), ``OUT/study.csv``
and ``OUT/study.md`` (per subject and trial: status, frames, duration, mean IK residual, warnings, error),
``OUT/cohort_<task>.csv`` (and ``.png`` without the report) (mean ± SD across subjects per coordinate, on 0-100 % of the trial),
``OUT/cohort_report.html`` (those curves and the study table, self-contained HTML), ``OUT/imukin-batch.json``
(the study's record).
"""

from __future__ import annotations

import csv
import io as _stdio
import json
import os
import re
import threading
import time
import tomllib
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from imukin.apps.runrecord import file_digest, settings_digest
from imukin.config import calibration_kwargs, check_config
from imukin.errors import ConfigError, ImukinError
from imukin.io.files import add_interruption_hint, atomic_write, atomic_write_text

__all__ = ["Job", "Study", "BatchResult", "load_study", "discover_tree", "plan_jobs", "run_batch", "run_job",
           "why_redo", "cohort_curves", "write_cohort", "STUDY_RECORD", "TRIAL_RECORD", "WORKER_ENV", "task_of"]

STUDY_RECORD = "imukin-batch.json"
TRIAL_RECORD = "imukin-batch-trial.json"
REPORT = "report.html"     # each trial's (imukin.report)
_RECORD_VERSION = 1
_EVENTS = "imukin-batch-progress"
#: Environment of every local worker process: one thread each (Dask runs one job per process; numba,
#: BLAS and OpenMP threads would only fight over the cores).
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "MKL_NUM_THREADS": "1"}
_STUDY_KEYS = {"model": str, "calibration": str, "rate_hz": (int, float), "root": str, "name": str}
_SUBJECT_KEYS = {"model": str, "calibration": str, "trials": dict}
_SETTINGS = ("calibration", "fusion", "ik")
_DATA_SUFFIXES = (".sto", ".csv", ".txt")
_CAL_DEFAULTS = ("static", "calibration")


@dataclass
class Subject:
    """One subject: its model, its calibration recording and its trials {name: file or folder}."""

    name: str
    model: Path
    calibration: Path
    trials: dict[str, Path]
    calibration_name: str = "calibration"


@dataclass
class Study:
    """A checked study: where it came from, its subjects and the ``imukin run`` settings of every trial."""

    source: Path
    subjects: list[Subject]
    settings: dict            # {"calibration": {...}, "fusion": {...} or None, "ik": {...}}
    rate_hz: float | None = None
    name: str = "study"

    @property
    def n_jobs(self) -> int:
        return sum(1 + len(s.trials) for s in self.subjects)


@dataclass
class Job:
    """One unit of work on a worker: a subject's calibration or one trial's IK (paths as strings: picklable)."""

    kind: str                 # "calibration" or "trial"
    subject: str
    name: str
    data: str                 # the recording: a file or a folder
    model: str                # uncalibrated model (calibration) or None -> the calibration's output (trial)
    odir: str
    settings: dict
    rate_hz: float | None = None
    report: bool = False      # a trial's report.html (imukin.report)

    @property
    def key(self) -> str:
        return f"{self.subject}/{self.name}"


@dataclass
class BatchResult:
    """What :func:`run_batch` did: one row per job, the files written and the summary lines."""

    rows: list[dict]
    outputs: list[Path] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["status"] == "failed"]


# ---------------------------------------------------------------------------------------------- the study

def _read_toml(path: Path) -> tuple[dict, str]:
    """(the parsed TOML, its text: line numbers for the errors)."""
    try:
        text = path.read_text(encoding="utf-8").removeprefix("\ufeff")
        return tomllib.loads(text), text
    except OSError as exc:
        raise ConfigError(f"cannot be read ({exc.strerror})", path=path) from None
    except UnicodeDecodeError:
        raise ConfigError("not UTF-8 text", path=path, hint="save the study file as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"at line (\d+)", str(exc))
        raise ConfigError(f"not valid TOML ({exc})", path=path, line=int(m.group(1)) if m else None) from None


def _check_keys(body, allowed: dict, where: str, problems: list[str]) -> dict:
    if not isinstance(body, dict):
        problems.append(f"{where} must be a table")
        return {}
    for k, v in body.items():
        if k not in allowed:
            problems.append(f"unknown key '{k}' in {where} (keys: {', '.join(allowed)})")
        elif not isinstance(v, allowed[k]) or isinstance(v, bool):
            problems.append(f"{where} {k} = {v!r} has the wrong type")
    return {k: v for k, v in body.items() if k in allowed and isinstance(v, allowed[k]) and not isinstance(v, bool)}


def load_study(path) -> Study:
    """A study from a TOML file or a folder (a BIDS-motion-like tree, settings from ``study.toml`` in it).

    Every problem (unknown key, missing model or recording, a calibration trial that names nothing, a
    subject without trials, a bad setting) is collected first and raised as one :class:`ConfigError`
    listing them all, before anything runs."""
    path = Path(path)
    if path.is_dir():
        toml = path / "study.toml"
        cfg, text = _read_toml(toml) if toml.is_file() else ({}, None)
        base, root = path, path
        where = toml if toml.is_file() else path
    elif path.is_file():
        (cfg, text), base, where = _read_toml(path), path.parent, path
        root = None
    else:
        raise ConfigError("study file or folder not found", path=path)
    problems: list[str] = []
    for sec in cfg:
        if sec not in ("study", "subjects", *_SETTINGS):
            problems.append(f"unknown section [{sec}] (sections: study, subjects, {', '.join(_SETTINGS)})")
    st = _check_keys(cfg.get("study", {}), _STUDY_KEYS, "[study]", problems)
    rel = lambda p: Path(p) if Path(p).is_absolute() else base / p  # noqa: E731
    if "root" in st:
        root = rel(st["root"])
    settings = {sec: cfg[sec] for sec in _SETTINGS if sec in cfg}
    rate = st.get("rate_hz")
    # the pipeline settings: exactly imukin run's schema and checks (a stand-in [trial] names the study)
    try:
        check_config({"trial": {"model": str(where), "orientations": str(where), **({"rate_hz": rate} if rate else {})},
                      **{k: dict(v) if isinstance(v, dict) else v for k, v in settings.items()}}, where, text)
    except ConfigError as exc:   # FILE:LINE of the setting when known
        problems.append((f"{where}:{exc.line}: " if exc.line else "") + exc.message + (f" ({exc.hint})" if exc.hint else ""))
    default_model = rel(st["model"]) if "model" in st else None
    default_cal = st.get("calibration")
    subjects: list[Subject] = []
    if "subjects" in cfg:
        subs = cfg["subjects"]
        if not isinstance(subs, dict) or not subs:
            problems.append("[subjects] names no subject")
            subs = {}
        for name, body in subs.items():
            sb = _check_keys(body, _SUBJECT_KEYS, f"[subjects.{name}]", problems)
            trials = {}
            for t, p in sb.get("trials", {}).items():
                if not isinstance(p, str):
                    problems.append(f"[subjects.{name}] trials.{t} = {p!r} must be a path")
                else:
                    trials[t] = rel(p)
            subjects.append(_subject(name, rel(sb["model"]) if "model" in sb else default_model,
                                     sb.get("calibration", default_cal), trials, rel, problems))
    else:
        root = root or base
        if not root.is_dir():
            problems.append(f"{root}: study folder not found")
        else:
            found = discover_tree(root, problems)
            if not found:
                problems.append(f"{root}: no subject folder (sub-<label>/) found and no [subjects] in the study file")
            for name, (model, trials) in found.items():
                subjects.append(_subject(name, model or default_model or _single_model(root, problems), default_cal,
                                         trials, rel, problems))
    if problems:
        raise ConfigError(f"the study has {len(problems)} problem(s), nothing was run:\n  - " + "\n  - ".join(problems),
                          path=where)
    return Study(path, subjects, {k: settings.get(k) for k in _SETTINGS}, rate, st.get("name", path.stem))


def _subject(name, model, cal, trials, rel, problems) -> Subject | None:
    where = f"subject {name}"
    if not re.fullmatch(r"[\w.-]+", name):
        problems.append(f"{where}: the name must be letters, digits, '_', '-' or '.' (it names a folder)")
    if model is None:
        problems.append(f"{where}: no model ([study] model or [subjects.{name}] model)")
    elif not Path(model).is_file():
        problems.append(f"{where}: model file not found: {model}")
    for t, p in trials.items():
        if not re.fullmatch(r"[\w.-]+", t) or t == "calibration":
            problems.append(f"{where}: trial name '{t}' must be letters, digits, '_', '-' or '.' and not 'calibration'")
        if not p.exists():
            problems.append(f"{where}, trial {t}: recording not found: {p}")
    if cal is None:
        cal = next((c for c in _CAL_DEFAULTS if c in trials), None)
        if cal is None:
            problems.append(f"{where}: no calibration trial (set [study] calibration, or name a trial "
                            f"{' or '.join(_CAL_DEFAULTS)})")
            return Subject(name, Path(model or "."), Path("."), trials)
    if cal in trials:
        cal_path, cal_name = trials.pop(cal), cal
    else:
        cal_path, cal_name = rel(cal), Path(cal).stem
        if not cal_path.exists():
            problems.append(f"{where}: calibration trial '{cal}' is neither one of its trials "
                            f"({', '.join(trials) or 'none'}) nor an existing file")
    if not trials:
        problems.append(f"{where}: no trials besides the calibration")
    return Subject(name, Path(model or "."), cal_path, trials, cal_name)


_BIDS = re.compile(r"^sub-(?P<sub>[A-Za-z0-9]+)(?:_ses-(?P<ses>[A-Za-z0-9]+))?_task-(?P<task>[A-Za-z0-9]+)"
                   r"(?:_[a-z]+-[A-Za-z0-9]+)*?(?:_run-(?P<run>[A-Za-z0-9]+))?(?:_[A-Za-z0-9-]+)*$")


def _single_model(root: Path, problems: list[str]) -> Path | None:
    models = sorted(root.glob("*.osim"))
    if len(models) == 1:
        return models[0]
    if models:
        problems.append(f"{root}: {len(models)} .osim files ({', '.join(m.name for m in models)}); name one as "
                        "[study] model in study.toml")
    return None


#: BIDS datatype folders other than motion/ (a subject's MRI, EEG, ...): part of a BIDS tree, not read
_BIDS_DATATYPES = {"anat", "func", "dwi", "fmap", "perf", "meg", "eeg", "ieeg", "beh", "pet", "micr", "nirs", "mrs"}


def _strays(folder: Path, goes: str, problems: list[str], sessions: bool = False) -> None:
    """What could be a recording at ``folder``'s own level, where none is read (a subject or session whose
    recordings are in its motion/, or a subject with sessions): a .sto, .csv or .txt file, a folder named like a
    recording or holding such files (an export folder). Each is a problem saying where recordings go (``goes``).
    Passed over, as in motion/: other files (sidecars, models, notes), other folders (a ``truth/`` of .mot and
    .osim files), motion/ (or, with ``sessions``, ses-<label>/) and the other BIDS datatype folders."""
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or (p.is_file() and p.suffix.lower() not in _DATA_SUFFIXES):
            continue
        named = _BIDS.match(p.stem if p.is_file() else p.name) is not None
        if p.is_dir() and (p.name in _BIDS_DATATYPES or (p.name.startswith("ses-") if sessions else p.name == "motion")
                           or not (named or any(q.is_file() and q.suffix.lower() in _DATA_SUFFIXES
                                                for q in p.iterdir()))):
            continue
        problems.append(f"{p}: {'a recording' if named else 'a folder of recordings' if p.is_dir() else 'a file'} "
                        f"beside {'the session folders' if sessions else 'motion/'} is not read; recordings go in "
                        f"{goes}, named sub-<label>[_ses-<label>]_task-<task>[_run-<n>][_...]: move it there or out "
                        "of the subject folder")


def discover_tree(root, problems: list[str] | None = None) -> dict[str, tuple[Path | None, dict[str, Path]]]:
    """Subjects and trials of a BIDS-motion-like tree: ``sub-<label>/[ses-<label>/]motion/`` (or the
    subject folder itself) holding ``sub-<label>[_ses-<label>]_task-<task>[_run-<n>][_...]`` recordings:
    a file (.sto, .csv, .txt) or a folder (an Xsens export). Trial names: ``<task>``, ``<task>_run-<n>``,
    prefixed ``ses-<label>_`` with sessions. A subject's model: the one ``.osim`` in its folder, else
    the study's. Returns {subject: (model or None, {trial: path})}; problems are appended to ``problems``."""
    root = Path(root)
    problems = [] if problems is None else problems
    out: dict[str, tuple[Path | None, dict[str, Path]]] = {}
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("sub-")):
        label = sub.name[4:]
        sessions = sorted(p for p in sub.iterdir() if p.is_dir() and p.name.startswith("ses-"))
        if sessions:
            _strays(sub, f"{sub}/ses-<label>/motion/", problems, sessions=True)
        trials: dict[str, Path] = {}
        for ses in sessions or [sub]:
            folder = ses / "motion" if (ses / "motion").is_dir() else ses
            if folder != ses:
                _strays(ses, f"{folder}/", problems)
            for p in sorted(folder.iterdir()):
                if p.name.startswith(".") or (p.is_file() and p.suffix.lower() not in _DATA_SUFFIXES):
                    continue   # sidecars (.json, .tsv) and models
                m = _BIDS.match(p.stem if p.is_file() else p.name)
                if m is None or m["sub"] != label:
                    problems.append(f"{p}: not named sub-{label}[_ses-<label>]_task-<task>[_run-<n>][_...]; rename "
                                    "it or move it out of the subject folder")
                    continue
                name = m["task"] + (f"_run-{m['run']}" if m["run"] else "")
                if m["ses"]:
                    name = f"ses-{m['ses']}_{name}"
                if name in trials:
                    problems.append(f"{p}: a second recording of trial {name} (also {trials[name]}); one file or "
                                    "folder per trial")
                    continue
                trials[name] = p
        models = sorted(sub.glob("*.osim"))
        if len(models) > 1:
            problems.append(f"{sub}: {len(models)} .osim files; keep one model per subject")
        if not trials:
            problems.append(f"{sub}: no recordings found (files {', '.join(_DATA_SUFFIXES)} or export folders; "
                            "BIDS .tsv motion files are not read)")
        out[sub.name] = (models[0] if len(models) == 1 else None, trials)
    return out


def task_of(trial: str) -> str:
    """The task a trial repeats, for the cohort curves: ``walk01``, ``walk_run-2`` -> ``walk``."""
    t = re.sub(r"_run-[A-Za-z0-9]+$", "", trial)
    return re.sub(r"[-_]?\d+$", "", t) or t


# ---------------------------------------------------------------------------------------------- one job

def _mapping_in(folder: Path) -> Path | None:
    """An OpenSense XsensDataReaderSettings XML inside an export folder (as ``imukin demo`` writes it)."""
    if not folder.is_dir():
        return None
    xml = sorted(p for p in folder.glob("*.xml") if p.name.lower().endswith("mappings.xml"))
    return xml[0] if len(xml) == 1 else None


def _job_settings(job: Job) -> dict:
    s = {"fusion": job.settings.get("fusion"), "rate_hz": job.rate_hz, "kind": job.kind}
    if job.kind == "calibration":
        s["calibration"] = job.settings.get("calibration") or {}
    else:
        s["ik"] = job.settings.get("ik") or {}
    return s


def _inputs(job: Job, calibrated: str | None) -> dict:
    """{role: SHA-256} of what the job reads (by role, not path: a study or output folder moved keeps its records)."""
    roles = {"recording": Path(job.data)}
    roles["model" if job.kind == "calibration" else "calibrated model"] = Path(
        job.model if job.kind == "calibration" else calibrated)
    return {role: file_digest(p) for role, p in roles.items()}   # a mapping XML inside the folder is hashed with it


def _record_path(job: Job) -> Path:
    return Path(job.odir) / TRIAL_RECORD


def _read_record(job: Job) -> dict | None:
    try:
        rec = json.loads(_record_path(job).read_text())
        return rec if rec.get("version") == _RECORD_VERSION else None
    except (OSError, ValueError):
        return None


def why_redo(job: Job, calibrated: str | None) -> tuple[str | None, dict | None]:
    """(None, record) when ``job``'s record is complete and current, else (why it runs, record or None)."""
    rec = _read_record(job)
    if rec is None:
        return "not run before", None
    if rec.get("status") != "done":
        return f"{rec.get('status', 'interrupted')} before, redone", rec
    if job.kind == "trial" and calibrated is None:
        return "calibration redone", rec
    inputs = _inputs(job, calibrated)
    changed = [p for p in inputs if rec.get("inputs", {}).get(p) != inputs[p]]
    if changed or set(inputs) != set(rec.get("inputs", {})):
        return f"input changed ({', '.join(changed) or 'other files'}), redone", rec
    if rec.get("settings") != settings_digest(_job_settings(job)):
        return "settings changed, redone", rec
    if job.report and REPORT not in rec.get("outputs", {}):
        return f"{REPORT} asked for, redone", rec
    for name, dig in rec.get("outputs", {}).items():
        p = Path(job.odir) / name
        if not p.exists():
            return f"output missing ({name}), redone", rec
        if file_digest(p) != dig:
            return f"output edited since ({name}), redone", rec
    return None, rec


def _clean_temporaries(odir: Path) -> None:
    """Temporary files a killed worker left (atomic writes: ``.<name>.<random><suffix>`` beside the output)."""
    if odir.is_dir():
        for p in odir.iterdir():
            if p.name.startswith(".") and p.is_file():
                p.unlink(missing_ok=True)


def _events(job: Job):
    """A progress callback sending ``(key, phase, done, total)`` to the client: the job's first, then at most
    one per 0.5 s."""
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        return lambda *a: None
    # the first event says the job has started; after it, one per 0.5 s at most, and none at the end (the
    # future's result says that). Every event passes through the scheduler and the client, which share the
    # cores with the workers: a 0.3 s job used to send five
    last = [-1.0]

    def send(phase: str, done: int = 0, total: int = 0):
        now = time.monotonic()
        if now - last[0] >= 0.5:
            last[0] = now
            worker.log_event(_EVENTS, {"key": job.key, "phase": phase, "done": done, "total": total})
    return send


class _Frames:
    """The workflow's ``progress(done, total)`` with ``phase(text)``, forwarded as events."""

    def __init__(self, send):
        self.send, self.text = send, "starting"

    def phase(self, text: str):
        self.text = text
        self.send(text)

    def __call__(self, done: int, total: int):
        self.send("frames", done, total)


def _read_table(data: Path, rate_hz):
    from imukin.workflow import read_imu, read_mapped_trial
    mp = _mapping_in(data)
    return read_mapped_trial(mp, data, rate_hz) if mp is not None else read_imu(data, rate_hz)


def _orientations(job: Job, odir: Path, prog: _Frames) -> tuple[Path, list[str]]:
    """The orientations the stage reads: the recording itself, or fused / read-through-mapping into ``odir``."""
    from imukin.io import write_sto
    from imukin.workflow import fuse_table
    data = Path(job.data)
    fu = job.settings.get("fusion")
    if fu is None and _mapping_in(data) is None:
        return data, []
    prog.phase("reading")
    table = _read_table(data, job.rate_hz)
    lines = []
    if fu is not None:
        prog.phase("fusing")
        table, lines = fuse_table(table, fu.get("method", "vqf"), fu.get("params"), cutoff_hz=fu.get("cutoff_hz"),
                                  use_mag=fu.get("use_mag", True))
    out = odir / f"{job.name}_orientations.sto"
    write_sto(table, out, overwrite=True)
    return out, lines


def _calibrate(job: Job, odir: Path, prog: _Frames) -> dict:
    from imukin.workflow import native_calibrate
    orient, lines = _orientations(job, odir, prog)
    cal = job.settings.get("calibration") or {}
    six_d = job.settings.get("fusion") is not None and not job.settings["fusion"].get("use_mag", True)
    out = odir / f"{Path(job.model).stem}_calibrated.osim"
    prog.phase("calibrating")
    raw = Path(job.data) if Path(job.data).is_file() and _mapping_in(Path(job.data)) is None else None
    c = native_calibrate(job.model, orient, out, overwrite=True, **calibration_kwargs(cal, job.rate_hz, six_d, raw))
    lines += c.lines + (c.refinement.report_lines() if c.refinement else [])
    return {"calibrated": str(out), "lines": lines}


def _ik(job: Job, calibrated: str, odir: Path, prog: _Frames) -> dict:
    from imukin.workflow import native_ik
    orient, lines = _orientations(job, odir, prog)
    ik = job.settings.get("ik") or {}
    r = native_ik(calibrated, orient, odir / f"ik_{job.name}.mot", time_s=ik.get("time_s"), overwrite=True,
                  rate_hz=job.rate_hz, method=ik.get("method", "exact"), progress=prog)
    if job.report:
        prog.phase("report")
        lines += _trial_report(job, calibrated, r.lines, odir)
    res = r.result
    e = np.degrees(res.errors_rad)
    # the cohort curve is resampled here, on the worker, in parallel: after the last job the client only averages
    return {"frames": int(res.q.shape[0]), "duration_s": float(res.time_s[-1] - res.time_s[0]),
            "residual_deg": float(np.nanmean(np.sqrt(np.nanmean(e ** 2, axis=1)))),
            "curve": trial_curve(odir / f"ik_{job.name}.mot"), "lines": lines + r.lines}


def _trial_report(job: Job, calibrated: str, ik_lines: list[str], odir: Path) -> list[str]:
    """``odir/report.html``: the trial's report (:mod:`imukin.report`), as ``imukin run`` writes it."""
    from imukin.report import ReportInputs, write_report   # lazy: plotly is read only when a report is written
    mot = odir / f"ik_{job.name}.mot"
    err = odir / f"ik_{job.name}_orientationErrors.sto"
    settings = {"study subject": job.subject, "trial": job.name, "recording": job.data,
                **{f"[{sec}]": json.dumps(v, sort_keys=True) for sec, v in job.settings.items() if v}}
    inp = ReportInputs(model=Path(calibrated), motion=mot, errors=err if err.is_file() else None,
                       title=f"imukin batch: {job.key}", settings=settings,
                       command=["imukin", "batch", "(trial " + job.key + ")"])
    write_report(inp, odir / REPORT, overwrite=True)
    return []


def _file_signatures(odir: Path) -> dict[str, tuple[int, int, int, int]]:
    """{name: (inode, mtime ns, ctime ns, size)} of the files in a job folder (its record and hidden temporaries
    aside): a file written since (an atomic write renames a new inode into place) has another signature."""
    sig = {}
    for p in sorted(odir.iterdir()):
        if p.is_file() and not p.name.startswith(".") and p.name != TRIAL_RECORD:
            st = p.stat()
            sig[p.name] = (st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size)
    return sig


def _writes(job: Job, name: str) -> bool:
    """Whether a job of ``job``'s kind writes a file of this name under some settings (a report, a fusion, another
    model's calibration): such a file in its folder that the current run did not write is a stale output."""
    if job.kind == "calibration":
        return name.endswith("_calibrated.osim") or name == f"{job.name}_orientations.sto"
    return name in (f"ik_{job.name}.mot", f"ik_{job.name}_orientationErrors.sto", f"{job.name}_orientations.sto",
                    REPORT)


def _own_outputs(job: Job, odir: Path, before: dict) -> dict[str, str]:
    """{name: SHA-256} of the files this run of ``job`` wrote (new, or replaced since ``before``,
    :func:`_file_signatures` taken before it ran): only those are recorded. A file an earlier run of the job
    wrote and this one did not (its report.html before a --no-report run, its fused orientations before the
    fusion was dropped) would be adopted as current: it is removed. Other files, unknown to the job, are left
    and not recorded."""
    now = _file_signatures(odir)
    for name in now:
        if before.get(name) == now[name] and _writes(job, name):
            (odir / name).unlink(missing_ok=True)
    return {name: file_digest(odir / name) for name in now if before.get(name) != now[name]}


def run_job(job: Job, cal: dict | None = None) -> dict:
    """Run one job where it stands (on a worker, or in-process); never raises for the job's own failure.

    ``cal``: the subject's calibration row (trial jobs). Returns the job's row: ``status`` done / skipped /
    failed, ``error``, ``warnings``, ``frames``, ``duration_s``, ``residual_deg``, ``why``, and for a
    calibration ``calibrated`` (the model written)."""
    row = {"subject": job.subject, "trial": job.name, "kind": job.kind, "status": "failed", "error": "",
           "warnings": [], "frames": None, "duration_s": None, "residual_deg": None, "why": ""}
    calibrated = None
    if job.kind == "trial":
        if cal is None or cal.get("status") == "failed":
            row["error"] = f"calibration of {job.subject} failed" + (f": {cal['error']}" if cal else "")
            return row
        calibrated = cal["calibrated"]
    odir = Path(job.odir)
    try:
        why, rec = why_redo(job, calibrated)
        if why is None:
            row.update(rec["row"], status="skipped", why="unchanged since " + rec.get("finished", "?"))
            if "calibrated" in row:
                row["calibrated"] = str(odir / row["calibrated"])
            return row
        row["why"] = why
        odir.mkdir(parents=True, exist_ok=True)
        _clean_temporaries(odir)
        inputs = _inputs(job, calibrated)
        sdig = settings_digest(_job_settings(job))
        base = {"version": _RECORD_VERSION, "job": job.key, "kind": job.kind, "inputs": inputs, "settings": sdig}
        atomic_write_text(_record_path(job), json.dumps({**base, "status": "started"}, indent=1) + "\n", overwrite=True)
        prog = _Frames(_events(job))
        before = _file_signatures(odir)   # what earlier runs left: never adopted as this run's outputs
        t0, c0 = time.perf_counter(), time.thread_time()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = _calibrate(job, odir, prog) if job.kind == "calibration" else _ik(job, calibrated, odir, prog)
        row["warnings"] = list(dict.fromkeys([str(w.message) for w in caught] +
                                             [s.removeprefix("warning: ") for s in got.pop("lines")
                                              if s.startswith("warning")]))
        row.update(got, status="done", seconds=time.perf_counter() - t0, cpu_s=time.thread_time() - c0,
                   worker=os.getpid())
        outputs = _own_outputs(job, odir, before)
        kept = {**{k: row[k] for k in ("frames", "duration_s", "residual_deg", "warnings")},
                **({"calibrated": Path(row["calibrated"]).name} if "calibrated" in row else {})}
        done = {**base, "status": "done", "outputs": outputs, "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                "row": kept}
        atomic_write_text(_record_path(job), json.dumps(done, indent=1) + "\n", overwrite=True)
        return row
    except ImukinError as exc:
        row["error"] = str(exc)
    except Exception as exc:   # a job's bug must not stop the study: recorded with where it happened
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        row["error"] = f"{type(exc).__name__}: {exc} ({Path(tb.filename).name}:{tb.lineno})"
    try:
        atomic_write_text(_record_path(job), json.dumps({"version": _RECORD_VERSION, "job": job.key,
                                                         "status": "failed", "error": row["error"]}, indent=1) + "\n",
                          overwrite=True)
    except OSError:
        pass
    return row


# ---------------------------------------------------------------------------------------------- the study run

def plan_jobs(study: Study, out: Path, report: bool = True) -> list[tuple[Job, list[Job]]]:
    """(calibration job, its trial jobs) per subject; ``report``: each trial writes its report.html."""
    plan = []
    for s in study.subjects:
        cal = Job("calibration", s.name, "calibration", str(s.calibration), str(s.model),
                  str(out / s.name / "calibration"), study.settings, study.rate_hz)
        trials = [Job("trial", s.name, t, str(p), "", str(out / s.name / t), study.settings, study.rate_hz, report)
                  for t, p in s.trials.items()]
        plan.append((cal, trials))
    return plan


def _connect(scheduler: str | None, workers: int | None, dashboard: bool = False):
    """A dask Client on a new LocalCluster (``workers`` single-threaded processes, SIGINT ignored and imukin
    imported in each: :mod:`imukin.apps.batch_worker`; the dashboard only if asked) or on ``scheduler``."""
    import dask
    from distributed import Client, LocalCluster
    if scheduler is not None:
        if not re.fullmatch(r"(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+(:\d+)?/?", scheduler):
            raise ConfigError(f"--scheduler {scheduler!r} is not a scheduler address",
                              hint="give it as tcp://HOST:PORT (the address dask-scheduler prints)")
        try:
            with dask.config.set({"distributed.comm.timeouts.connect": "5s"}):
                return Client(scheduler, timeout=5), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler} ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else 'no answer'}); nothing was run",
                              hint="start it (dask scheduler) or check the address, or omit --scheduler for a "
                                   "local cluster") from None
    n = workers or os.cpu_count() or 1
    # monitors polled less often than Dask's defaults (0.5 s, 0.1 s): jobs take seconds, and on a 2-core
    # machine every poll of the scheduler and the workers takes CPU from the jobs
    with dask.config.set({"distributed.nanny.pre-spawn-environ": WORKER_ENV,
                          "distributed.admin.system-monitor.gil.enabled": False,
                          "distributed.admin.system-monitor.interval": "2s",
                          "distributed.worker.memory.monitor-interval": "1s"}):
        # the dashboard (bokeh) costs start-up time and scheduler CPU: only on request. The scheduler's
        # HTTP server starts anyway, on any free port (several studies may run at once; 8787 may be taken)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               scheduler_kwargs={"dashboard": dashboard}, silence_logs=50,
                               env=dict(WORKER_ENV), preload=["imukin.apps.batch_worker"])
        return Client(cluster), cluster


def _study_record(study: Study, out: Path, overwrite: bool) -> Path:
    rec = out / STUDY_RECORD
    if out.exists() and not out.is_dir():
        raise ConfigError("the output is not a folder", path=out)
    if out.is_dir() and any(out.iterdir()) and not rec.exists() and not overwrite:
        raise ConfigError("the output folder holds files that no `imukin batch` wrote (no "
                          f"{STUDY_RECORD})", path=out, hint="choose an empty or new folder, or pass --overwrite")
    return rec


def run_batch(study_path, output, *, scheduler: str | None = None, workers: int | None = None,
              overwrite: bool = False, progress: Callable | None = None, dashboard: bool = False,
              report: bool = True, stats: dict | None = None) -> BatchResult:
    """Run a study (see the module docstring). ``progress(event, key, done, total)``: ``("trials", "", done,
    total)`` as jobs finish and ``(phase, key, done, total)`` from inside running jobs (phase ``frames``
    while IK solves). Interrupted (Ctrl-C), the cluster is shut down; finished jobs stay recorded.
    ``dashboard``: the local cluster's Dask dashboard (its address as ``("dashboard", link, 0, 0)`` and in
    the summary lines). ``report``: each trial's ``report.html`` (:mod:`imukin.report`, written by its job)
    and the cohort report ``OUT/cohort_report.html`` (:mod:`imukin.apps.batch_report`). ``stats`` (a dict,
    for benchmarks): filled with ``worker_cpu_s`` {worker: CPU seconds of its process} before the cluster
    closes."""
    study = load_study(study_path)
    out = Path(output)
    rec_path = _study_record(study, out, overwrite)
    plan = plan_jobs(study, out, report)
    if overwrite:
        for cal, trials in plan:
            for j in (cal, *trials):
                _record_path(j).unlink(missing_ok=True)
    progress = progress or (lambda *a: None)
    total = study.n_jobs
    rows: dict[str, dict] = {}
    # what a rerun can skip without a worker: unchanged calibrations and their unchanged trials
    to_run: list[tuple[Job, dict | None, list[Job]]] = []
    for cal, trials in plan:
        why, rec = why_redo(cal, None)
        if why is None:
            crow = run_job(cal)   # skipped: returns the recorded row at once
            rows[cal.key] = crow
            left = []
            for t in trials:
                tw, _ = why_redo(t, crow["calibrated"])
                if tw is None:
                    rows[t.key] = run_job(t, crow)
                else:
                    left.append(t)
            if left:
                to_run.append((cal, crow, left))
        else:
            to_run.append((cal, None, trials))
    progress("trials", "", len(rows), total)
    lines = []
    client = cluster = None
    if to_run:   # connected before anything is written: an unreachable scheduler leaves no trace
        client, cluster = _connect(scheduler, workers, dashboard)
    try:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(rec_path, json.dumps({"version": _RECORD_VERSION, "study": str(Path(study_path).resolve()),
                                                "subjects": [s.name for s in study.subjects],
                                                "started": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=1) + "\n",
                          overwrite=True)
        add_interruption_hint(f"rerun `imukin batch {study_path} -o {output}` to resume: finished trials are kept "
                              "and skipped")
        if client is not None:
            lines.append(f"{sum(1 + len(t) if c is None else len(t) for _, c, t in to_run)} job(s) on "
                         f"{len(client.scheduler_info(n_workers=-1)['workers'])} Dask worker(s)"
                         + (f" at {scheduler}" if scheduler else " (local cluster)"))
            if dashboard and cluster is not None:
                lines.append(f"Dask dashboard: {cluster.dashboard_link}")
                progress("dashboard", cluster.dashboard_link, 0, 0)   # while it runs, not only at the end
            client.subscribe_topic(_EVENTS, lambda ev: progress(ev[1]["phase"], ev[1]["key"], ev[1]["done"],
                                                                ev[1]["total"]))
            _submit_and_wait(client, to_run, rows, progress, total)
            if stats is not None:
                stats["worker_cpu_s"] = client.run(time.process_time)
    except BaseException:
        _close(client, cluster)   # an error or Ctrl-C: the workers are stopped before it propagates
        raise
    # every job has finished: the workers stop (processes exiting, mostly waiting) while the study table and the
    # cohort are written here, on a core the workers no longer use
    closed = threading.Event()
    threading.Thread(target=_close, args=(client, cluster, closed), name="imukin-batch-close", daemon=True).start()
    try:
        ordered = [rows[j.key] for cal, trials in plan for j in (cal, *trials) if j.key in rows]
        result = BatchResult(ordered)
        result.outputs += _write_tables(out, ordered)
        curves = cohort_curves(out, ordered)
        for r in ordered:
            r.pop("curve", None)
        # the PNG only when there is no cohort report: the report draws the same panels (each saves as a PNG
        # from its toolbar), and matplotlib's import and drawing were the longest step after the last job
        result.outputs += write_cohort(out, ordered, curves, png=not report)
        if report:
            from imukin.apps.batch_report import write_cohort_report
            result.outputs.append(write_cohort_report(out, ordered, curves, f"imukin batch: {study.name}"))
    finally:
        _wait_closed(closed)
    lines += _remove_stale_study_outputs(out, result.outputs)
    n = {s: sum(r["status"] == s for r in ordered) for s in ("done", "skipped", "failed")}
    lines.append(f"{study.name}: {len(study.subjects)} subject(s), {total} job(s): {n['done']} run, "
                 f"{n['skipped']} skipped (unchanged), {n['failed']} failed")
    for r in result.failed:
        lines.append(f"failed: {r['subject']}/{r['trial']}: {r['error']}")
    lines += [f"-> {p}" for p in result.outputs]
    result.lines = lines
    return result


def _close(client, cluster, closed: threading.Event | None = None) -> None:
    try:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    finally:
        if closed is not None:
            closed.set()


def _wait_closed(closed: threading.Event) -> None:
    """Wait for the cluster to finish closing, even through a Ctrl-C (raised here afterwards): left half-closed,
    distributed's exit hook closes it a second time and prints a traceback. (An Event, not Thread.join:
    Python 3.11's join, interrupted, marks a running thread as stopped.)"""
    interrupted = None
    while not closed.is_set():
        try:
            closed.wait(0.1)
        except KeyboardInterrupt as exc:
            interrupted = exc
    if interrupted is not None:
        raise interrupted


def _submit_and_wait(client, to_run, rows, progress, total) -> None:
    from distributed import as_completed
    keys = {}
    futures = []
    for cal, crow, trials in to_run:
        cf = client.submit(run_job, cal, key=f"imukin-{cal.key}-{time.time_ns()}", pure=False) if crow is None else None
        if cf is not None:
            keys[cf.key] = cal
            futures.append(cf)
        for t in trials:
            f = client.submit(run_job, t, cf if cf is not None else crow, key=f"imukin-{t.key}-{time.time_ns()}",
                              pure=False)
            keys[f.key] = t
            futures.append(f)
    try:
        for fut in as_completed(futures):
            job = keys[fut.key]
            try:
                rows[job.key] = fut.result()
            except Exception as exc:   # KilledWorker after the retries, a worker lost for good
                rows[job.key] = {"subject": job.subject, "trial": job.name, "kind": job.kind, "status": "failed",
                                 "error": f"{type(exc).__name__}: {exc}", "warnings": [], "frames": None,
                                 "duration_s": None, "residual_deg": None, "why": ""}
            progress("trials", job.key, len(rows), total)
    except BaseException:
        # the workers wrote and recorded the finished jobs themselves: the CLI's list of files written here
        # does not show them (counted before the cancel, which marks every future cancelled)
        ran = sum(1 for f in futures if f.status in ("finished", "error"))
        client.cancel(futures, force=True)
        add_interruption_hint(f"{ran} of {len(futures)} job(s) of this run had finished and are recorded; a job "
                              "running at the interrupt is recorded if it still finished; a rerun skips every "
                              "job recorded as done and does the others"
                              + ("" if client.cluster is not None else "; jobs already running on the "
                                 "scheduler's workers finish there, and record themselves when they do"))
        raise


# ---------------------------------------------------------------------------------------------- tables, cohort

_COLUMNS = ("subject", "trial", "status", "frames", "duration_s", "mean_ik_residual_deg", "warnings", "error")


def _cells(r: dict) -> list[str]:
    f = lambda v, fmt: "" if v is None else format(v, fmt)  # noqa: E731
    return [r["subject"], r["trial"], r["status"], f(r.get("frames"), "d"), f(r.get("duration_s"), ".2f"),
            f(r.get("residual_deg"), ".3f"), "; ".join(r.get("warnings") or []), r.get("error", "")]


def _write_tables(out: Path, rows: list[dict]) -> list[Path]:
    buf = _stdio.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_COLUMNS)
    w.writerows(_cells(r) for r in rows)
    md = ["| " + " | ".join(_COLUMNS) + " |", "|" + "---|" * len(_COLUMNS)]
    md += ["| " + " | ".join(c.replace("|", "\\|").replace("\n", " ") for c in _cells(r)) + " |" for r in rows]
    return [atomic_write_text(out / "study.csv", buf.getvalue(), overwrite=True),
            atomic_write_text(out / "study.md", "\n".join(md) + "\n", overwrite=True)]


def trial_curve(mot: Path, n_points: int = 101) -> tuple[list[str], np.ndarray]:
    """(labels, (n_points, C) values as in the .mot) of one trial on 0-100 % of its duration."""
    from imukin.io import read_mot
    m = read_mot(mot)
    t = (m.time_s - m.time_s[0]) / max(m.time_s[-1] - m.time_s[0], 1e-12)
    u = np.linspace(0.0, 1.0, n_points)
    return list(m.labels), np.column_stack([np.interp(u, t, m.values[:, k]) for k in range(len(m.labels))])


def cohort_curves(out: Path, rows: list[dict], n_points: int = 101) -> dict[str, tuple[list[str], np.ndarray,
                                                                                       np.ndarray, int]]:
    """Per task: (coordinates, mean (n_points, C), SD (n_points, C), subjects) across subjects of each
    subject's mean curve, every trial on 0-100 % of its duration (values as in the .mot: deg, m)."""
    per: dict[str, dict[str, list[np.ndarray]]] = {}
    labels: dict[str, list[str]] = {}
    for r in rows:
        if r["kind"] != "trial" or r["status"] not in ("done", "skipped"):
            continue
        # a job run now brings its curve; a skipped one (or another n_points) is read from its .mot
        got = r.get("curve")
        if got is None or len(got[1]) != n_points:
            got = trial_curve(out / r["subject"] / r["trial"] / f"ik_{r['trial']}.mot", n_points)
        lab, curve = got
        task = task_of(r["trial"])
        labels.setdefault(task, lab)
        if lab != labels[task]:
            continue
        per.setdefault(task, {}).setdefault(r["subject"], []).append(np.asarray(curve))
    res = {}
    for task, subs in per.items():
        means = np.stack([np.mean(c, axis=0) for c in subs.values()])
        sd = means.std(axis=0, ddof=1) if len(means) > 1 else np.zeros_like(means[0])
        res[task] = (labels[task], means.mean(axis=0), sd, len(means))
    return res


_COHORT_FILE = re.compile(r"cohort_[\w.-]+\.(csv|png)|cohort_report\.html")


def _written_by_batch(p: Path) -> bool:
    """Whether a cohort file is one batch wrote: its PNGs are matplotlib's (a PNG saved from the cohort report's
    toolbar has the same name, cohort_<task>.png, and is the user's), its CSVs start with the percent column."""
    try:
        with open(p, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    if p.suffix == ".png":
        return b"Software\x00Matplotlib" in head
    if p.suffix == ".csv":
        return head.startswith(b"percent,")
    return True   # cohort_report.html


def _remove_stale_study_outputs(out: Path, written: list[Path]) -> list[str]:
    """Remove batch's own derived files in ``out`` that this run did not write: an earlier run's
    ``cohort_report.html`` (this run: --no-report), ``cohort_<task>.png`` (this run drew the report instead), a
    ``cohort_<task>.csv`` of a task with no finished trial now. Left, they would stand beside the current ones as
    if current. Returns the summary line naming them (none when nothing was removed)."""
    keep = {Path(p).name for p in written}
    gone = sorted(p.name for p in out.iterdir() if p.is_file() and _COHORT_FILE.fullmatch(p.name)
                  and p.name not in keep and _written_by_batch(p))
    for name in gone:
        (out / name).unlink(missing_ok=True)
    return [f"removed {', '.join(gone)}: batch's own cohort outputs of an earlier run, not written by this one "
            "(left, they would stand as if current)"] if gone else []


def write_cohort(out: Path, rows: list[dict], curves: dict | None = None, png: bool = True) -> list[Path]:
    """``cohort_<task>.csv`` (mean and SD per coordinate) and, with ``png``, ``cohort_<task>.png`` (rotational
    coordinates that move, mean ± SD band) for every task with trials. ``curves``: :func:`cohort_curves`
    (computed when not given)."""
    written = []
    for task, (labels, mean, sd, n) in (cohort_curves(out, rows) if curves is None else curves).items():
        buf = _stdio.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["percent"] + [f"{c}_{s}" for c in labels for s in ("mean", "sd")])
        pct = np.linspace(0, 100, mean.shape[0])
        for i in range(mean.shape[0]):
            w.writerow([f"{pct[i]:.1f}"] + [f"{v:.6g}" for k in range(len(labels)) for v in (mean[i, k], sd[i, k])])
        written.append(atomic_write_text(out / f"cohort_{task}.csv", buf.getvalue(), overwrite=True))
        show = [k for k, c in enumerate(labels) if not re.search(r"_t[xyz]$", c) and np.ptp(mean[:, k]) > 1.0]
        if not show or not png:
            continue
        from matplotlib.figure import Figure   # lazy: slow to import; no pyplot
        ncol = 4
        nrow = -(-len(show) // ncol)
        fig = Figure(figsize=(3.2 * ncol, 2.4 * nrow))
        # fixed margins: tight_layout measured every label and doubled the cost (a serial step after the jobs)
        axes = fig.subplots(nrow, ncol, squeeze=False)
        for ax, k in zip(axes.flat, show):
            ax.fill_between(pct, mean[:, k] - sd[:, k], mean[:, k] + sd[:, k], color="C0", alpha=0.3, lw=0)
            ax.plot(pct, mean[:, k], "C0-", lw=1.4)
            ax.set_title(labels[k], fontsize=9)
            ax.set_ylabel("deg", fontsize=8)
            ax.grid(alpha=0.3)
        for ax in axes.flat[len(show):]:
            ax.set_visible(False)
        for ax in axes[-1]:
            ax.set_xlabel("% of trial", fontsize=8)
        fig.suptitle(f"{task}: mean ± SD across {n} subject(s) (each subject: mean of its {task} trials)")
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.5 / (2.4 * nrow), top=1 - 0.8 / (2.4 * nrow),
                            wspace=0.35, hspace=0.55)
        written.append(atomic_write(out / f"cohort_{task}.png",
                                    lambda tmp, fig=fig: fig.savefig(tmp, dpi=90, format="png"), overwrite=True))
    return written
