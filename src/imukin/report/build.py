"""Build the HTML report of one trial: every plot a plotly figure, plotly.js and the page's own script and
style inlined, so the one file opens offline (docs/report.md)."""

from __future__ import annotations

import html
import json
import math
import platform
import sys
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from imukin import __version__
from imukin.errors import InputError, ModelError
from imukin.io import read_mot
from imukin.io.files import atomic_write_text
from imukin.model import load_osim, read_calibration_record
from imukin.report.gait import gait_cycles, normalise_cycles
from imukin.report.inputs import ReportInputs
from imukin.report.skeleton import skeleton
from imukin.rotation import matrix_to_body_fixed_xyz

__all__ = ["Report", "build_report", "write_report", "motion_q", "validation_settings", "read_scale_set"]

#: the 3-D view plays at most this many frames per second of the trial (the .mot is decimated to it)
ANIM_MAX_HZ = 50.0
ANIM_MAX_FRAMES = 3000
#: a time plot shows at most this many points (long trials are decimated for display only)
PLOT_MAX_POINTS = 4000
COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f",
          "#bcbd22"]


@dataclass
class Report:
    """The page (``html``), its figure ids, and what it found (``lines``: for the command's output)."""

    html: str
    figure_ids: list[str]
    lines: list[str] = field(default_factory=list)


def motion_q(model, table, path) -> tuple[np.ndarray, list[str]]:
    """Model coordinates (N, n) [rad, m] from a .mot table, and the model coordinates it lacks (set to their
    defaults). A column the model does not have is a ModelError naming every such column."""
    names = model.coordinate_names
    extra = [c for c in table.labels if c not in names]
    if extra:
        raise ModelError(f"{len(extra)} column(s) of {Path(path).name} are not coordinates of model "
                         f"'{model.name}': {', '.join(extra)}", path=model.source,
                         hint="give the (calibrated) model the IK ran on")
    q = np.tile(model.default_q, (table.time_s.size, 1))
    for c in table.labels:
        k = model.coord_index(c)
        v = np.asarray(table.column(c), float)
        q[:, k] = np.radians(v) if table.in_degrees and model.coordinates[k].motion_type == "rotational" else v
    lacking = [c for c in names if c not in table.labels]
    return model.complete(q), lacking


def _r(x, nd=4):
    """JSON-ready list of floats (NaN -> None), rounded to ``nd`` decimals."""
    a = np.round(np.asarray(x, float), nd)
    return [None if not math.isfinite(v) else float(v) for v in a.ravel()]


def _step(n: int, cap: int) -> int:
    return max(1, math.ceil(n / cap))


def _fmt(v, nd=2) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _table(head: list[str], rows: list[list], cls: str = "") -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>'


def _unit(coord) -> tuple[str, float]:
    return ("deg", 180 / np.pi) if coord.motion_type == "rotational" else ("m", 1.0)


class _Page:
    def __init__(self):
        self.figures: list[dict] = []
        self.sections: list[tuple[str, str, str]] = []   # (anchor, title, body html)

    def fig(self, fid: str, data: list, layout: dict, cls: str = "plot") -> str:
        base = {"margin": {"l": 55, "r": 15, "t": 35, "b": 40}, "font": {"size": 11}, "paper_bgcolor": "#fff",
                "plot_bgcolor": "#fff", "hovermode": "closest"}
        self.figures.append({"id": fid, "data": data, "layout": {**base, **layout}})
        return f'<div class="{cls}" id="{fid}"></div>'


