"""What a report is made of, and finding it in an ``imukin run`` output folder (its ``imukin-run.json``) or an
``imukin batch`` trial folder (its ``imukin-batch-trial.json``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from imukin.errors import InputError
from imukin.io.files import file_digest

__all__ = ["ReportInputs", "find_results", "RUN_RECORD"]

RUN_RECORD = "imukin-run.json"   # = imukin.config.MANIFEST (config sits above this layer)
# imukin batch's records (= imukin.apps.batch.TRIAL_RECORD / STUDY_RECORD; apps sits above this layer): a trial
# folder OUT/<subject>/<trial> holds ik_<trial>.mot and its errors; the subject's calibrated model is in
# OUT/<subject>/calibration, whose record names it; OUT/imukin-batch.json names the study
BATCH_TRIAL_RECORD = "imukin-batch-trial.json"
BATCH_STUDY_RECORD = "imukin-batch.json"
ERRORS_SUFFIX = "_orientationErrors.sto"
VALIDATION = "comparison.json"   # what `imukin validate` writes for one pair


@dataclass
class ReportInputs:
    """Files of one trial: calibrated model and joint angles (required); the IK fit's orientation errors,
    a reference joint-angle table, marker-IK errors, the run record and its TOML (optional).
    The optical chain's (``imukin opensim pipeline``): ``marker_summary`` (``<name>_pipeline_summary.json``),
    ``gap_reports`` (trial -> ``<stem>_gaps.json``), ``scale_set`` (the applied ScaleSet .xml) and
    ``scale_lines`` (the scale stage's summary). ``validation``: an ``imukin validate`` comparison.json whose
    test is ``motion`` (its reference and settings are used again).
    ``settings``: extra key/values shown under provenance (e.g. the demo's); ``command``: what made it."""

    @property
    def optical(self) -> bool:
        """A marker-based (optical) trial: no IMUs, no calibration, a scaled model."""
        return self.marker_summary is not None or bool(self.gap_reports) or self.scale_set is not None

    model: Path
    motion: Path
    errors: Path | None = None
    reference: Path | None = None
    marker_errors: Path | None = None
    run_record: Path | None = None
    config: Path | None = None
    marker_summary: Path | None = None
    gap_reports: dict[str, Path] = field(default_factory=dict)
    scale_set: Path | None = None
    scale_lines: list[str] = field(default_factory=list)
    validation: Path | None = None
    title: str | None = None
    command: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    def check(self) -> "ReportInputs":
        """Every named file exists (one InputError naming the first missing one)."""
        for what, p in (("model", self.model), ("motion", self.motion), ("orientation errors", self.errors),
                        ("reference", self.reference), ("marker errors", self.marker_errors),
                        ("pipeline summary", self.marker_summary), ("scale set", self.scale_set),
                        ("validation", self.validation), *(("gap report", g) for g in self.gap_reports.values())):
            if p is not None and not Path(p).is_file():
                raise InputError(f"{what} file not found", path=p)
        return self


def _read_record(rec_path: Path) -> tuple[dict, dict]:
    try:
        rec = json.loads(rec_path.read_text())
        stages = rec["stages"]
        if not isinstance(stages, dict):
            raise TypeError("stages is not a table")
    except (ValueError, KeyError, TypeError, OSError) as exc:
        raise InputError(f"unreadable run record ({exc})", path=rec_path,
                         hint="rerun `imukin run`, or name the files with --model and --motion") from None
    return rec, stages


def _done(stages: dict, name: str) -> bool:
    return (stages.get(name) or {}).get("status") == "done"


def _imu_from_record(folder: Path, rec_path: Path, rec: dict, stages: dict) -> ReportInputs:
    outs = lambda st: list((stages.get(st) or {}).get("outputs") or {})  # noqa: E731
    mots = [n for n in outs("ik") if n.endswith(".mot")]
    errs = [n for n in outs("ik") if n.endswith(ERRORS_SUFFIX)]
    osims = [n for n in outs("calibration") if n.endswith(".osim")]
    if not _done(stages, "ik") or not mots or not osims:
        raise InputError("the run record has no finished calibration and IK stage", path=rec_path,
                         hint=f"finish the run (rerun `imukin run {rec.get('config', 'CONFIG.toml')}`)")
    cfg = rec.get("config")
    return ReportInputs(model=folder / osims[0], motion=folder / mots[0],
                        errors=folder / errs[0] if errs and (folder / errs[0]).is_file() else None,
                        run_record=rec_path, config=Path(cfg) if cfg and Path(cfg).is_file() else None)


def _markers_from_record(folder: Path, rec_path: Path, rec: dict, stages: dict) -> ReportInputs:
    """The optical chain's files (``imukin opensim pipeline``, ``imukin run`` [markers]): the marker-ik stage's
    .mot, marker errors and summary, its model (an input: the scaled model, or the one given), the fill stages'
    gap reports, the scale stage's applied ScaleSet and summary lines."""
    ik = stages.get("marker-ik") or {}
    outs = list(ik.get("outputs") or {})
    mots = [n for n in outs if n.endswith(".mot")]
    osims = [Path(p) for p in (ik.get("inputs") or {}) if p.endswith(".osim")]
    if not _done(stages, "marker-ik") or not mots or not osims:
        raise InputError("the run record has no finished marker-ik stage", path=rec_path,
                         hint="finish the run (rerun `imukin opensim pipeline ...` or `imukin run`)")
    pick = lambda suffix: next((folder / n for n in outs if n.endswith(suffix) and (folder / n).is_file()),  # noqa
                               None)
    gaps = {}
    for name in (n for n in stages if n.startswith("fill-") and _done(stages, n)):
        for n in (stages[name].get("outputs") or {}):
            if n.endswith("_gaps.json") and (folder / n).is_file():
                gaps[name.removeprefix("fill-")] = folder / n
    scale_set, scale_lines = None, []
    if _done(stages, "scale"):
        scale_lines = [ln for ln in stages["scale"].get("lines") or [] if not ln.startswith("wrote ")]
        for n in stages["scale"].get("outputs") or {}:
            f = folder / n
            if n.endswith(".xml") and f.is_file() and "<ScaleSet" in f.read_text(errors="replace"):
                scale_set = f
    cfg = rec.get("config")
    cfg = Path(cfg) if cfg and str(cfg).endswith(".toml") and Path(cfg).is_file() else None
    return ReportInputs(model=osims[0], motion=folder / mots[0], marker_errors=pick("_marker_errors.sto"),
                        marker_summary=pick("_pipeline_summary.json"), gap_reports=gaps, scale_set=scale_set,
                        scale_lines=scale_lines, run_record=rec_path, config=cfg)


def _validation(folder: Path, motion: Path) -> Path | None:
    """An ``imukin validate`` comparison.json in ``folder`` or one level down whose test is ``motion``."""
    for c in sorted([folder / VALIDATION] + list(folder.glob(f"*/{VALIDATION}"))):
        try:
            test = json.loads(c.read_text()).get("test")
        except (ValueError, OSError, AttributeError):
            continue
        if test and Path(test).resolve() == motion.resolve():
            return c
    return None


def find_results(folder, chain: str = "auto", *, motion=None, model=None) -> ReportInputs:
    """The trial files of an ``imukin run``, ``imukin demo`` or ``imukin opensim pipeline`` output folder.

    An ``imukin batch`` trial folder (``OUT/<subject>/<trial>``, its ``imukin-batch-trial.json``): the trial's
    ``ik_<trial>.mot`` and errors, the subject's calibrated model from ``OUT/<subject>/calibration`` (refused
    when it changed since the trial ran) and the study TOML.
    With ``imukin-run.json``: the stages' outputs it records: the IMU chain's calibration and IK, or (no IMU
    IK, or ``chain="markers"``) the optical chain's marker IK, gap fills and scaling. Without: the one
    ``*.mot`` that has an ``<stem>_orientationErrors.sto`` beside it (what ``imukin ik`` writes) and the one
    ``*_calibrated.osim``. A folder with neither is refused, naming what was looked for. An ``imukin
    validate`` result (``comparison.json``, in the folder or a subfolder) of the motion is picked up.
    ``motion`` / ``model``: the one to take where a folder without a record holds several (an ``imukin demo``
    folder has a walking and a sit-to-stand trial).
    """
    if chain not in ("auto", "imu", "markers"):
        raise InputError(f"chain '{chain}' is not one of auto, imu, markers")
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("results folder not found" if not folder.exists() else "not a folder", path=folder,
                         hint="give an `imukin run` output folder, or --model and --motion")
    rec = folder / RUN_RECORD
    if (folder / BATCH_TRIAL_RECORD).is_file() and not rec.is_file():
        if chain == "markers":
            raise InputError("an `imukin batch` trial folder has no optical chain", path=folder)
        inp = _batch_trial(folder, model)
    elif (folder / BATCH_STUDY_RECORD).is_file() and not rec.is_file():
        raise InputError("is an `imukin batch` output folder, not one trial's", path=folder,
                         hint=f"give a trial folder ({folder}/<subject>/<trial>); the study's curves are in "
                              f"{folder / 'cohort_report.html'}")
    elif rec.is_file():
        r, stages = _read_record(rec)
        markers = chain == "markers" or (chain == "auto" and "marker-ik" in stages and "ik" not in stages)
        inp = (_markers_from_record if markers else _imu_from_record)(folder, rec, r, stages)
    elif chain == "markers":
        raise InputError(f"has no {RUN_RECORD} of an optical chain", path=folder,
                         hint="give an `imukin opensim pipeline` output folder")
    else:
        inp = _imu_from_files(folder, motion, model)
    inp.validation = _validation(folder, inp.motion)
    return inp


def _batch_trial(folder: Path, model=None) -> ReportInputs:
    """An ``imukin batch`` trial folder: its record's ``ik_<trial>.mot`` and errors, the subject's calibrated
    model (``../calibration``, named by that folder's record) checked against the digest the trial recorded, and
    the study TOML (``../../imukin-batch.json``) as the configuration. ``model``: the one to use instead (no
    check)."""
    rec_path = folder / BATCH_TRIAL_RECORD
    hint = "rerun `imukin batch STUDY -o OUT` to finish it, or name the files with --model and --motion"
    try:
        rec = json.loads(rec_path.read_text())
        job, kind, status, outputs = rec["job"], rec.get("kind"), rec["status"], rec.get("outputs") or {}
    except (ValueError, KeyError, TypeError, AttributeError, OSError) as exc:
        raise InputError(f"unreadable imukin batch record ({exc})", path=rec_path, hint=hint) from None
    if kind == "calibration":
        raise InputError("is an `imukin batch` subject's calibration folder, not a trial's", path=folder,
                         hint=f"give one of the subject's trial folders ({folder.parent}/<trial>)")
    if status != "done":
        raise InputError(f"the imukin batch trial {job} did not finish (status {status}"
                         + (f": {rec['error']}" if rec.get("error") else "") + ")", path=rec_path, hint=hint)
    subject, _, trial = str(job).rpartition("/")
    mot, err = folder / f"ik_{trial}.mot", folder / f"ik_{trial}{ERRORS_SUFFIX}"
    if mot.name not in outputs or not mot.is_file():
        raise InputError(f"the imukin batch trial {job} has no {mot.name}", path=folder, hint=hint)
    cal_dir = folder.parent / "calibration"
    if model is not None:
        osim = Path(model)
    else:
        try:
            name = json.loads((cal_dir / BATCH_TRIAL_RECORD).read_text())["row"]["calibrated"]
        except (ValueError, KeyError, TypeError, OSError):
            name = None
        found = [cal_dir / name] if name else sorted(cal_dir.glob("*_calibrated.osim"))
        if len(found) != 1 or not found[0].is_file():
            raise InputError(f"the calibrated model of {subject or 'the subject'} is not in {cal_dir} "
                             f"({len(found)} *_calibrated.osim)", path=folder,
                             hint="rerun `imukin batch`, or name the model with --model")
        osim = found[0]
        want = (rec.get("inputs") or {}).get("calibrated model")
        if want and file_digest(osim) != want:
            raise InputError(f"{osim.name} changed since the trial {job} ran (its calibration was redone, the "
                             "trial not): the report would show a calibration the IK did not use", path=osim,
                             hint="rerun `imukin batch STUDY -o OUT` (it redoes the trial), or name the model "
                                  "with --model")
    cfg = None
    try:
        study = Path(json.loads((folder.parent.parent / BATCH_STUDY_RECORD).read_text())["study"])
        study = study / "study.toml" if study.is_dir() else study
        cfg = study if study.suffix == ".toml" and study.is_file() else None
    except (ValueError, KeyError, TypeError, OSError):
        pass
    return ReportInputs(model=osim, motion=mot, errors=err if err.is_file() else None, config=cfg,
                        title=f"imukin batch: {job}", settings={"study subject": subject, "trial": trial})


def _imu_from_files(folder: Path, motion=None, model=None) -> ReportInputs:
    mots = sorted(p for p in folder.glob("*.mot") if (folder / (p.stem + ERRORS_SUFFIX)).is_file())
    osims = sorted(folder.glob("*_calibrated.osim"))
    if motion is not None:
        mots = [Path(motion)]
    if model is not None:
        osims = [Path(model)]
    if not mots or not osims:
        raise InputError(f"holds no imukin results: no {RUN_RECORD}, and no .mot with its {ERRORS_SUFFIX} "
                         "beside it and *_calibrated.osim", path=folder,
                         hint="give an `imukin run` output folder, or name the files with --model and --motion")
    if len(mots) > 1 or len(osims) > 1:
        raise InputError(f"holds {len(mots)} IK results ({', '.join(p.name for p in mots)}) and {len(osims)} "
                         f"calibrated models ({', '.join(p.name for p in osims)}): which one?", path=folder,
                         hint="name them with --motion and --model")
    err = mots[0].with_name(mots[0].stem + ERRORS_SUFFIX)
    return ReportInputs(model=osims[0], motion=mots[0], errors=err if err.is_file() else None)
