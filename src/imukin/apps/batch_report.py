"""The cohort report of ``imukin batch``: ``OUT/cohort_report.html``, one self-contained page (plotly.js
inlined, as the trial reports of :mod:`imukin.report`; opens offline).

Per task: every coordinate that moves, the mean ± SD across subjects on 0-100 % of the trial (the numbers of
``cohort_<task>.csv``, :func:`imukin.apps.batch.cohort_curves`); then the study table, each trial linked to
its own ``report.html`` when it was written. The figures' data sit in one JSON block
(``<script type="application/json" id="cohort-data">``: ``{"figures": [{"id", "task", "data", "layout"}]}``),
drawn by a few lines of script with ``Plotly.newPlot``.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path

import numpy as np

from imukin.io.files import atomic_write_text

__all__ = ["COHORT_REPORT", "cohort_figure", "write_cohort_report"]

COHORT_REPORT = "cohort_report.html"
_NCOL = 4
_DRAW = """(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("cohort-data").textContent);
  Promise.all(D.figures.map(function (f) {
    return Plotly.newPlot(f.id, f.data, f.layout, { displaylogo: false, responsive: true, toImageButtonOptions: { filename: f.id.replace("-", "_"), scale: 2 } });
  })).then(function () { document.body.dataset.ready = "1"; },
           function (e) { document.body.dataset.ready = "error"; console.error("cohort report: " + e); });
})();"""
_CSS = ("body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse;"
        "font-size:13px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:left}th{background:#f3f3f3}"
        ".failed{color:#b00}.note{color:#555;font-size:13px}")


def _moving(labels: list[str], mean: np.ndarray) -> list[int]:
    """Rotational coordinates (not ``*_t[xyz]``) whose mean curve moves by more than 1 (deg)."""
    return [k for k, c in enumerate(labels) if not re.search(r"_t[xyz]$", c) and np.ptp(mean[:, k]) > 1.0]


def cohort_figure(task: str, labels: list[str], mean: np.ndarray, sd: np.ndarray, n: int) -> dict | None:
    """A plotly figure (``{"data", "layout"}``, JSON-ready) of one task: a panel per moving coordinate,
    mean line and mean ± SD band [deg] over 0-100 % of the trial; None when no coordinate moves."""
    show = _moving(labels, mean)
    if not show:
        return None
    pct = np.linspace(0.0, 100.0, mean.shape[0])
    nrow = -(-len(show) // _NCOL)
    gap_x, gap_y = 0.06, 0.32 / nrow
    w, h = (1 - gap_x * (_NCOL - 1)) / _NCOL, (1 - gap_y * (nrow - 1)) / nrow
    data, layout = [], {"height": 230 * nrow + 60, "showlegend": False, "margin": {"l": 50, "r": 30, "t": 50, "b": 40},
                        "title": {"text": f"{task}: mean ± SD across {n} subject(s)", "font": {"size": 14}},
                        "annotations": [], "paper_bgcolor": "#fff", "plot_bgcolor": "#fff"}
    r4 = lambda a: [round(float(v), 4) for v in a]  # noqa: E731
    for i, k in enumerate(show):
        row, col = divmod(i, _NCOL)
        ax = "" if i == 0 else str(i + 1)
        x0, y1 = col * (w + gap_x), 1 - row * (h + gap_y)
        xa, ya = f"x{ax}", f"y{ax}"
        lo, hi = mean[:, k] - sd[:, k], mean[:, k] + sd[:, k]
        data += [{"type": "scatter", "x": r4(pct), "y": r4(hi), "xaxis": xa, "yaxis": ya, "mode": "lines",
                  "line": {"width": 0}, "hoverinfo": "skip", "name": f"{labels[k]} +SD"},
                 {"type": "scatter", "x": r4(pct), "y": r4(lo), "xaxis": xa, "yaxis": ya, "mode": "lines",
                  "line": {"width": 0}, "fill": "tonexty", "fillcolor": "rgba(31,119,180,0.25)",
                  "hoverinfo": "skip", "name": f"{labels[k]} -SD"},
                 {"type": "scatter", "x": r4(pct), "y": r4(mean[:, k]), "xaxis": xa, "yaxis": ya, "mode": "lines",
                  "line": {"color": "#1f77b4", "width": 2}, "name": f"{labels[k]} mean"}]
        layout[f"xaxis{ax}"] = {"domain": [x0, x0 + w], "anchor": ya, "range": [0, 100], "showgrid": True,
                                "gridcolor": "#eee", **({"title": {"text": "% of trial"}} if row == nrow - 1 else {})}
        layout[f"yaxis{ax}"] = {"domain": [y1 - h, y1], "anchor": xa, "showgrid": True, "gridcolor": "#eee",
                                "title": {"text": "deg"}}
        layout["annotations"].append({"text": labels[k], "xref": "paper", "yref": "paper", "x": x0 + w / 2,
                                      "y": y1, "yanchor": "bottom", "showarrow": False, "font": {"size": 12}})
    return {"data": data, "layout": layout}


def _plotly_js() -> str:
    from plotly.offline import get_plotlyjs   # lazy: 3.5 MB of script, read only when a report is written
    return get_plotlyjs()


def write_cohort_report(out: Path, rows: list[dict], curves: dict, title: str) -> Path:
    """``out/cohort_report.html`` from the study's rows and :func:`imukin.apps.batch.cohort_curves`."""
    figures, notes = [], []
    for task, (labels, mean, sd, n) in curves.items():
        fig = cohort_figure(task, labels, mean, sd, n)
        if fig is None:
            notes.append(f"{task}: no coordinate moves by more than 1°")
            continue
        figures.append({"id": f"cohort-{re.sub(r'[^A-Za-z0-9_-]', '_', task)}", "task": task, **fig})
    head = ("subject", "trial", "status", "frames", "duration [s]", "mean IK residual [deg]", "warnings", "error")
    body = []
    for r in rows:
        name = html.escape(r["trial"])
        rep = out / r["subject"] / r["trial"] / "report.html"
        if r["kind"] == "trial" and rep.is_file():
            name = f'<a href="{html.escape(rep.relative_to(out).as_posix())}">{name}</a>'
        f = lambda v, fmt: "" if v is None else format(v, fmt)  # noqa: E731
        cells = [html.escape(r["subject"]), name, html.escape(r["status"]), f(r.get("frames"), "d"),
                 f(r.get("duration_s"), ".2f"), f(r.get("residual_deg"), ".3f"),
                 html.escape("; ".join(r.get("warnings") or [])), html.escape(r.get("error", ""))]
        cls = ' class="failed"' if r["status"] == "failed" else ""
        body.append(f"<tr{cls}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    n = {s: sum(r["status"] == s for r in rows) for s in ("done", "skipped", "failed")}
    data = json.dumps({"figures": figures}, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    divs = "".join(f'<div id="{f["id"]}"></div>' for f in figures)
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f'<style>{_CSS}</style><script>{_plotly_js()}</script></head><body>'
            f'<h1>{html.escape(title)}</h1><p>{len(rows)} job(s): {n["done"]} run, {n["skipped"]} unchanged, '
            f'{n["failed"]} failed.</p><h2>Cohort curves</h2><p class="note">Every trial resampled to 0-100 % of '
            'its duration; each subject\'s trials of a task averaged; mean ± SD (ddof 1) across subjects '
            '(cohort_&lt;task&gt;.csv holds every coordinate).</p>'
            + "".join(f'<p class="note">{html.escape(t)}</p>' for t in notes) + divs
            + "<h2>Study table</h2><table><thead><tr>" + "".join(f"<th>{h}</th>" for h in head)
            + "</tr></thead><tbody>" + "".join(body) + "</tbody></table>"
            f'<script type="application/json" id="cohort-data">{data}</script><script>{_DRAW}</script>'
            "</body></html>\n")
    return atomic_write_text(out / COHORT_REPORT, page, overwrite=True)
