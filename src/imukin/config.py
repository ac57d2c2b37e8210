"""``imukin run CONFIG.toml``: the whole pipeline from one TOML file.

Schema (paths relative to the TOML file; every key is checked, unknown keys are errors)::

    [trial]
    model = "model.osim"                # OpenSim model (uncalibrated)
    orientations = "orientations.sto"   # .sto, Xsens .txt/folder, APDM/imukin .csv
    mapping = "myIMUMappings.xml"       # OpenSense reader settings: a raw Xsens trial (orientations = its
                                        # folder, default the XML's data_folder) or APDM trial (= its .csv)
    rate_hz = 100                       # only for files without a rate

    [calibration]
    base_imu = "pelvis_imu"             # omit for no heading correction
    base_heading = "z"                  # x, -x, y, -y, z, -z
    sensor_to_opensim_deg = [-90, 0, 0] # space-fixed X-Y-Z, degrees
    static_window_s = [0.0, 1.0]        # omit: first sample (OpenSense)
    heading = "horizontal"              # or "opensense"
    refine_heading = true
    refine = "movement"                 # sensor mountings refined on the movement, or "none" (docs/calibration.md)
    refine_window_s = [2.0, 12.0]       # omit: the movement after the static window

    [fusion]                            # only for raw acc/gyr/(mag) input: fuse first
    method = "vqf"                      # vqf, vqf-offline, imukin, imukin-offline, madgwick, mahony, ekf, ...
    cutoff_hz = 20                      # optional zero-phase low-pass of the raw signals
    use_mag = true
    params = { tauAcc = 3.0 }           # the method's parameters (checked by name)

    [ik]
    time_s = [0.0, 10.0]                # omit: whole trial
    method = "exact"                    # or "opensense" (OpenSense's IPOPT path), "euler", "riemannian", "generalized"

    [markers]                           # the optical chain (imukin.apps.optical); with [trial] both run
    scale_setup = "Setup_Scale.xml"     # OpenSim ScaleTool setup (omit: no scaling, IK on the given model)
    ik_setup = "Setup_IK.xml"           # OpenSim InverseKinematicsTool setup (or: trial, model, tasks)
    model = "generic.osim"              # in place of the scale setup's model (no scale setup: the IK model)
    marker_set = "MarkerSet.xml"        # in place of the scale setup's marker set
    static = "static.trc"               # in place of the scale setup's static trial
    trial = "walk.trc"                  # in place of the IK setup's marker file
    mass_kg = 72.6                      # in place of the scale setup's subject mass
    tasks = "IK_Tasks.xml"              # IKTaskSet without ik_setup (default: every model marker, weight 1)
    time_s = [0.4, 1.6]                 # IK time range (default: the setup's, else the whole trial)
    fill = "auto"                       # gap filling: auto, spline, pattern, rigid, pca, none
    max_gap_frames = 20                 # longest gap the spline fills [frames]
    segments = "segments.toml"          # marker clusters for rigid / pattern fill
    fill_ends = false                   # rigid / PCA may fill gaps touching a trial's ends

    [output]
    dir = "results"                     # created; a rerun resumes (imukin-run.json), see run_config
"""

from __future__ import annotations

import difflib
import re
import tomllib
from pathlib import Path

from imukin.apps.runrecord import MANIFEST, Stage, run_stages
from imukin.errors import ConfigError, InputError
from imukin.rotation import check_angle_unit

__all__ = ["SCHEMA", "MANIFEST", "calibration_kwargs", "check_config", "load_config", "run_config"]