def _angles(page: _Page, model, t, q, labels, gait) -> str:
    """Per coordinate: the curve over time with the model's limits, and per gait cycle mean ± SD."""
    st = _step(t.size, PLOT_MAX_POINTS)
    rows, parts = [], []
    for c in labels:
        k = model.coord_index(c)
        co = model.coordinates[k]
        unit, f = _unit(co)
        x = q[:, k] * f
        lo, hi = (v * f for v in co.range)
        fin = np.isfinite(x)
        xmin, xmax = (float(np.min(x[fin])), float(np.max(x[fin]))) if fin.any() else (math.nan, math.nan)
        out = int(np.sum(fin & ((x < lo - 1e-9) | (x > hi + 1e-9)))) if math.isfinite(lo + hi) else 0
        rows.append([c, unit, _fmt(xmin), _fmt(xmax), _fmt(xmax - xmin), f"{_fmt(lo)} … {_fmt(hi)}",
                     "yes" if co.clamped else "no", "locked" if co.locked else (f"{out} outside" if out else "ok")])
        span = max(xmax - xmin, 10.0 if unit == "deg" else 0.1) if fin.any() else 1.0
        shapes = []
        for lim in (lo, hi):   # a limit far outside the motion would squash the curve: shown in the table only
            if math.isfinite(lim) and fin.any() and xmin - span <= lim <= xmax + span:
                shapes.append({"type": "line", "xref": "x domain", "x0": 0, "x1": 1, "yref": "y", "y0": lim,
                               "y1": lim, "line": {"dash": "dash", "color": "#c0392b", "width": 1}})
        data = [{"type": "scatter", "mode": "lines", "x": _r(t[::st]), "y": _r(x[::st], 3), "name": c,
                 "line": {"color": COLORS[0], "width": 1.3}, "showlegend": False}]
        layout = {"title": {"text": f"{c} [{unit}]  ROM {_fmt(xmax - xmin, 1)}", "font": {"size": 12}},
                  "xaxis": {"title": {"text": "time [s]"}, "domain": [0, 0.6]}, "yaxis": {"zeroline": False},
                  "height": 260}
        side = gait.side_of(c) if gait is not None else None
        if side is not None:
            cyc = normalise_cycles(t, x, gait.cycles_s[side])
            m, sd = np.nanmean(cyc, axis=0), np.nanstd(cyc, axis=0, ddof=1 if len(cyc) > 1 else 0)
            pct = np.linspace(0, 100, cyc.shape[1])
            data += [{"type": "scatter", "mode": "lines", "x": _r(np.r_[pct, pct[::-1]], 2),
                      "y": _r(np.r_[m + sd, (m - sd)[::-1]], 3), "fill": "toself", "fillcolor": "rgba(31,119,180,0.2)",
                      "line": {"width": 0}, "xaxis": "x2", "yaxis": "y2", "name": "± SD", "showlegend": False,
                      "hoverinfo": "skip"},
                     {"type": "scatter", "mode": "lines", "x": _r(pct, 2), "y": _r(m, 3), "xaxis": "x2", "yaxis": "y2",
                      "line": {"color": COLORS[0], "width": 2}, "name": "mean", "showlegend": False}]
            layout["xaxis2"] = {"title": {"text": f"% gait cycle ({side}, n={len(cyc)})"}, "domain": [0.68, 1],
                                "anchor": "y2", "range": [0, 100]}
            layout["yaxis2"] = {"anchor": "x2", "matches": "y", "zeroline": False}
            shapes += [{**s, "xref": "x2 domain", "yref": "y2"} for s in list(shapes)]
        else:
            layout["xaxis"]["domain"] = [0, 1]
        layout["shapes"] = shapes
        parts.append(page.fig(f"angle-{c}", data, layout))
    tab = _table(["coordinate", "unit", "min", "max", "range of motion", "model limits", "clamped", "frames"], rows)
    return tab + '<p class="note">Dashed red: the coordinate\'s range in the model.</p>' + \
        '<div class="grid">' + "".join(parts) + "</div>"


def _gait_text(gait) -> str:
    if gait is None:
        return "<p>No gait cycles: the motion has no hip_flexion_r/l.</p>"
    parts = []
    for s, cyc in gait.cycles_s.items():
        d = np.diff(np.asarray(cyc), axis=1).ravel()
        parts.append(f"{s}: {len(cyc)} strides, {d.mean():.3f} ± {d.std(ddof=1) if d.size > 1 else 0:.3f} s "
                     f"({gait.method[s]}; heel strikes at {', '.join(f'{v:.2f}' for v in gait.strikes_s[s])} s)")
    return "<ul>" + "".join(f"<li>{html.escape(p)}</li>" for p in parts + gait.notes) + "</ul>"


