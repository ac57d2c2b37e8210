"""Resumable stages: ``<output dir>/imukin-run.json`` records, per stage, the digests of its inputs and settings
and of the outputs it wrote; a rerun skips the stages that are complete and current.

Used by ``imukin run CONFIG.toml`` (:mod:`imukin.config`) and ``imukin opensim pipeline``
(:mod:`imukin.apps.optical`).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from imukin.errors import ConfigError
from imukin.io.files import add_interruption_hint, atomic_write_text, check_outputs, file_digest

__all__ = ["MANIFEST", "Stage", "Manifest", "file_digest", "settings_digest", "why_redo", "run_stages"]

MANIFEST = "imukin-run.json"
_MANIFEST_VERSION = 1


def settings_digest(settings: dict) -> str:
    from imukin import __version__
    text = json.dumps({"imukin": __version__, **settings}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class Stage:
    """One resumable step: what it reads, how it is set, what it writes, and how to run it (returns its lines)."""

    name: str
    inputs: list[Path]
    settings: dict
    outputs: list[Path]
    run: Callable[[], list[str]]


class Manifest:
    """``<output dir>/imukin-run.json``: per stage, the inputs' and settings' digests and the outputs written."""

    def __init__(self, odir: Path):
        self.path = odir / MANIFEST
        self.stages: dict[str, dict] = {}
        if self.path.exists():
            try:
                data = json.loads(self.path.read_text())
                if data.get("version") != _MANIFEST_VERSION or not isinstance(data.get("stages"), dict):
                    raise ValueError("unknown layout")
            except (ValueError, OSError) as exc:
                raise ConfigError(f"unreadable run record ({exc})", path=self.path,
                                  hint="delete it and rerun with --overwrite") from None
            self.stages = data["stages"]

    def ours(self) -> set[str]:
        return {name for rec in self.stages.values() for name in rec.get("outputs", {})}

    def save(self, config: Path) -> None:
        text = json.dumps({"version": _MANIFEST_VERSION, "config": str(config), "stages": self.stages}, indent=1)
        atomic_write_text(self.path, text + "\n", overwrite=True)


def why_redo(rec: dict | None, inputs: dict, settings: str, outputs: list[Path]) -> str | None:
    """None when the recorded stage is complete and current, else why it runs (again)."""
    if rec is None:
        return "not run before"
    if rec.get("status") != "done":
        return "interrupted before, redone"
    changed = [Path(p).name for p in inputs if rec.get("inputs", {}).get(p) != inputs[p]]
    if changed:
        return f"input changed ({', '.join(changed)}), redone"
    if rec.get("settings") != settings:
        return "settings changed, redone"
    missing = [p.name for p in outputs if not p.exists()]
    if missing:
        return f"output missing ({', '.join(missing)}), redone"
    return None


def run_stages(stages: list[Stage], odir: Path, record_of, *, overwrite: bool = False, rerun: str,
               what: str = "`imukin run`") -> tuple[list[str], Manifest]:
    """Run ``stages`` in order into ``odir``, skipping those complete and current (see :func:`why_redo`).

    Before any stage runs: outputs in ``odir`` that no earlier run recorded, and recorded outputs edited since,
    are refused (ConfigError naming them) unless ``overwrite`` (which also redoes every stage). ``record_of``:
    what the record names as its source (the config file, a command line); ``rerun``: the command that resumes.
    Returns the lines (per stage, ``[name] why`` and the stage's own lines) and the manifest."""
    odir.mkdir(parents=True, exist_ok=True)
    man = Manifest(odir)
    ours = man.ours()
    planned = [p for st in stages for p in st.outputs]
    if not overwrite:
        foreign = [p for p in planned if p.exists() and p.name not in ours]
        if foreign:
            raise ConfigError(f"{len(foreign)} output(s) exist in the output folder but no earlier {what} "
                              f"wrote them (not in {MANIFEST}): " + ", ".join(p.name for p in foreign), path=odir,
                              hint="move them away, choose another output folder, or pass --overwrite to replace them")
        edited = [p for st in stages for p in st.outputs if p.exists()
                  and man.stages.get(st.name, {}).get("outputs", {}).get(p.name) not in (None, file_digest(p))]
        if edited:
            raise ConfigError(f"changed since {what} wrote it: " + ", ".join(p.name for p in edited), path=odir,
                              hint="move it away to keep it, or pass --overwrite to redo its stage")
    check_outputs(planned, overwrite=True)  # announced for the interruption message
    add_interruption_hint(f"rerun `{rerun}` to resume: finished stages are kept and skipped")
    lines: list[str] = []
    for st in stages:
        inputs = {str(p.resolve()): file_digest(p) for p in st.inputs}
        sdig = settings_digest(st.settings)
        rec = man.stages.get(st.name)
        why = "--overwrite, redone" if overwrite else why_redo(rec, inputs, sdig, st.outputs)
        if why is None:
            lines.append(f"[{st.name}] skipped: inputs and settings unchanged since {rec.get('finished', '?')}")
            lines += rec.get("lines", [])
            continue
        man.stages[st.name] = {"status": "started", "inputs": inputs, "settings": sdig,
                               "outputs": {p.name: None for p in st.outputs}}
        man.save(record_of)
        got = st.run()
        man.stages[st.name] = {"status": "done", "inputs": inputs, "settings": sdig,
                               "outputs": {p.name: file_digest(p) for p in st.outputs if p.exists()},
                               "finished": time.strftime("%Y-%m-%d %H:%M:%S"), "lines": got}
        man.save(record_of)
        lines += [f"[{st.name}] {why}"] + got
    return lines, man