SCHEMA = {
    "trial": {"model": str, "orientations": str, "mapping": str, "rate_hz": (int, float)},
    "calibration": {"base_imu": str, "base_heading": str, "sensor_to_opensim_deg": list, "static_window_s": list,
                    "heading": str, "refine_heading": bool, "per_sensor_heading": bool, "refine": str,
                    "refine_window_s": list},
    "fusion": {"method": str, "params": dict, "cutoff_hz": (int, float), "use_mag": bool},
    "ik": {"time_s": list, "method": str},
    "markers": {"scale_setup": str, "ik_setup": str, "model": str, "marker_set": str, "static": str, "trial": str,
                "mass_kg": (int, float), "tasks": str, "time_s": list, "fill": str, "max_gap_frames": int,
                "segments": str, "fill_ends": bool},
    "output": {"dir": str},
}
_STRINGS = re.compile(r'"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'')
REQUIRED = {"trial": ("model",)}
#: [calibration] base_heading: the base IMU's axis that points along its body's heading (any case)
BASE_HEADINGS = ("x", "-x", "y", "-y", "z", "-z")
#: [calibration] heading: how the heading angle is measured (imukin.calibration.CalibrationSettings)
HEADING_METHODS = ("horizontal", "opensense")
#: [calibration] refine: the sensor mountings refined on the movement, or not (docs/calibration.md)
REFINE_MODES = ("movement", "none")


def load_config(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError("configuration file not found", path=path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot be read ({exc.strerror})", path=path) from None
    try:
        text = data.decode("utf-8")  # TOML files are UTF-8 by definition
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r})", path=path,
                          line=data.count(b"\n", 0, exc.start) + 1,
                          hint="TOML files must be UTF-8; save the file as UTF-8") from None
    text = text.removeprefix("\ufeff")
    for i, line in enumerate(text.splitlines(), start=1):
        # tomllib takes quadratic time on keys of thousands of dotted parts; imukin's keys have at most 3
        bare = _STRINGS.sub('""', line)  # dots in quoted values (paths) do not count
        if bare.count(".") > 32 + bare.count("="):  # + one float's dot per value
            raise ConfigError(f"a key of {bare.count('.') + 1} dotted parts; imukin's keys have at most 3",
                              path=path, line=i, hint=f"sections and keys: {', '.join(SCHEMA)}")
    try:
        cfg = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"at line (\d+)", str(exc))
        raise ConfigError(f"not valid TOML ({exc})", path=path, line=int(m.group(1)) if m else None) from None
    except RecursionError:
        raise ConfigError("not valid TOML (arrays or tables nested too deep)", path=path) from None
    return check_config(cfg, path, text)