def _errors(page: _Page, path: Path, lines: list[str]) -> str:
    e = read_mot(path)
    f = 1.0 if e.in_degrees else 180 / np.pi   # OpenSim writes the orientation errors in radians
    st = _step(e.time_s.size, PLOT_MAX_POINTS)
    data, rows = [], []
    for k, lab in enumerate(e.labels):
        x = e.values[:, k] * f
        data.append({"type": "scatter", "mode": "lines", "x": _r(e.time_s[::st]), "y": _r(x[::st], 3), "name": lab,
                     "line": {"color": COLORS[k % len(COLORS)], "width": 1.2}})
        fin = x[np.isfinite(x)]
        rows.append([lab, _fmt(float(np.sqrt(np.mean(fin ** 2))) if fin.size else math.nan, 3),
                     _fmt(float(fin.max()) if fin.size else math.nan, 3), int(x.size - fin.size)])
    worst = max(rows, key=lambda r: float(r[1]) if r[1] != "–" else -1) if rows else None
    if worst:
        lines.append(f"orientation error: largest RMS {worst[1]} deg on {worst[0]}")
    fig = page.fig("orientation-errors", data, {"title": {"text": "orientation error of the IK fit per IMU [deg]"},
                                                "xaxis": {"title": {"text": "time [s]"}},
                                                "yaxis": {"title": {"text": "deg"}, "rangemode": "tozero"},
                                                "height": 340}, "plot wide")
    return fig + _table(["IMU", "RMS [deg]", "max [deg]", "missing frames"], rows)


def _calibration(model_path: Path, model, cfg: dict, settings: dict) -> str:
    rec = read_calibration_record(model_path)
    out = []
    if rec is None:
        out.append("<p>The model carries no imukin calibration record (not calibrated by imukin).</p>")
    else:
        s2o = rec.get("sensor_to_opensim_rad")
        kv = [("heading applied", f"{np.degrees(rec.get('heading_rad', math.nan)):.2f} deg"),
              ("heading method", rec.get("heading_method", "–")), ("base IMU", rec.get("base_imu") or "none"),
              ("base heading axis", rec.get("base_heading_axis") or "–"),
              ("sensor to OpenSim (space-fixed XYZ)", "–" if s2o is None else
               ", ".join(f"{np.degrees(v):.1f}" for v in s2o) + " deg"),
              ("source model", rec.get("source_model", "–"))]
        kv.append(("static window", _static_text(rec.get("static"), cfg, settings)))
        for name, v in (rec.get("sensor_heading_rad") or {}).items():
            kv.append((f"heading of {name}", f"{np.degrees(v):.2f} deg"))
        out.append(_table(["", ""], [[k, v] for k, v in kv], "kv"))
        out.append(_refinement(rec.get("refinement")))
    rows = []
    for n in model.nodes:
        if n.kind == "offset" and n.name.endswith("_imu") and n.ops:
            R, p = n.ops[0].R, n.ops[0].p
            rows.append([n.name, n.body, ", ".join(f"{v:.1f}" for v in np.degrees(matrix_to_body_fixed_xyz(R))),
                         ", ".join(f"{v * 1000:.0f}" for v in p)])
    out.append("<h3>IMU frames on their bodies (sensor-to-segment offsets)</h3>" +
               (_table(["IMU", "body", "rotation (body-fixed XYZ) [deg]", "position [mm]"], rows) if rows
                else "<p>No &lt;body&gt;_imu frames in the model.</p>"))
    return "".join(out)


def _static_text(static: dict | None, cfg: dict, settings: dict) -> str:
    """The static pose the calibration used: from its record; a record written before imukin kept it (no
    ``static`` entry) falls back on the run's [calibration] static_window_s, else says it is not recorded."""
    if isinstance(static, dict) and static.get("method"):
        n = static.get("n_samples")
        span = static.get("samples_s") or [math.nan, math.nan]
        if static.get("window_s"):
            w = static["window_s"]
            return (f"{w[0]:.3f} – {w[1]:.3f} s (mean of {n} samples, {span[0]:.3f} – {span[1]:.3f} s)")
        return f"first sample (OpenSense), at {span[0]:.3f} s"
    sw = (cfg.get("calibration") or {}).get("static_window_s", settings.get("static_window_s"))
    if sw:
        return f"{sw[0]:.3f} – {sw[1]:.3f} s (from the run's settings)"
    return "not recorded (calibrated before imukin recorded it; the default is the first sample)"


