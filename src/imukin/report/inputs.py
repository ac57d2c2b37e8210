"""What a report is made of, and finding it in an ``imukin run`` output folder (its ``imukin-run.json``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from imukin.errors import InputError

__all__ = ["ReportInputs", "find_results", "RUN_RECORD"]

RUN_RECORD = "imukin-run.json"   # = imukin.config.MANIFEST (config sits above this layer)
ERRORS_SUFFIX = "_orientationErrors.sto"


@dataclass
class ReportInputs:
    """Files of one trial: calibrated model and joint angles (required); the IK fit's orientation errors,
    a reference joint-angle table, marker-IK errors, the run record and its TOML (optional).
    ``settings``: extra key/values shown under provenance (e.g. the demo's); ``command``: what made it."""

    model: Path
    motion: Path
    errors: Path | None = None
    reference: Path | None = None
    marker_errors: Path | None = None
    run_record: Path | None = None
    config: Path | None = None
    title: str | None = None
    command: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    def check(self) -> "ReportInputs":
        """Every named file exists (one InputError naming the first missing one)."""
        for what, p in (("model", self.model), ("motion", self.motion), ("orientation errors", self.errors),
                        ("reference", self.reference), ("marker errors", self.marker_errors)):
            if p is not None and not Path(p).is_file():
                raise InputError(f"{what} file not found", path=p)
        return self


def _from_record(folder: Path, rec_path: Path) -> ReportInputs:
    try:
        rec = json.loads(rec_path.read_text())
        stages = rec["stages"]
        if not isinstance(stages, dict):
            raise TypeError("stages is not a table")
    except (ValueError, KeyError, TypeError, OSError) as exc:
        raise InputError(f"unreadable run record ({exc})", path=rec_path,
                         hint="rerun `imukin run`, or name the files with --model and --motion") from None
    outs = lambda st: list((stages.get(st) or {}).get("outputs") or {})  # noqa: E731
    mots = [n for n in outs("ik") if n.endswith(".mot")]
    errs = [n for n in outs("ik") if n.endswith(ERRORS_SUFFIX)]
    osims = [n for n in outs("calibration") if n.endswith(".osim")]
    if (stages.get("ik") or {}).get("status") != "done" or not mots or not osims:
        raise InputError("the run record has no finished calibration and IK stage", path=rec_path,
                         hint=f"finish the run (rerun `imukin run {rec.get('config', 'CONFIG.toml')}`)")
    cfg = rec.get("config")
    return ReportInputs(model=folder / osims[0], motion=folder / mots[0],
                        errors=folder / errs[0] if errs and (folder / errs[0]).is_file() else None,
                        run_record=rec_path, config=Path(cfg) if cfg and Path(cfg).is_file() else None)


def find_results(folder) -> ReportInputs:
    """The trial files of an ``imukin run`` (or ``imukin demo``) output folder.

    With ``imukin-run.json``: the calibration and IK stages' outputs it records. Without: the one
    ``*.mot`` that has an ``<stem>_orientationErrors.sto`` beside it (what ``imukin ik`` writes) and the one
    ``*_calibrated.osim``. A folder with neither is refused, naming what was looked for.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("results folder not found" if not folder.exists() else "not a folder", path=folder,
                         hint="give an `imukin run` output folder, or --model and --motion")
    rec = folder / RUN_RECORD
    if rec.is_file():
        return _from_record(folder, rec)
    mots = sorted(p for p in folder.glob("*.mot") if (folder / (p.stem + ERRORS_SUFFIX)).is_file())
    osims = sorted(folder.glob("*_calibrated.osim"))
    if not mots or not osims:
        raise InputError(f"holds no imukin results: no {RUN_RECORD}, and no .mot with its {ERRORS_SUFFIX} "
                         "beside it and *_calibrated.osim", path=folder,
                         hint="give an `imukin run` output folder, or name the files with --model and --motion")
    if len(mots) > 1 or len(osims) > 1:
        raise InputError(f"holds {len(mots)} IK results ({', '.join(p.name for p in mots)}) and {len(osims)} "
                         f"calibrated models ({', '.join(p.name for p in osims)}): which one?", path=folder,
                         hint="name them with --motion and --model")
    return ReportInputs(model=osims[0], motion=mots[0], errors=folder / (mots[0].stem + ERRORS_SUFFIX))