def check_config(cfg: dict, path, text: str | None = None) -> dict:
    """Check a parsed ``imukin run`` configuration (sections, keys, types, ranges, required keys) as
    :func:`load_config` does; errors name ``path``. Returns ``cfg`` with ``_base`` (``path``'s folder) set.
    ``text``: the TOML text, for line numbers in the errors (none without it).
    ``imukin batch`` checks each trial of a study through it."""
    path = Path(path)
    for sec, body in cfg.items():
        if sec not in SCHEMA:
            raise ConfigError(f"unknown section [{sec}]", path=path, hint=f"sections: {', '.join(SCHEMA)}")
        if not isinstance(body, dict):
            raise ConfigError(f"'{sec}' must be a [section]", path=path)
        for k, v in body.items():
            if k not in SCHEMA[sec]:
                raise ConfigError(f"unknown key '{k}' in [{sec}]", path=path, hint=f"keys: {', '.join(SCHEMA[sec])}")
            if not isinstance(v, SCHEMA[sec][k]) or (isinstance(v, bool) and SCHEMA[sec][k] is not bool):
                raise ConfigError(f"[{sec}] {k} = {v!r} has the wrong type", path=path)
    for sec, body in cfg.items():
        for k, v in body.items():
            nums = [x for x in (v if isinstance(v, list) else [v]) if isinstance(x, float)]
            if any(x != x or x in (float("inf"), float("-inf")) for x in nums):
                raise ConfigError(f"[{sec}] {k} = {v!r}: numbers must be finite", path=path)
            if k in ("rate_hz", "cutoff_hz") and not isinstance(v, bool) and v <= 0:
                raise ConfigError(f"[{sec}] {k} = {v!r} must be a positive number of Hz", path=path)
    if "markers" not in cfg or "trial" in cfg:   # [markers] alone: the optical chain only, no IMU stages
        for sec, keys in REQUIRED.items():
            for k in keys:
                if k not in cfg.get(sec, {}):
                    raise ConfigError(f"[{sec}] {k} is required", path=path,
                                      hint="or give a [markers] section alone for the optical chain")
    elif any(sec in cfg for sec in ("calibration", "fusion", "ik")):
        sec = next(sec for sec in ("calibration", "fusion", "ik") if sec in cfg)
        raise ConfigError(f"[{sec}] is for the IMU stages, which need [trial]; the marker IK's settings go in "
                          "[markers] (time_s, tasks)", path=path)
    mk = cfg.get("markers")
    if mk is not None:
        if "ik_setup" not in mk and "trial" not in mk:
            raise ConfigError("[markers] needs ik_setup, or trial (with model or scale_setup)", path=path)
        if "fill" in mk and mk["fill"] not in ("auto", "spline", "pattern", "rigid", "pca", "none"):
            raise ConfigError(f"[markers] fill = {mk['fill']!r} must be one of auto, spline, pattern, rigid, pca, none",
                              path=path)
        if mk.get("max_gap_frames", 0) < 0:
            raise ConfigError(f"[markers] max_gap_frames = {mk['max_gap_frames']} must be 0 or more frames", path=path)
        if "mass_kg" in mk and not mk["mass_kg"] > 0:
            raise ConfigError(f"[markers] mass_kg = {mk['mass_kg']!r} must be a positive mass [kg]", path=path)
    for sec, k, n in (("calibration", "sensor_to_opensim_deg", 3), ("calibration", "static_window_s", 2),
                      ("calibration", "refine_window_s", 2), ("ik", "time_s", 2), ("markers", "time_s", 2)):
        v = cfg.get(sec, {}).get(k)
        if v is not None and (len(v) != n or not all(isinstance(x, (int, float)) for x in v)):
            raise ConfigError(f"[{sec}] {k} must be {n} numbers", path=path)
    if "trial" in cfg and "orientations" not in cfg["trial"] and "mapping" not in cfg["trial"]:
        raise ConfigError("[trial] orientations is required (or mapping, for a raw Xsens trial)", path=path)
    # the calibration's enumerated settings (imukin.calibration.CalibrationSettings and native_calibrate check
    # them too, but only when the calibration runs: after the fusion, or on every worker of a batch)
    for key, allowed, fold in (("base_heading", BASE_HEADINGS, str.lower), ("heading", HEADING_METHODS, None),
                               ("refine", REFINE_MODES, None)):
        _check_choice(cfg, "calibration", key, allowed, path, text, fold=fold, quoted=True)
    ref = cfg.get("calibration", {}).get("refine")
    rw = cfg.get("calibration", {}).get("refine_window_s")
    if rw is not None and not rw[0] < rw[1]:
        raise ConfigError(f"[calibration] refine_window_s = {rw!r}: t0 must be before t1 [s]", path=path,
                          line=_key_line(text, "refine_window_s", "calibration"))
    if rw is not None and ref == "none":
        raise ConfigError("[calibration] refine_window_s is set but refine = \"none\"", path=path,
                          line=_key_line(text, "refine_window_s", "calibration"), hint="drop one of them")
    # settings that would otherwise fail only in their stage, after the earlier stages had written their files
    from imukin.methods import FUSION_METHODS, IK_ESTIMATORS as IK_METHODS
    for sec, key, allowed in (("ik", "method", (*IK_METHODS, "opensense")), ("fusion", "method", FUSION_METHODS)):
        _check_choice(cfg, sec, key, allowed, path, text)
    for sec, key in (("ik", "time_s"), ("calibration", "static_window_s"), ("markers", "time_s")):
        v = cfg.get(sec, {}).get(key)
        if v is not None and not v[0] < v[1]:
            raise ConfigError(f"[{sec}] {key} = {v!r}: t0 must be before t1 [s]", path=path,
                              line=_key_line(text, key, sec))
    so = cfg.get("calibration", {}).get("sensor_to_opensim_deg")
    if so is not None:
        check_angle_unit(so, "deg", what="[calibration] sensor_to_opensim_deg", path=path)
    cfg["_base"] = path.parent
    return cfg