def _refinement(ref: dict | None) -> str:
    """The movement refinement of the mountings (calibration/refine.py's record): what, by how much, why."""
    if not ref:
        return ("<h3>Movement refinement</h3><p>None: the mountings are the static calibration's "
                "([calibration] refine = \"none\", or calibrated before refinement existed).</p>")
    w = ref.get("window_s") or [math.nan, math.nan]
    if ref.get("applied"):
        head = (f"Applied over {w[0]:.2f}–{w[1]:.2f} s ({ref.get('n_frames', '?')} frames, "
                f"{ref.get('iterations', '?')} Gauss–Newton steps): IK residual RMS "
                f"{_fmt(ref.get('residual_before_deg'), 3)} → {_fmt(ref.get('residual_after_deg'), 3)} deg.")
    else:
        head = f"Not applied over {w[0]:.2f}–{w[1]:.2f} s: the static calibration is kept."
    rows = [[name, "refined" if v.get("refined") else "kept", _fmt(v.get("angle_deg")),
             ", ".join(_fmt(x) for x in v.get("rotation_deg") or []), f"{v.get('observed_dof', '?')} of 3",
             v.get("reason", "")] for name, v in (ref.get("sensors") or {}).items()]
    joints = [[j.get("name", ""), " → ".join(j.get("sensors") or []),
               ", ".join(f"{c} {r:.1f}" for c, r in zip(j.get("coordinates") or [], j.get("range_deg") or [])),
               "yes" if j.get("excited") else "NO"] for j in ref.get("joints") or []]
    notes = "".join(f"<li>{html.escape(str(n))}</li>" for n in ref.get("notes") or [])
    return (f"<h3>Movement refinement ({html.escape(str(ref.get('method', 'movement')))})</h3>"
            f"<p>{html.escape(head)}</p>"
            + _table(["IMU", "", "correction [deg]", "rotation vector (sensor frame) [deg]", "directions observed",
                      "why"], rows, "refine")
            + (_table(["joint", "IMUs", "range of motion in the window [deg]", "excited"], joints) if joints else "")
            + (f"<ul>{notes}</ul>" if notes else ""))


#: the settings of `imukin validate` read back from its comparison.json (the same comparison again)
def validation_settings(path: Path) -> tuple[Path, Path, dict]:
    """(test, reference, compare keywords) of an ``imukin validate`` comparison.json."""
    try:
        d = json.loads(Path(path).read_text())
        kw = {"sync": d["sync"], "offset": d["offset"], "max_lag_s": float(d["max_lag_s"]),
              "coords": [c["name"] for c in d["coordinates"]]}
        if d["offset"] == "static" and d.get("static_window_s"):
            kw["static_window"] = tuple(float(v) for v in d["static_window_s"])
        return Path(d["test"]), Path(d["reference"]), kw
    except (ValueError, KeyError, TypeError, OSError) as exc:
        why = f"no {exc} entry" if isinstance(exc, KeyError) else str(exc)
        raise InputError(f"not an `imukin validate` comparison.json ({why})", path=path,
                         hint="give the comparison.json `imukin validate TEST REFERENCE -o DIR` wrote") from None


def _validation(page: _Page, motion: Path, reference: Path, model, lines: list[str], kw: dict | None = None,
                source: Path | None = None) -> str:
    from imukin.validate import compare   # lazy: only with a reference
    res = compare(motion, reference, model=model, **(kw or {}))
    rows, parts = [], []
    st = _step(res.time_s.size, PLOT_MAX_POINTS)
    # a coordinate the test holds constant (IMU IK leaves the pelvis translations at their defaults) was not
    # estimated: its "error" is the reference's own motion, named as such and kept out of the headline
    fixed = {c.name for k, c in enumerate(res.coordinates) if np.nanmax(res.test[:, k]) == np.nanmin(res.test[:, k])}
    for k, c in enumerate(res.coordinates):
        rows.append([c.name, c.unit, c.n_frames, _fmt(c.rmse), _fmt(c.bias), _fmt(c.max_abs), _fmt(c.pearson_r, 3),
                     _fmt(c.r2, 3), f"{_fmt(c.loa_low)} … {_fmt(c.loa_high)}"])
        x, y = res.test[::st, k], res.reference[::st, k]
        shapes = [{"type": "line", "xref": "x domain", "x0": 0, "x1": 1, "yref": "y", "y0": v, "y1": v,
                   "line": {"dash": d, "color": "#333", "width": 1}}
                  for v, d in ((c.bias, "solid"), (c.loa_low, "dash"), (c.loa_high, "dash")) if math.isfinite(v)]
        parts.append(page.fig(f"ba-{c.name}", [{"type": "scatter", "mode": "markers", "x": _r((x + y) / 2, 3),
                                               "y": _r(x - y, 3), "marker": {"size": 3, "color": COLORS[0],
                                                                             "opacity": 0.5}, "name": c.name}],
                              {"title": {"text": f"{c.name}: Bland–Altman", "font": {"size": 12}}, "shapes": shapes,
                               "xaxis": {"title": {"text": f"mean [{c.unit}]"}},
                               "yaxis": {"title": {"text": f"test − reference [{c.unit}]"}}, "height": 260}))
    for unit in sorted({c.unit for c in res.coordinates}):
        est = [c for c in res.coordinates if c.unit == unit and c.name not in fixed and math.isfinite(c.rmse)]
        if est:
            worst = max(est, key=lambda c: c.rmse)
            lines.append(f"against {reference.name}: largest RMSE {worst.rmse:.2f} {worst.unit} ({worst.name}, of "
                         f"{len(est)} estimated {unit} coordinate(s))")
    if fixed:
        lines.append(f"against {reference.name}: {len(fixed)} coordinate(s) constant in the test, not estimated "
                     f"and not scored: {', '.join(sorted(fixed))}")
    src = (f" The settings of {html.escape(str(source))} (imukin validate)." if source is not None else "")
    head = (f"<p>Test {html.escape(Path(res.test_name).name)} against reference "
            f"{html.escape(Path(res.reference_name).name)}; sync {res.sync} (lag {res.lag_s:+.3f} s), "
            f"offset {res.offset}. {html.escape(res.resampling)}.{src}</p>")
    extra = ([f"constant in the test, so not estimated (their differences are the reference's own motion; left "
              f"out of the summary): {', '.join(sorted(fixed))}"] if fixed else [])
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in list(res.notes) + extra)
    return head + (f"<ul>{notes}</ul>" if notes else "") + _table(
        ["coordinate", "unit", "frames", "RMSE", "bias", "max |diff|", "r", "R²", "95 % limits of agreement"],
        rows) + '<div class="grid">' + "".join(parts) + "</div>"


