"""The optical chain end to end: static trial -> gap fill -> scale (+ MarkerPlacer) -> walking trial -> gap fill
-> marker IK -> ``.mot``, marker errors, a plot of the marker error per frame and a summary.

:func:`optical_stages` builds the four resumable stages (``fill-static``, ``scale``, ``fill-trial``,
``marker-ik``; :mod:`imukin.apps.runrecord`) from OpenSim's Scale and IK setup files (or, without an IK setup,
a model, a trial and an optional IKTaskSet), every output in one folder; :func:`run_optical_pipeline` runs them
(``imukin opensim pipeline``); ``imukin run`` runs them from a ``[markers]`` section (:mod:`imukin.config`).

The tools are the ones of ``imukin opensim scale`` / ``imukin opensim ik``
(:func:`imukin.calibration.scale.run_scale_setup`, :func:`imukin.workflow.run_marker_ik_setup`), given the setup
with its marker file replaced by the filled one and its outputs moved into the output folder: the numbers are
those of running the two commands one after the other on the filled trials.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from imukin.apps.runrecord import Stage, run_stages
from imukin.errors import ConfigError, InputError

__all__ = ["FILL_METHODS", "OpticalSettings", "OpticalPlan", "OpticalRunResult", "optical_stages", "summary_lines",
           "run_optical_pipeline", "optical_summary", "plot_marker_errors"]

#: ``none`` uses the trials as they are; the others are :func:`imukin.signal.markers.fill_gaps`'s methods.
FILL_METHODS = ("auto", "spline", "pattern", "rigid", "pca", "none")


@dataclass(frozen=True)
class OpticalSettings:
    """How the chain runs.

    scale_setup / ik_setup: OpenSim ScaleTool / InverseKinematicsTool setup files (either may be None);
    model: the generic model in place of the scale setup's <model_file>, or (no scale setup) the model the IK
    runs on in place of the IK setup's; marker_set: a MarkerSet file in place of the scale setup's (or, no scale
    setup, added to the IK model); static: the static trial in place of the scale setup's marker files;
    trial: the trial in place of the IK setup's <marker_file>; mass_kg: the subject mass in place of the scale
    setup's; tasks: an IKTaskSet (or IK setup) for the IK without ``ik_setup``; time_s: the IK time range
    [s] in place of the setup's (default without a setup: the whole trial); fill: gap-filling method
    (FILL_METHODS); max_gap_frames: the spline's longest gap [frames]; segments: marker clusters (segments.toml)
    for rigid and pattern fill; fill_ends: let rigid and PCA fill gaps touching the trial's ends.
    """

    scale_setup: Path | None = None
    ik_setup: Path | None = None
    model: Path | None = None
    marker_set: Path | None = None
    static: Path | None = None
    trial: Path | None = None
    mass_kg: float | None = None
    tasks: Path | None = None
    time_s: tuple[float, float] | None = None
    fill: str = "auto"
    max_gap_frames: int = 20
    segments: Path | None = None
    fill_ends: bool = False


@dataclass
class OpticalPlan:
    """The stages and the files they write: final model (None without scaling), .mot, marker errors, plot,
    summary JSON (the marker-ik stage's record of markers, errors and limits)."""

    stages: list[Stage]
    model: Path | None
    motion: Path
    errors: Path
    plot: Path
    summary: Path
    fill_reports: dict[str, Path] = field(default_factory=dict)   # "static" / "trial" -> gaps JSON
    report: Path | None = None   # the HTML report (imukin.report), None without one


@dataclass
class OpticalRunResult:
    """What :func:`run_optical_pipeline` did: the per-stage lines, the summary dict (see :func:`optical_summary`)
    and the plan's files."""

    lines: list[str]
    summary: dict
    plan: OpticalPlan
    record: Path

    def to_dict(self) -> dict:
        return {**self.summary, "lines": self.lines, "record": str(self.record)}


# ----------------------------------------------------------------------------------------------- checks
def _file(p: Path | None, what: str) -> Path | None:
    if p is None:
        return None
    p = Path(p)
    if not p.is_file():
        raise InputError(f"{what} not found", path=p)
    return p


def _close(name: str, valid) -> str:
    from imukin.errors import close_names
    near = close_names(name, valid)
    return ", ".join(near) if near else _few(valid)


def _few(valid, shown: int = 5) -> str:
    """'none close; 41 markers: a, b, c, d, e ...' (what the file or model has, when no name is like it)."""
    valid = list(valid)
    return f"none close; {len(valid)} markers: " + ", ".join(valid[:shown]) + (" ..." if len(valid) > shown else "")


# ----------------------------------------------------------------------------------------------- stages
class _StageProgress:
    """The CLI's progress reporter with the stage's name before each phase ("marker-ik: solving"), so the
    label follows the chain (fill, scale, IK, write) instead of the one it started with."""

    def __init__(self, progress, stage: str):
        self.progress, self.stage = progress, stage

    def phase(self, text: str) -> None:
        phase = getattr(self.progress, "phase", None)
        if phase is not None:
            phase(f"{self.stage}: {text}")

    def __call__(self, done: int, total: int) -> None:
        if callable(self.progress):
            self.progress(done, total)


def _announced(stage: Stage, progress) -> Stage:
    """``stage`` whose run first names it on the progress reporter."""
    def run(inner=stage.run, rep=_StageProgress(progress, stage.name)) -> list[str]:
        rep.phase("starting")
        return inner()
    return replace(stage, run=run)


def _fill_stage(name: str, src: Path, odir: Path, s: OpticalSettings, progress=None) -> tuple[Stage, Path, Path]:
    """Fill ``src``'s gaps into ``<odir>/<stem>_filled.trc`` and report every gap in ``<stem>_gaps.json``."""
    out = odir / f"{src.stem}_filled.trc"
    rep = odir / f"{src.stem}_gaps.json"
    settings = {"method": s.fill, "max_gap_frames": s.max_gap_frames, "fill_ends": s.fill_ends,
                "segments": str(s.segments) if s.segments else None}

    def run() -> list[str]:
        from imukin.io import atomic_write_text
        from imukin.io.files import output_group
        from imukin.io.markers import read_markers, write_trc
        from imukin.signal.markers import fill_gaps, read_segments
        rep_ = _StageProgress(progress, name)
        rep_.phase(f"reading {src.name}")
        table = read_markers(src)
        segs = read_segments(s.segments, table.names) if s.segments else None
        rep_.phase(f"filling gaps ({s.fill})")
        res = fill_gaps(table.positions_m, method=s.fill, max_gap_frames=s.max_gap_frames, segments=segs,
                        rate_hz=table.rate_hz, names=table.names, fill_ends=s.fill_ends)
        fn, t = table.frame_numbers, table.time_s
        gaps = [{"marker": g.marker, "first_frame": int(fn[g.first_frame]), "last_frame": int(fn[g.last_frame]),
                 "first_time_s": float(t[g.first_frame]), "last_time_s": float(t[g.last_frame]),
                 "n_frames": g.n_frames, "method": g.method, "detail": g.detail} for g in res.gaps]
        doc = {"input": str(src), "output": str(out), "method": s.fill, "max_gap_frames": s.max_gap_frames,
               "markers": len(table.names), "frames": len(t), "rate_hz": float(table.rate_hz),
               "gaps_by_method": res.by_method, "missing_marker_frames": res.missing_frames, "gaps": gaps}
        units = table.units if table.units in ("mm", "m") else "mm"
        rep_.phase(f"writing {out.name}")
        with output_group():
            write_trc(table.with_positions(res.positions), out, units=units, overwrite=True)
            atomic_write_text(rep, json.dumps(doc, indent=1) + "\n", overwrite=True)
        lines = [f"{src.name}: {len(table.names)} markers, {len(t)} frames; {res.summary()}"]
        lines += [f"  unfilled: {g['marker']} frames {g['first_frame']}-{g['last_frame']} ({g['n_frames']}): "
                  f"{g['detail']}" for g in gaps if g["method"] == "unfilled"][:10]
        return lines + [f"filled markers -> {out}"]

    inputs = [src] + ([s.segments] if s.segments else [])
    return Stage(name, inputs, settings, [out, rep], run), out, rep


def _in(odir: Path, p: Path | None) -> Path | None:
    return None if p is None else odir / Path(p).name


def _report_stage(odir: Path, html: Path, inputs: list[Path]) -> Stage:
    """The chain's HTML report (:mod:`imukin.report`): joint angles, marker error per frame, gaps filled by
    method, scale factors, the scaled model moving in 3-D; read from the run record the stages before wrote."""
    def run() -> list[str]:
        from imukin.report import find_results, write_report   # lazy: plotly is read only for a report
        inp = find_results(odir, chain="markers")
        rec = json.loads((odir / "imukin-run.json").read_text())
        cfg = str(rec.get("config", ""))
        inp.command = cfg.split() if cfg.startswith("imukin ") else ["imukin", "run", cfg]
        return write_report(inp, html, overwrite=True).lines[:-1]   # 'report ->' is in the summary
    return Stage("report" if html.name == "report.html" else html.stem.replace("_", "-"), inputs, {"report": 1},
                 [html], run)


def optical_stages(s: OpticalSettings, odir: str | os.PathLike, *, progress=None,
                   report: str | None = None) -> OpticalPlan:
    """The stages of the chain into ``odir`` (nothing run, nothing written; ``progress``: the CLI's reporter,
    given to the IK; ``report``: the HTML report's file name in ``odir``, a last stage). Every input is checked first:
    files exist, the setups read, the fill settings are valid, and the IK's marker tasks name markers of the
    model and of the trial (closest names otherwise), so a bad input is refused before any stage runs."""
    from imukin.io.marker_setup import MarkerIKSetup, read_ik_task_set, read_marker_ik_setup
    from imukin.io.scale_setup import read_scale_setup
    from imukin.model import load_marker_set, load_osim
    odir = Path(odir)
    _StageProgress(progress, "pipeline").phase("checking the inputs (setups, models, trials)")
    if s.fill not in FILL_METHODS:
        raise ConfigError(f"fill method '{s.fill}' is not one of {', '.join(FILL_METHODS)}")
    if isinstance(s.max_gap_frames, bool) or not isinstance(s.max_gap_frames, int) or s.max_gap_frames < 0:
        raise ConfigError(f"max_gap_frames = {s.max_gap_frames!r} must be a whole number of frames >= 0")
    if s.fill in ("rigid", "pattern") and s.segments is None:
        raise ConfigError(f"fill method '{s.fill}' needs segments (clusters of markers on one segment)",
                          hint="give --segments SEGMENTS.toml ([markers] segments; docs/markers.md)")
    _file(s.segments, "segments file")
    if s.scale_setup is None and s.ik_setup is None and s.trial is None:
        raise ConfigError("nothing to run: give a scale setup, an IK setup, or a trial and a model")
    if s.scale_setup is None and (s.static is not None or s.mass_kg is not None):
        raise ConfigError("a static trial or a subject mass needs a scale setup (its measurements and "
                          "MarkerPlacer tasks)", hint="give the ScaleTool setup ([markers] scale_setup, --scale)")
    stages: list[Stage] = []
    reports: dict[str, Path] = {}
    fill = s.fill != "none"

    # ---- scale
    final_model: Path | None = None
    ik_model_path: Path | None = None
    ik_model = None   # a Model object when the IK model is the given one with a MarkerSet added
    if s.scale_setup is not None:
        sc_setup = read_scale_setup(_file(s.scale_setup, "scale setup file"))
        gm = replace(sc_setup, model_file=_file(s.model, "model file") or sc_setup.model_file,
                     marker_set_file=_file(s.marker_set, "marker set file") or sc_setup.marker_set_file)
        if s.mass_kg is not None:
            if not (s.mass_kg > 0 and np.isfinite(s.mass_kg)):
                raise ConfigError(f"mass_kg = {s.mass_kg!r} must be a positive mass [kg]")
            gm = replace(gm, mass_kg=float(s.mass_kg))
        if gm.model_file is None:
            raise ConfigError("GenericModelMaker: <model_file> is not set", path=sc_setup.path)
        _file(gm.model_file, "model file")
        _file(gm.marker_set_file, "marker set file")
        sc, pl = gm.scaler, gm.placer
        run_scaler, run_placer = sc is not None and sc.apply, pl is not None and pl.apply
        statics = {}
        for part, use in (("scaler", run_scaler), ("placer", run_placer)):
            if not use:
                continue
            mf = s.static or (sc.marker_file if part == "scaler" else pl.marker_file)
            if mf is None:
                raise ConfigError(f"{'ModelScaler' if part == 'scaler' else 'MarkerPlacer'}: <marker_file> is not "
                                  "set", path=sc_setup.path, hint="give the static trial ([markers] static)")
            statics[part] = _file(Path(mf), "static trial")
        filled = {}
        for k, src in enumerate(dict.fromkeys(statics.values())):
            if fill:
                st, out, rep = _fill_stage("fill-static" if k == 0 else f"fill-static-{k + 1}", src, odir, s,
                                            progress)
                stages.append(st)
                reports["static" if k == 0 else f"static-{k + 1}"] = rep
                filled[src] = out
            else:
                filled[src] = src
        name = gm.name or Path(gm.model_file).stem
        if run_placer and pl.output_model_file:
            final_model = odir / Path(pl.output_model_file).name
        elif run_scaler and sc.output_model_file:
            final_model = odir / Path(sc.output_model_file).name
        else:
            final_model = odir / f"{name}_scaled.osim"
        if sc is not None:
            sc = replace(sc, marker_file=filled.get(statics.get("scaler"), sc.marker_file),
                         output_model_file=_in(odir, sc.output_model_file),
                         output_scale_file=_in(odir, sc.output_scale_file))
        if pl is not None:
            pl = replace(pl, marker_file=filled.get(statics.get("placer"), pl.marker_file),
                         output_model_file=_in(odir, pl.output_model_file),
                         output_motion_file=_in(odir, pl.output_motion_file),
                         output_marker_file=_in(odir, pl.output_marker_file))
        run_setup = replace(gm, scaler=sc, placer=pl)
        outs = [p for p in ((sc.output_model_file, sc.output_scale_file) if run_scaler else ())
                + ((pl.output_model_file, pl.output_motion_file, pl.output_marker_file) if run_placer else ())
                if p is not None]
        outs = list(dict.fromkeys(outs + [final_model]))
        files = [sc_setup.path, gm.model_file] + ([gm.marker_set_file] if gm.marker_set_file else [])
        if pl is not None and run_placer and pl.coordinate_file is not None:
            files.append(_file(pl.coordinate_file, "MarkerPlacer coordinate file"))
        scale_inputs = files + list(dict.fromkeys(filled[v] for v in statics.values()))

        def do_scale(setup=run_setup, out=final_model) -> list[str]:
            from imukin.calibration.scale import run_scale_setup
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")   # the warnings come back in the result and go into the lines
                res = run_scale_setup(setup, out, overwrite=True, progress=_StageProgress(progress, "scale"))
            return [f"warning: {w}" for w in res.warnings] + res.summary().splitlines()

        stages.append(Stage("scale", scale_inputs, {"mass_kg": gm.mass_kg}, outs, do_scale))
        ik_model_path = final_model
        generic = load_osim(gm.model_file)
        if gm.marker_set_file is not None:
            generic = load_marker_set(gm.marker_set_file, generic)
        model_markers = generic.marker_names

    # ---- IK setup
    if s.ik_setup is not None:
        ik_setup = read_marker_ik_setup(_file(s.ik_setup, "IK setup file"))
    else:
        if s.trial is None:
            raise ConfigError("no IK setup and no trial: give the IK setup (--ik, [markers] ik_setup) or the trial "
                              "([markers] trial) and the model")
        mt, ct = read_ik_task_set(_file(s.tasks, "task set file")) if s.tasks else ([], [])
        stem = Path(s.trial).stem
        ik_setup = MarkerIKSetup(path=Path(s.tasks or s.trial), name=stem, model_file=None, marker_file=None,
                                 coordinate_file=None, output_motion_file=odir / f"{stem}_ik.mot",
                                 results_directory=odir, marker_tasks=mt, coordinate_tasks=ct)
    if s.time_s is not None:
        t0, t1 = (float(x) for x in s.time_s)
        if not t0 <= t1:
            raise ConfigError(f"time range {t0:g}-{t1:g} s: the end is before the start")
        ik_setup = replace(ik_setup, time_range=(t0, t1))
    if ik_setup.coordinate_file is not None:
        _file(ik_setup.coordinate_file, "IK coordinate file")
    trial = _file(Path(s.trial) if s.trial else ik_setup.marker_file, "trial marker file")
    if trial is None:
        raise ConfigError("<marker_file> is empty", path=ik_setup.path, hint="give the trial ([markers] trial)")
    if ik_model_path is None:
        mp = s.model or ik_setup.model_file
        if mp is None:
            raise ConfigError("no model for the IK: <model_file> is empty", path=ik_setup.path,
                              hint="give the model ([markers] model) or a scale setup")
        ik_model_path = _file(Path(mp), "model file")
        m = load_osim(ik_model_path)
        if s.marker_set is not None:
            m = load_marker_set(_file(s.marker_set, "marker set file"), m)
            ik_model = m
        model_markers = m.marker_names
    from imukin.io.markers import read_markers
    trial_table = read_markers(trial)
    trial_names, tt = list(trial_table.names), trial_table.time_s
    t0, t1 = ik_setup.time_range
    if t0 > tt[-1] + 1e-9 or t1 < tt[0] - 1e-9:
        raise ConfigError(f"time range {t0:g}-{t1:g} s is outside the trial {trial.name} ({tt[0]:.3f}-{tt[-1]:.3f} s)",
                          path=ik_setup.path if s.time_s is None else None,
                          hint="fix <time_range> ([markers] time_s)")
    for t in ik_setup.marker_tasks:
        if t.apply and t.name not in model_markers:
            raise ConfigError(f"marker task '{t.name}' names no marker of the model (closest in the model: "
                              f"{_close(t.name, model_markers)}; in {trial.name}: {_close(t.name, trial_names)})",
                              path=ik_setup.path, line=t.line)
    if fill:
        st, trial_used, rep = _fill_stage("fill-trial", trial, odir, s, progress)
        stages.append(st)
        reports["trial"] = rep
    else:
        trial_used = trial
    mot = odir / (Path(ik_setup.output_motion_file).name if ik_setup.output_motion_file
                  else f"{ik_setup.name}_ik.mot")
    run_ik = replace(ik_setup, marker_file=trial_used, output_motion_file=mot, results_directory=odir,
                     report_errors=True)
    errors = run_ik.errors_file
    plot = odir / f"{ik_setup.name}_ik_marker_errors.png"
    summary = odir / f"{ik_setup.name}_pipeline_summary.json"
    ik_outs = [mot, errors] + ([run_ik.locations_file] if run_ik.report_marker_locations else []) + [plot, summary]
    ik_inputs = ([s.ik_setup] if s.ik_setup else []) + ([s.tasks] if s.tasks else []) + [ik_model_path, trial_used] \
        + ([s.marker_set] if ik_model is not None else []) \
        + ([ik_setup.coordinate_file] if ik_setup.coordinate_file is not None else [])

    def do_ik() -> list[str]:
        from imukin.io import atomic_write_text
        from imukin.io.files import output_group
        from imukin.workflow import run_marker_ik_setup
        with output_group():
            out = run_marker_ik_setup(run_ik, ik_model if ik_model is not None else ik_model_path, odir,
                                      overwrite=True, progress=_StageProgress(progress, "marker-ik"))
            res = out.result
            _StageProgress(progress, "marker-ik").phase("writing the error plot and summary")
            plot_marker_errors(res.time_s, res.rms_m, res.max_m, plot, title=f"{ik_setup.name}: marker error")
            doc = {"markers": list(res.marker_names), "frames": res.n_frames,
                   "time_s": [float(res.time_s[0]), float(res.time_s[-1])],
                   "marker_error_rms_m": _nan(np.nanmean(res.rms_m) if np.isfinite(res.rms_m).any() else np.nan),
                   "marker_error_max_m": _nan(np.nanmax(res.max_m) if np.isfinite(res.max_m).any() else np.nan),
                   "at_limits": dict(res.at_limits), "unobserved": list(res.unobserved), "frames_per_s": out.fps}
            atomic_write_text(summary, json.dumps(doc, indent=1) + "\n", overwrite=True)
        return out.lines + [f"joint angles -> {mot}", f"marker errors -> {errors}", f"marker error plot -> {plot}"]

    iset = {"time_range": [float(x) for x in run_ik.time_range], "mot": mot.name}
    stages.append(Stage("marker-ik", ik_inputs, iset, ik_outs, do_ik))
    html = None
    if report is not None:
        html = odir / report
        made = [p for st in stages for p in st.outputs if p.suffix in (".mot", ".sto", ".json", ".xml")
                or p == final_model]
        stages.append(_report_stage(odir, html, [ik_model_path] + made))
    seen: dict[str, str] = {}
    for st in stages:   # two stages writing one file would overwrite each other's output
        for p in st.outputs:
            if seen.setdefault(p.name, st.name) != st.name:
                raise ConfigError(f"stages {seen[p.name]} and {st.name} would both write {p.name} in {odir}",
                                  hint="give the trials (or the setups' output files) different names")
    return OpticalPlan([_announced(st, progress) for st in stages], final_model, mot, errors, plot, summary, reports,
                       html)


def _nan(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def plot_marker_errors(time_s: np.ndarray, rms_m: np.ndarray, max_m: np.ndarray, path, *, title: str = "") -> Path:
    """PNG of the marker error per frame: RMS and max over the present markers [mm] against time [s]."""
    from matplotlib.figure import Figure

    from imukin.io import atomic_write
    fig = Figure(figsize=(8, 3.5), dpi=100)
    ax = fig.add_subplot()
    ax.plot(time_s, 1e3 * np.asarray(rms_m), lw=1.5, label="RMS")
    ax.plot(time_s, 1e3 * np.asarray(max_m), lw=1.0, ls="--", label="max")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("marker error [mm]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"), overwrite=True)


def optical_summary(plan: OpticalPlan) -> dict:
    """The chain's results from the files it wrote (so a resumed run reports the same): model, motion, errors,
    plot; markers used; gaps by method per filled trial; marker error RMS (mean over frames) and max [m];
    coordinates at a limit of their range (frames)."""
    ik = json.loads(plan.summary.read_text())
    gaps = {}
    for k, rep in plan.fill_reports.items():
        d = json.loads(rep.read_text())
        gaps[k] = {"file": d["input"], "filled_file": d["output"], "gaps": len(d["gaps"]),
                   "by_method": d["gaps_by_method"], "missing_marker_frames": d["missing_marker_frames"]}
    return {"model": str(plan.model) if plan.model else None, "motion": str(plan.motion),
            "marker_errors": str(plan.errors), "plot": str(plan.plot), "summary": str(plan.summary),
            "markers_used": ik["markers"], "frames": ik["frames"], "gaps": gaps,
            "marker_error_rms_m": ik["marker_error_rms_m"], "marker_error_max_m": ik["marker_error_max_m"],
            "at_limits": ik["at_limits"], "unobserved": ik["unobserved"],
            "report": str(plan.report) if plan.report else None}


def summary_lines(sm: dict) -> list[str]:
    """The summary as text lines (markers, gaps by method, marker error, limits, files)."""
    lines = [f"summary: {len(sm['markers_used'])} markers used in the IK, {sm['frames']} frames"]
    for k, g in sm["gaps"].items():
        by = ", ".join(f"{m} {n}" for m, n in g["by_method"].items() if m != "unfilled" and n) or "none"
        lines.append(f"  {k}: {Path(g['file']).name}: {g['gaps']} gap(s); filled {by}; unfilled "
                     f"{g['by_method'].get('unfilled', 0)} ({g['missing_marker_frames']} marker-frames missing)")
    if not sm["gaps"]:
        lines.append("  gaps: not filled (fill none)")
    rms, mx = sm["marker_error_rms_m"], sm["marker_error_max_m"]
    lines.append(f"  marker error RMS {1e3 * rms:.2f} mm (mean over frames), max {1e3 * mx:.2f} mm"
                 if rms is not None and mx is not None else "  marker error: no marker present")
    lines.append("  coordinates at a limit of their range: " + (", ".join(
        f"{c} ({n} frame{'s' if n != 1 else ''})" for c, n in sm["at_limits"].items()) or "none"))
    if sm["model"]:
        lines.append(f"scaled model -> {sm['model']}")
    lines += [f"joint angles -> {sm['motion']}", f"marker errors -> {sm['marker_errors']}",
              f"marker error plot -> {sm['plot']}"]
    if sm.get("report"):
        lines.append(f"report -> {sm['report']}")
    return lines


def run_optical_pipeline(settings: OpticalSettings, output_dir, *, overwrite: bool = False,
                         rerun: str | None = None, progress=None, report: bool = True) -> OpticalRunResult:
    """``imukin opensim pipeline``: build the stages (all inputs checked), run them resumably into
    ``output_dir`` (``imukin-run.json``), and summarise; ``report``: also ``report.html`` (docs/report.md)."""
    odir = Path(output_dir)
    if odir.exists() and not odir.is_dir():
        raise ConfigError("the output folder is a file", path=odir)
    plan = optical_stages(settings, odir, progress=progress, report="report.html" if report else None)
    cmd = rerun or f"imukin opensim pipeline ... -o {odir}"
    lines, man = run_stages(plan.stages, odir, cmd, overwrite=overwrite, rerun=cmd,
                            what="`imukin opensim pipeline`")
    sm = optical_summary(plan)
    return OpticalRunResult(lines + summary_lines(sm) + [f"run record -> {man.path}"], sm, plan, man.path)