def _check_choice(cfg: dict, sec: str, key: str, allowed, path, text, fold=None, quoted: bool = False) -> None:
    """``[sec] key`` is one of ``allowed`` (after ``fold``), else a ConfigError with its line and the closest."""
    v = cfg.get(sec, {}).get(key)
    if v is None or (fold(v) if fold else v) in allowed:
        return
    near = difflib.get_close_matches(v, allowed, n=1)
    raise ConfigError(f"[{sec}] {key} = {v!r} is not one of {', '.join(map(repr, allowed) if quoted else allowed)}",
                      path=path, line=_key_line(text, key, sec), hint=f"did you mean {near[0]!r}?" if near else None)


def _key_line(text: str | None, key: str, section: str | None = None) -> int | None:
    """1-based line of the first ``key =`` in the TOML text (in ``[section]`` when given) for the error message;
    None without text."""
    if text is None:
        return None
    current = None
    for i, line in enumerate(text.splitlines(), start=1):
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            current = m.group(1).strip()
        elif (section is None or current == section) and re.match(rf"\s*{re.escape(key)}\s*=", line):
            return i
    return None


def _mapped_trial_names(tr, rel) -> tuple[Path, Path | None, str]:
    """[trial] mapping: (mapping file, data file or folder, the orientations stem OpenSense would name)."""
    from imukin.io import read_xsens_mapping
    from imukin.workflow import mapping_kind
    mp = rel(tr["mapping"])
    if not mp.is_file():
        raise InputError("mapping file not found", path=mp)
    data = rel(tr["orientations"]) if "orientations" in tr else None
    if mapping_kind(mp) == "xsens":
        prefix = read_xsens_mapping(mp).trial_prefix
        stem = prefix + ("orientations" if prefix.endswith(("_", "-")) else "_orientations")
    else:
        if data is None:
            raise ConfigError("[trial] mapping is an APDM mapping and names no data file",
                              path=mp, hint="give the APDM .csv as [trial] orientations")
        stem = Path(data).stem + "_orientations"
    return mp, data, stem


def _run_mapped_trial(mp, data, rate_hz, fu, out: Path) -> list[str]:
    """Read the raw trial through the OpenSense mapping (sensors named as in the model), fuse it when
    [fusion] is given, and write the orientations to ``out`` (OpenSense's name)."""
    from imukin.io import write_sto
    from imukin.workflow import fuse_table, read_mapped_trial
    table = read_mapped_trial(mp, data, rate_hz)
    lines = [f"{len(table.names)} sensors read through {mp.name}: {', '.join(table.names)}"]
    if table.source.get("unmapped"):
        lines.append(f"sensors in the file but not in the mapping, not used: {', '.join(table.source['unmapped'])}")
    if fu is not None:
        table, fl = fuse_table(table, fu.get("method", "vqf"), fu.get("params"), cutoff_hz=fu.get("cutoff_hz"),
                               use_mag=fu.get("use_mag", True))
        lines += fl
    write_sto(table, out, overwrite=True)
    lines.append(f"orientations -> {out}")
    return lines


def _markers_settings(mk: dict, rel):
    """[markers] as :class:`imukin.apps.optical.OpticalSettings` (paths relative to the TOML file)."""
    from imukin.apps.optical import OpticalSettings
    p = lambda k: rel(mk[k]) if k in mk else None  # noqa: E731
    return OpticalSettings(scale_setup=p("scale_setup"), ik_setup=p("ik_setup"), model=p("model"),
                           marker_set=p("marker_set"), static=p("static"), trial=p("trial"),
                           mass_kg=mk.get("mass_kg"), tasks=p("tasks"),
                           time_s=tuple(mk["time_s"]) if "time_s" in mk else None, fill=mk.get("fill", "auto"),
                           max_gap_frames=mk.get("max_gap_frames", 20), segments=p("segments"),
                           fill_ends=mk.get("fill_ends", False))