def _markers(page: _Page, path: Path, lines: list[str]) -> str:
    """Marker IK error per frame: OpenSim's layout (total_squared_error [m²], marker_error_RMS and
    marker_error_max [m]) plotted in mm; any other column as it is."""
    e = read_mot(path)
    st = _step(e.time_s.size, PLOT_MAX_POINTS)
    data, rows = [], []
    for k, lab in enumerate(e.labels):
        metres = lab.startswith("marker_error")
        x = e.values[:, k] * (1e3 if metres else 1.0)
        fin = x[np.isfinite(x)]
        rows.append([lab, "mm" if metres else ("m²" if lab == "total_squared_error" else ""),
                     _fmt(float(fin.mean()) if fin.size else math.nan, 3),
                     _fmt(float(np.sqrt(np.mean(fin ** 2))) if fin.size else math.nan, 3),
                     _fmt(float(fin.max()) if fin.size else math.nan, 3), int(x.size - fin.size)])
        if lab == "total_squared_error" and "marker_error_RMS" in e.labels:
            continue   # m², another scale: in the table only
        data.append({"type": "scatter", "mode": "lines", "x": _r(e.time_s[::st]), "y": _r(x[::st], 4),
                     "name": lab.replace("marker_error_", "") if metres else lab,
                     "line": {"color": COLORS[len(data) % len(COLORS)], "width": 1.3,
                              "dash": "dash" if lab.endswith("_max") else "solid"}})
    if "marker_error_RMS" in e.labels:
        r = rows[e.labels.index("marker_error_RMS")]
        lines.append(f"marker error RMS {r[2]} mm (mean over frames), max "
                     f"{rows[e.labels.index('marker_error_max')][4] if 'marker_error_max' in e.labels else '–'} mm")
    return page.fig("marker-errors", data, {"title": {"text": f"marker error per frame ({html.escape(path.name)})"},
                                            "xaxis": {"title": {"text": "time [s]"}},
                                            "yaxis": {"title": {"text": "mm"}, "rangemode": "tozero"},
                                            "height": 320}, "plot wide") + \
        _table(["column", "unit", "mean over frames", "RMS over frames", "max", "missing frames"], rows)


def _marker_summary(path: Path) -> str:
    """The marker IK's record (``<name>_pipeline_summary.json``): markers used, coordinates at their limits."""
    d = json.loads(Path(path).read_text())
    lim = d.get("at_limits") or {}
    kv = [("markers used in the IK", f"{len(d.get('markers', []))}: " + ", ".join(d.get("markers", []))),
          ("frames", d.get("frames", "–")),
          ("time", " – ".join(f"{v:.3f}" for v in d.get("time_s") or []) + " s"),
          ("coordinates at a limit of their range", ", ".join(f"{c} ({n} frames)" for c, n in lim.items()) or "none"),
          ("coordinates no marker observes", ", ".join(d.get("unobserved") or []) or "none"),
          ("speed", f"{d['frames_per_s']:.0f} frames/s" if d.get("frames_per_s") else "–")]
    return _table(["", ""], [[k, v] for k, v in kv], "kv")


def _gaps(reports: dict[str, Path], lines: list[str]) -> str:
    """Gap filling per trial (``<stem>_gaps.json`` of the fill stages): gaps by method, and every gap."""
    out, total = [], 0
    for which, p in reports.items():
        d = json.loads(Path(p).read_text())
        by = d.get("gaps_by_method") or {}
        total += sum(by.values())
        out.append(f"<h3>{html.escape(which)}: {html.escape(Path(d.get('input', p)).name)}</h3>")
        out.append(_table(["", ""], [["markers, frames, rate", f"{d.get('markers')} markers, {d.get('frames')} "
                                      f"frames, {d.get('rate_hz', math.nan):g} Hz"],
                                     ["fill method asked", d.get("method", "–")],
                                     ["longest spline gap", f"{d.get('max_gap_frames', '–')} frames"],
                                     ["marker-frames still missing", d.get("missing_marker_frames", 0)]], "kv"))
        out.append(_table(["method", "gaps"], [[m, n] for m, n in by.items()] or [["–", 0]]))
        gaps = d.get("gaps") or []
        if gaps:
            rows = [[g["marker"], f"{g['first_frame']}–{g['last_frame']}", g["n_frames"],
                     f"{g['first_time_s']:.3f}–{g['last_time_s']:.3f}", g["method"], g.get("detail", "")]
                    for g in gaps[:200]]
            out.append(_table(["marker", "frames", "length", "time [s]", "filled by", "detail"], rows, "log")
                       + (f"<p class='note'>{len(gaps) - 200} more gaps in {html.escape(Path(p).name)}.</p>"
                          if len(gaps) > 200 else ""))
        else:
            out.append("<p>No gaps: every marker is present in every frame.</p>")
    lines.append(f"gaps filled: {total} in {len(reports)} trial(s)")
    return "".join(out)