def calibration_kwargs(cal: dict, rate_hz, six_d: bool, raw=None) -> dict:
    """[calibration] as keyword arguments of :func:`imukin.workflow.native_calibrate` (``imukin run`` and
    ``imukin batch`` calibrate alike). ``six_d``: fused without magnetometers (per-sensor heading default);
    ``raw``: the raw recording fused here (a 6D fusion's accelerometers give the headings across 3-DOF joints)."""
    per_sensor = cal.get("per_sensor_heading", six_d)
    return {"base_imu": cal.get("base_imu"), "base_heading": cal.get("base_heading", "z"),
            "sensor_to_opensim_deg": tuple(cal.get("sensor_to_opensim_deg", (0, 0, 0))),
            "static_window_s": cal.get("static_window_s"), "heading": cal.get("heading", "horizontal"),
            "refine": cal.get("refine_heading", True), "rate_hz": rate_hz,
            "per_sensor_heading": cal.get("per_sensor_heading", six_d), "refine_mountings_mode": cal.get("refine"),
            "refine_window_s": cal.get("refine_window_s"),
            "raw_path": str(raw) if (six_d and raw is not None and per_sensor) else None}


def _imu_stages(cfg: dict, rel, odir: Path) -> tuple[list[Stage], Path, Path]:
    """The IMU stages of [trial] (read, fusion, calibration, ik), the calibrated model and the .mot."""
    # lazy: the config is checked before the numba stages load
    from imukin.workflow import native_calibrate, native_ik, native_ik_paths
    tr, cal, ik = cfg["trial"], cfg.get("calibration", {}), cfg.get("ik", {})
    mapped = _mapped_trial_names(tr, rel) if "mapping" in tr else None
    model = rel(tr["model"])
    if not model.is_file():
        raise InputError("model file not found", path=model)
    rate = tr.get("rate_hz")
    fu = cfg.get("fusion")
    six_d = fu is not None and not fu.get("use_mag", True)
    calibrated = odir / f"{model.stem}_calibrated.osim"
    stages: list[Stage] = []
    if mapped is not None:
        mp, data, stem = mapped
        orient = odir / f"{stem}.sto"
        mset = {"mapping": str(mp), "rate_hz": rate, "fusion": fu}
        stages.append(Stage("read", [mp] + ([data] if data is not None else []), mset, [orient],
                            lambda fu=fu: _run_mapped_trial(mp, data, rate, fu, orient)))  # fu bound now: reset below
        fu = None  # fused by the read stage, if asked
        raw = orient
    else:
        stem = Path(tr["orientations"]).stem
        raw = rel(tr["orientations"])
        if not raw.exists():
            raise InputError("orientation file not found", path=raw)
        orient = odir / f"{stem}_orientations.sto" if fu is not None else raw
    mot, err = native_ik_paths(odir / f"ik_{stem}.mot")
    if fu is not None:
        from imukin.workflow import fuse_file
        fset = {"method": fu.get("method", "vqf"), "params": fu.get("params"), "rate_hz": rate,
                "cutoff_hz": fu.get("cutoff_hz"), "use_mag": fu.get("use_mag", True)}
        stages.append(Stage("fusion", [raw], fset, [orient], lambda: fuse_file(
            raw, orient, method=fset["method"], params=fset["params"], rate_hz=rate, cutoff_hz=fset["cutoff_hz"],
            use_mag=fset["use_mag"], overwrite=True).lines))
    cset = calibration_kwargs(cal, rate, six_d, raw if fu is not None else None)

    def do_calibrate():
        c = native_calibrate(model, orient, calibrated, overwrite=True, **cset)
        return c.lines + (c.refinement.report_lines() if c.refinement else [])
    stages.append(Stage("calibration", [model, orient], cset, [calibrated], do_calibrate))
    kset = {"time_s": ik.get("time_s"), "method": ik.get("method", "exact"), "rate_hz": rate}
    stages.append(Stage("ik", [calibrated, orient], kset, [mot, err], lambda: native_ik(
        calibrated, orient, mot, time_s=kset["time_s"], overwrite=True, rate_hz=rate, method=kset["method"]).lines))
    return stages, calibrated, mot


def _report_stage(calibrated: Path, mot: Path, odir: Path, config: Path) -> tuple[Stage, Path]:
    """The report of the [trial] stages: ``<output dir>/report.html`` (:mod:`imukin.report`)."""
    html = odir / "report.html"
    err = mot.with_name(mot.stem + "_orientationErrors.sto")
    return Stage("report", [calibrated, mot], {"report": 1}, [html],
                 lambda: _write_report(calibrated, mot, err, odir / MANIFEST, config, html)), html


def _write_report(model: Path, mot: Path, err: Path, record: Path, config: Path, html: Path) -> list[str]:
    from imukin.report import ReportInputs, write_report   # lazy: plotly is read only when a report is written
    inp = ReportInputs(model=model, motion=mot, errors=err if err.is_file() else None, run_record=record,
                       config=config.resolve(), command=["imukin", "run", str(config)])
    return write_report(inp, html, overwrite=True).lines[:-1]


def run_config(path, *, overwrite: bool = False, report: bool = True) -> list[str]:
    """``imukin run CONFIG.toml``: fusion (if asked), calibration, IK ([trial]) and the optical chain ([markers]:
    fill, scale, fill, marker IK; :mod:`imukin.apps.optical`), and (``report``) the HTML reports
    ``<output dir>/report.html`` (:mod:`imukin.report`; with both [trial] and [markers], the optical chain's is
    ``markers_report.html``); resumable.

    ``<output dir>/imukin-run.json`` records each finished stage (digests of its inputs and
    settings, and of the outputs it wrote). A rerun skips the stages whose inputs, settings and
    outputs are unchanged and redoes the others (an interrupted stage, a changed input or
    setting, a deleted output); ``overwrite`` redoes every stage. Files in the folder that no
    earlier run wrote, and outputs edited since, are never replaced without ``overwrite``.
    """
    cfg = load_config(path)
    base = cfg["_base"]
    rel = lambda p: Path(p) if Path(p).is_absolute() else base / p  # noqa: E731
    odir = rel(cfg.get("output", {}).get("dir", "results"))
    if odir.exists() and not odir.is_dir():
        raise ConfigError("[output] dir is not a folder", path=odir)
    stages: list[Stage] = []
    tail: list[str] = []
    if "trial" in cfg:
        imu, calibrated, mot = _imu_stages(cfg, rel, odir)
        stages += imu
        tail += [f"calibrated model -> {calibrated}", f"joint angles -> {mot}"]
    plan = None
    if "markers" in cfg:
        from imukin.apps.optical import optical_stages
        # the optical chain's own report: report.html, or markers_report.html beside the [trial]'s report.html
        html = None if not report else "markers_report.html" if "trial" in cfg else "report.html"
        plan = optical_stages(_markers_settings(cfg["markers"], rel), odir, report=html)
        imu_outputs = {q.name for st in stages for q in st.outputs}
        clash = [p.name for st in plan.stages for p in st.outputs if p.name in imu_outputs]
        if clash:
            raise ConfigError(f"[trial] and [markers] would write the same file(s): {', '.join(clash)}", path=path,
                              hint="give them different trial names, or run them with different [output] dir")
        stages += plan.stages
    if report and "trial" in cfg:   # last: it reads the run record of the stages before it
        rst, html = _report_stage(calibrated, mot, odir, Path(path))
        stages.append(rst)
        tail.append(f"report -> {html}")
    lines, man = run_stages(stages, odir, path, overwrite=overwrite, rerun=f"imukin run {path}")
    if plan is not None:
        from imukin.apps.optical import optical_summary, summary_lines
        tail = summary_lines(optical_summary(plan)) + tail
    return lines + tail + [f"run record -> {man.path}"]