def read_scale_set(path: Path) -> list[tuple[str, list[float]]]:
    """(segment, factors (3,)) of an OpenSim ScaleSet .xml (``<Scale><scales>x y z</scales><segment>``)."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(path).getroot()
        return [(sc.findtext("segment", "").strip(), [float(v) for v in sc.findtext("scales", "").split()])
                for sc in root.iter("Scale")]
    except (ET.ParseError, ValueError, OSError) as exc:
        raise InputError(f"unreadable ScaleSet ({exc})", path=path) from None


def _scaling(scale_set: Path | None, scale_lines: list[str], model) -> str:
    out = []
    if scale_set is not None:
        bodies = set(model.bodies)   # the ScaleSet lists every physical frame; a body's offset frames repeat it
        rows = [[seg, *(_fmt(v, 4) for v in f)] for seg, f in read_scale_set(scale_set) if seg in bodies]
        out.append(f"<p>Scale factors applied to each body ({html.escape(scale_set.name)}).</p>"
                   + _table(["body", "X", "Y", "Z"], rows))
    else:
        out.append("<p>No applied ScaleSet was written (the setup's &lt;output_scale_file&gt; is empty); the "
                   "factors are in the scale stage's summary below.</p>")
    if scale_lines:
        out.append("<h3>scale stage (measurements, marker placement)</h3><pre>"
                   + html.escape("\n".join(scale_lines)) + "</pre>")
    out.append(f"<p>The IK and the 3-D view use {html.escape(Path(model.source).name if model.source else model.name)}"
               f" ({len(getattr(model, 'markers', []))} markers, drawn orange in the 3-D view).</p>")
    return "".join(out)


def _anim(model, t, q) -> dict:
    """The 3-D view's data: points per frame in plot axes (x forward, y left, z up [m]), centred on the
    root body horizontally (a walking trial stays in view), and which points make which line."""
    st = max(1, math.ceil(1.0 / (ANIM_MAX_HZ * float(np.median(np.diff(t)))) - 1e-6)) if t.size > 1 else 1
    st = max(st, _step(t.size, ANIM_MAX_FRAMES))
    sk = skeleton(model, q[::st])
    P = sk.points_m.copy()
    P[:, :, [0, 2]] -= P[:, :1, [0, 2]]                      # follow the root body over the ground
    xyz = np.stack([P[..., 0], -P[..., 2], P[..., 1]], axis=-1)  # OpenSim Y up -> plot z up (a rotation)
    lo, hi = np.nanmin(xyz, axis=(0, 1)), np.nanmax(xyz, axis=(0, 1))
    half = max(float(np.max(hi[:2] - lo[:2])) / 2 + 0.1, 0.5)
    mid = (hi + lo) / 2
    ranges = [[float(mid[0] - half), float(mid[0] + half)], [float(mid[1] - half), float(mid[1] + half)],
              [float(min(lo[2], 0.0)) - 0.05, float(hi[2]) + 0.05]]
    return {"t": _r(t[::st], 4), "points": [_r(f, 4) for f in xyz.reshape(xyz.shape[0], -1)],
            "segments": [list(s) for s in sk.segments], "joints": sk.joints, "imus": sk.imus,
            "imu_points": [list(p) for p in sk.imu_points], "ranges": ranges, "bodies": sk.bodies,
            "markers": sk.markers, "marker_points": sk.marker_points}


def _versions() -> list[tuple[str, str]]:
    from importlib.metadata import PackageNotFoundError, version
    out = [("imukin", __version__), ("python", platform.python_version()), ("platform", platform.platform())]
    for pkg in ("numpy", "scipy", "numba", "plotly"):
        try:
            out.append((pkg, version(pkg)))
        except PackageNotFoundError:
            out.append((pkg, "not installed"))
    return out


def _provenance(inputs: ReportInputs, cfg_text: str | None) -> str:
    kv = [("command", " ".join(inputs.command) if inputs.command else "–"),
          ("written", time.strftime("%Y-%m-%d %H:%M:%S %z"))] + _versions()
    kv += [(f"input: {w}", str(Path(p).resolve())) for w, p in (
        ("model", inputs.model), ("motion", inputs.motion), ("orientation errors", inputs.errors),
        ("reference", inputs.reference), ("validation", inputs.validation), ("marker errors", inputs.marker_errors),
        ("pipeline summary", inputs.marker_summary), ("scale set", inputs.scale_set),
        *((f"gaps ({k})", v) for k, v in inputs.gap_reports.items()), ("run record", inputs.run_record),
        ("configuration", inputs.config)) if p is not None]
    kv += [(k, json.dumps(v) if not isinstance(v, str) else v) for k, v in inputs.settings.items()]
    out = _table(["", ""], [[k, v] for k, v in kv], "kv")
    if cfg_text is not None:
        out += f"<h3>{html.escape(Path(inputs.config).name)}</h3><pre>{html.escape(cfg_text)}</pre>"
    if inputs.run_record is not None:
        try:
            rec = json.loads(Path(inputs.run_record).read_text())
            rows = [[name, s.get("status", "?"), s.get("finished", "–"), "\n".join(s.get("lines", []))]
                    for name, s in (rec.get("stages") or {}).items() if name != "report"]
            out += "<h3>stages (imukin-run.json)</h3>" + _table(["stage", "status", "finished", "output"], rows, "log")
        except (ValueError, OSError, AttributeError):
            out += "<p>imukin-run.json could not be read.</p>"
    return out


def _asset(name: str) -> str:
    return resources.files("imukin.report").joinpath("assets", name).read_text(encoding="utf-8")


def _plotly_js() -> str:
    try:
        return resources.files("plotly").joinpath("package_data", "plotly.min.js").read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError) as exc:
        raise InputError(f"plotly is not installed ({exc}); the report inlines its plotly.min.js",
                         hint="pip install plotly") from None


def build_report(inputs: ReportInputs) -> Report:
    """The report of one trial as HTML text (nothing written)."""
    inputs.check()
    model = load_osim(inputs.model)
    table = read_mot(inputs.motion)
    if table.time_s.size < 2:
        raise InputError(f"has {table.time_s.size} row(s): too few frames for a report", path=inputs.motion)
    q, lacking = motion_q(model, table, inputs.motion)
    t = np.asarray(table.time_s, float)
    lines = [f"{len(table.labels)} coordinates, {t.size} frames ({t[0]:.2f}–{t[-1]:.2f} s) of {inputs.motion.name}"]
    if lacking:
        lines.append(f"coordinates of the model not in {inputs.motion.name}, shown at their defaults: "
                     + ", ".join(lacking))
    cfg, cfg_text = {}, None
    if inputs.config is not None:
        cfg_text = Path(inputs.config).read_text(errors="replace")
        try:
            cfg = tomllib.loads(cfg_text)
        except tomllib.TOMLDecodeError:
            cfg = {}
    page = _Page()
    cols = {c: q[:, model.coord_index(c)] for c in table.labels}
    gait = gait_cycles(t, cols) if any(c.startswith("hip_flexion_") for c in cols) else None
    if gait is not None and gait.cycles_s:
        lines.append("gait cycles: " + ", ".join(f"{s} {len(c)}" for s, c in gait.cycles_s.items()))
    anim = _anim(model, t, q)
    view = ('<div class="controls"><button id="play" type="button">▶ play</button>'
            '<label>speed <select id="speed"><option value="0.25">0.25×</option><option value="0.5">0.5×</option>'
            '<option value="1" selected>1×</option><option value="2">2×</option></select></label>'
            f'<input id="scrub" type="range" min="0" max="{len(anim["t"]) - 1}" value="0" step="1">'
            '<span id="clock">0.00 s</span></div><div id="view3d" class="view3d"></div>'
            '<p class="note">Bodies as segments from joint to joint (grey), joint centres (dots), '
            + (f'IMU frames (x red, y green, z blue) of {len(anim["imus"])} IMUs' if anim["imus"] else 'no IMUs')
            + (f', {len(anim["markers"])} model markers (orange)' if anim["markers"] else '')
            + '. Drag to orbit, scroll to zoom. The view follows the root body over the ground; '
            f'{len(anim["t"])} frames of {t.size}.</p>')
    page.sections.append(("model", "3-D model", view))
    page.sections.append(("angles", "Joint angles", _gait_text(gait) + _angles(page, model, t, q, table.labels, gait)))
    if inputs.errors is not None:
        page.sections.append(("errors", "Orientation error of the IK fit", _errors(page, Path(inputs.errors), lines)))
    if inputs.marker_errors is not None:
        page.sections.append(("markers", "Marker IK error", _markers(page, Path(inputs.marker_errors), lines)
                              + (_marker_summary(inputs.marker_summary) if inputs.marker_summary else "")))
    if inputs.optical:
        if inputs.gap_reports:
            page.sections.append(("gaps", "Gap filling", _gaps(inputs.gap_reports, lines)))
        page.sections.append(("scaling", "Scaling", _scaling(inputs.scale_set, inputs.scale_lines, model)))
    else:
        page.sections.append(("calibration", "Calibration",
                              _calibration(Path(inputs.model), model, cfg, inputs.settings)))
    if inputs.validation is not None and inputs.reference is None:
        test, ref, kw = validation_settings(inputs.validation)
        if test.resolve() != Path(inputs.motion).resolve():   # shown, but said: the numbers are not the file's
            lines.append(f"note: {inputs.validation} compared {test}; this report compares "
                         f"{inputs.motion} against its reference {ref.name}")
        page.sections.append(("validation", "Validation against the reference",
                              _validation(page, Path(inputs.motion), ref, model, lines, kw, inputs.validation)))
    elif inputs.reference is not None:
        page.sections.append(("validation", "Validation against the reference",
                              _validation(page, Path(inputs.motion), Path(inputs.reference), model, lines)))
    page.sections.append(("provenance", "How this was made", _provenance(inputs, cfg_text)))
    title = inputs.title or f"imukin report: {inputs.motion.name}"
    data = json.dumps({"figures": page.figures, "anim": anim}, separators=(",", ":"), allow_nan=False)
    data = data.replace("</", "<\\/")   # no "</script>" inside the data block
    nav = "".join(f'<a href="#{a}">{html.escape(n)}</a>' for a, n, _ in page.sections)
    body = "".join(f'<section id="{a}"><h2>{html.escape(n)}</h2>{b}</section>' for a, n, b in page.sections)
    text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><meta name="viewport" '
            f'content="width=device-width, initial-scale=1"><title>{html.escape(title)}</title>'
            f'<style>{_asset("report.css")}</style><script>{_plotly_js()}</script></head><body>'
            f'<header><h1>{html.escape(title)}</h1><nav>{nav}</nav></header><main>{body}</main>'
            f'<script type="application/json" id="imukin-data">{data}</script>'
            f'<script>{_asset("report.js")}</script></body></html>\n')
    return Report(text, [f["id"] for f in page.figures], lines)


def write_report(inputs: ReportInputs, output, *, overwrite: bool = False) -> Report:
    """Build the report and write it to ``output`` atomically (an existing file only with ``overwrite``)."""
    output = Path(output)
    if output.exists() and not overwrite:
        raise InputError("exists; not replaced", path=output, hint="pass --overwrite to replace it")
    rep = build_report(inputs)
    atomic_write_text(output, rep.html, overwrite=overwrite)
    rep.lines.append(f"report -> {output}")
    return rep
