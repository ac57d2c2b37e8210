"""Tables (CSV, JSON, Markdown) and figures (overlay, Bland–Altman) of :func:`imukin.validate.compare`
results, and the several-trial table in the layout of the thesis's Table 4.3 (per subject/trial RMSE and
R², mean ± SD over subjects). Figures are :class:`matplotlib.figure.Figure` objects (no pyplot state),
written with :func:`imukin.io.atomic_write`."""

from __future__ import annotations

import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from imukin.io.files import atomic_write, atomic_write_text, check_outputs, output_group
from imukin.validate.agreement import ComparisonResult

__all__ = ["TrialComparison", "COLUMNS", "rows", "csv_text", "markdown_text", "json_text", "plot_overlay",
           "plot_bland_altman", "comparison_outputs", "write_comparison", "write_comparison_files", "multi_table", "multi_markdown",
           "multi_csv", "write_multi", "safe_name", "json_ready"]

#: columns of the per-coordinate table: (key in CoordinateStats, header; "{u}" is the coordinate's unit)
COLUMNS = (("name", "coordinate"), ("unit", "unit"), ("n_frames", "frames"), ("n_nan_dropped", "NaN frames dropped"),
           ("rmse", "RMSE"), ("bias", "bias (mean error)"), ("max_abs", "max abs error"), ("pearson_r", "r"),
           ("r2", "R²"), ("rom_test", "ROM test"), ("rom_reference", "ROM reference"), ("sd_diff", "SD of error"),
           ("loa_low", "LoA low"), ("loa_high", "LoA high"), ("offset_removed", "offset removed"), ("time_of_max_s", "time of max [s]"))


@dataclass(frozen=True)
class TrialComparison:
    """One trial of a several-trial validation: subject and trial labels and its comparison."""

    subject: str
    trial: str
    result: ComparisonResult

    @property
    def label(self) -> str:
        return self.subject if not self.trial else f"{self.subject}/{self.trial}"


def safe_name(name: str) -> str:
    """A coordinate or label as a file-name part (anything but letters, digits, ``._-`` becomes ``_``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "_"


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if v is None or not math.isfinite(v):
        return "nan"
    return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.3e}"


def rows(result: ComparisonResult) -> list[dict]:
    """One dict per coordinate, keys as :data:`COLUMNS`."""
    return [c.to_dict() for c in result.coordinates]


def _settings_line(r: ComparisonResult) -> str:
    lag = (f"lag {r.lag_s:+.4f} s by xcorr (test behind reference; mean r {r.lag_correlation:.4f}; limit "
           f"±{r.max_lag_s:g} s)" if r.sync == "xcorr" else "no time alignment (sync none)")
    off = {"none": "no offset removed", "mean": "offset: mean difference over the overlap removed",
           "static": (f"offset: mean difference over {r.static_window_s[0]:g}-{r.static_window_s[1]:g} s removed"
                      if r.static_window_s else "offset: static")}[r.offset]
    return (f"{lag}; {off}; {r.time_s.size} common frames {r.time_s[0]:g}-{r.time_s[-1]:g} s (reference "
            f"clock); {r.resampling}")


def csv_text(result: ComparisonResult) -> str:
    out = io.StringIO()
    out.write(",".join(k for k, _ in COLUMNS) + "\n")
    for row in rows(result):
        out.write(",".join(row[k] if isinstance(row[k], str) else str(row[k]) if isinstance(row[k], int)
                           else repr(float(row[k])) for k, _ in COLUMNS) + "\n")
    return out.getvalue()


def markdown_text(result: ComparisonResult, title: str | None = None) -> str:
    lines = [f"# {title or 'Validation'}", "",
             f"Test: `{result.test_name}`; reference: `{result.reference_name}`.", "", _settings_line(result) + ".",
             "", "Units: deg for rotations, m for translations (column `unit`); LoA = Bland–Altman 95 % limits "
             "of agreement, bias ± 1.96 SD; R² = 1 − Σ(test − ref)² / Σ(ref − mean ref)².", "",
             "| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows(result):
        lines.append("| " + " | ".join(_fmt(row[k]) for k, _ in COLUMNS) + " |")
    if result.only_in_test or result.only_in_reference:
        lines += ["", f"Not compared: only in the test: {', '.join(result.only_in_test) or 'none'}; only in the "
                      f"reference: {', '.join(result.only_in_reference) or 'none'}."]
    if result.notes:
        lines += [""] + [f"- {n}" for n in result.notes]
    return "\n".join(lines) + "\n"


def json_text(result: ComparisonResult) -> str:
    return json.dumps(result.to_dict(), indent=1, allow_nan=False) + "\n"


def _figure(w, h):
    from matplotlib.figure import Figure   # lazy: matplotlib is slow to import; no pyplot, no global backend
    return Figure(figsize=(w, h))


def _save(fig, path: Path, overwrite: bool):
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"), overwrite=overwrite)


def plot_overlay(result: ComparisonResult, k: int, path: Path, *, overwrite: bool = False) -> Path:
    """Test and reference of coordinate ``k`` over time, and their difference, on two axes."""
    c = result.coordinates[k]
    fig = _figure(8, 4.8)
    ax, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.plot(result.time_s, result.reference[:, k], color="k", lw=1.2, label="reference")
    lab = "test" + (f" (offset {c.offset_removed:+.3g} {c.unit} removed)" if c.offset_removed else "")
    ax.plot(result.time_s, result.test[:, k], color="tab:red", lw=1.0, label=lab)
    ax.set_ylabel(f"{c.name} [{c.unit}]")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{c.name}: RMSE {c.rmse:.3g} {c.unit}, r {c.pearson_r:.3f}, R² {c.r2:.3f}"
                 + (f", lag {result.lag_s:+.3f} s" if result.sync == "xcorr" else ""), fontsize=9)
    ax2.plot(result.time_s, result.test[:, k] - result.reference[:, k], color="tab:blue", lw=0.8)
    ax2.axhline(0, color="k", lw=0.5)
    ax2.set_ylabel(f"test − ref [{c.unit}]")
    ax2.set_xlabel("time [s] (reference clock)")
    fig.tight_layout()
    _save(fig, path, overwrite)
    return path


def plot_bland_altman(result: ComparisonResult, k: int, path: Path, *, overwrite: bool = False) -> Path:
    """Bland–Altman plot of coordinate ``k``: difference against mean, bias and 95 % limits of agreement."""
    c = result.coordinates[k]
    x, y = result.test[:, k], result.reference[:, k]
    ok = np.isfinite(x) & np.isfinite(y)
    fig = _figure(5.5, 4.2)
    ax = fig.subplots()
    ax.scatter((x[ok] + y[ok]) / 2, x[ok] - y[ok], s=4, alpha=0.4, color="tab:blue", linewidths=0)
    for v, style, lab in ((c.bias, "-", f"bias {c.bias:+.3g}"), (c.loa_low, "--", f"LoA {c.loa_low:+.3g}"),
                          (c.loa_high, "--", f"LoA {c.loa_high:+.3g}")):
        if math.isfinite(v):
            ax.axhline(v, color="k", ls=style, lw=1, label=f"{lab} {c.unit}")
    ax.set_xlabel(f"mean of test and reference [{c.unit}]")
    ax.set_ylabel(f"test − reference [{c.unit}]")
    ax.set_title(f"{c.name}: Bland–Altman, {c.n_frames} frames", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    _save(fig, path, overwrite)
    return path


def comparison_outputs(result: ComparisonResult, out_dir: Path, *, plots: bool = True) -> list[Path]:
    """Every file :func:`write_comparison` writes, in order."""
    out_dir = Path(out_dir)
    paths = [out_dir / "comparison.csv", out_dir / "comparison.json", out_dir / "comparison.md"]
    if plots:
        used: set[str] = set()
        for c in result.coordinates:
            stem = safe_name(c.name)
            while stem in used:   # 'a/b' and 'a_b' must not share a file
                stem += "_"
            used.add(stem)
            paths += [out_dir / f"overlay_{stem}.png", out_dir / f"bland_altman_{stem}.png"]
    return paths


def write_comparison_files(result: ComparisonResult, out_dir, *, overwrite: bool = False, plots: bool = True,
                           title: str | None = None) -> list[Path]:
    """The files of :func:`comparison_outputs`, without the check first: for callers that check a larger
    output list themselves (:func:`imukin.io.files.check_outputs`) and write inside their own output group."""
    out_dir = Path(out_dir)
    paths = comparison_outputs(result, out_dir, plots=plots)
    atomic_write_text(paths[0], csv_text(result), overwrite=overwrite)
    atomic_write_text(paths[1], json_text(result), overwrite=overwrite)
    atomic_write_text(paths[2], markdown_text(result, title), overwrite=overwrite)
    if plots:
        for k in range(len(result.coordinates)):
            plot_overlay(result, k, paths[3 + 2 * k], overwrite=overwrite)
            plot_bland_altman(result, k, paths[4 + 2 * k], overwrite=overwrite)
    return paths


def write_comparison(result: ComparisonResult, out_dir, *, overwrite: bool = False, plots: bool = True,
                     title: str | None = None) -> list[Path]:
    """Table (CSV, JSON, Markdown) and, per coordinate, an overlay and a Bland–Altman PNG in ``out_dir``:
    all checked first (nothing is written when one exists, unless ``overwrite``), all appear together."""
    paths = check_outputs(comparison_outputs(result, Path(out_dir), plots=plots), overwrite=overwrite)
    with output_group():
        write_comparison_files(result, Path(out_dir), overwrite=overwrite, plots=plots, title=title)
    return paths


# ------------------------------------------------------------------------------------------ several trials

def multi_table(trials: list[TrialComparison]) -> dict:
    """Table 4.3 layout: per trial RMSE and R² of every coordinate, and mean ± SD over subjects (a
    subject's trials averaged first; SD with ddof 1, NaN for one subject). Coordinates: those of the
    first trial, in its order; a coordinate missing from a trial is NaN there."""
    coords = []
    for tc in trials:
        for c in tc.result.coordinates:
            if (c.name, c.unit) not in coords:
                coords.append((c.name, c.unit))
    per_trial = []
    for tc in trials:
        vals = {}
        for name, unit in coords:
            st = next((c for c in tc.result.coordinates if c.name == name), None)
            vals[name] = {"rmse": st.rmse if st else math.nan, "r2": st.r2 if st else math.nan}
        per_trial.append({"subject": tc.subject, "trial": tc.trial, "lag_s": tc.result.lag_s,
                          "offset": tc.result.offset, "coordinates": vals})
    subjects = list(dict.fromkeys(tc.subject for tc in trials))
    summary = {}
    for name, unit in coords:
        summary[name] = {"unit": unit}
        for key in ("rmse", "r2"):
            by_subj = []
            for s in subjects:
                v = [p["coordinates"][name][key] for p in per_trial if p["subject"] == s]
                v = [x for x in v if math.isfinite(x)]
                by_subj.append(float(np.mean(v)) if v else math.nan)
            fin = [x for x in by_subj if math.isfinite(x)]
            summary[name][f"{key}_mean"] = float(np.mean(fin)) if fin else math.nan
            summary[name][f"{key}_sd"] = float(np.std(fin, ddof=1)) if len(fin) > 1 else math.nan
            summary[name]["n_subjects"] = len(fin)
    return {"coordinates": [{"name": n, "unit": u} for n, u in coords], "trials": per_trial,
            "subjects": subjects, "mean_sd_over_subjects": summary}


def json_ready(obj):
    """``obj`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_ready(v) for v in obj]
    return obj


def multi_markdown(table: dict) -> str:
    coords = table["coordinates"]
    head = ["subject", "trial"] + [x for c in coords for x in (f"{c['name']} RMSE [{c['unit']}]", f"{c['name']} R²")]
    lines = ["# Validation: several trials (Table 4.3 layout)", "",
             "Per subject and trial: RMSE and R² of each coordinate; last row: mean ± SD over subjects "
             "(each subject's trials averaged first).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in table["trials"]:
        cells = [p["subject"], p["trial"] or ""]
        for c in coords:
            v = p["coordinates"][c["name"]]
            cells += [_fmt(v["rmse"]), _fmt(v["r2"])]
        lines.append("| " + " | ".join(cells) + " |")
    cells = ["mean ± SD", f"{len(table['subjects'])} subjects"]
    for c in coords:
        s = table["mean_sd_over_subjects"][c["name"]]
        cells += [f"{_fmt(s['rmse_mean'])} ± {_fmt(s['rmse_sd'])}", f"{_fmt(s['r2_mean'])} ± {_fmt(s['r2_sd'])}"]
    lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def multi_csv(table: dict) -> str:
    coords = table["coordinates"]
    out = ["subject,trial," + ",".join(f"{c['name']}_rmse_{c['unit']},{c['name']}_r2" for c in coords)]
    for p in table["trials"]:
        out.append(f"{p['subject']},{p['trial']}," + ",".join(
            f"{p['coordinates'][c['name']]['rmse']!r},{p['coordinates'][c['name']]['r2']!r}" for c in coords))
    for stat in ("mean", "sd"):
        out.append(f"{stat} over subjects,," + ",".join(
            f"{table['mean_sd_over_subjects'][c['name']][f'rmse_{stat}']!r},"
            f"{table['mean_sd_over_subjects'][c['name']][f'r2_{stat}']!r}" for c in coords))
    return "\n".join(out) + "\n"


def _trial_dir(out_dir: Path, tc: TrialComparison) -> Path:
    return out_dir / safe_name(tc.subject) / safe_name(tc.trial) if tc.trial else out_dir / safe_name(tc.subject)


def write_multi(trials: list[TrialComparison], out_dir, *, overwrite: bool = False, plots: bool = True) -> list[Path]:
    """Each trial's outputs in ``out_dir/<subject>[/<trial>]/`` and the Table 4.3 layout as
    ``out_dir/table.csv|json|md``; every path checked before the first is written."""
    out_dir = Path(out_dir)
    dirs = [_trial_dir(out_dir, tc) for tc in trials]
    if len(set(dirs)) != len(dirs):
        from imukin.errors import ConfigError
        dup = sorted({str(d) for d in dirs if dirs.count(d) > 1})
        raise ConfigError(f"two trials have the same subject/trial label (output folder {dup[0]})",
                          hint="give each pair its own label (subject, or subject/trial)")
    paths = [p for tc, d in zip(trials, dirs) for p in comparison_outputs(tc.result, d, plots=plots)]
    paths += [out_dir / "table.csv", out_dir / "table.json", out_dir / "table.md"]
    check_outputs(paths, overwrite=overwrite)
    table = multi_table(trials)
    with output_group():
        for tc, d in zip(trials, dirs):
            write_comparison_files(tc.result, d, overwrite=overwrite, plots=plots, title=f"Validation: {tc.label}")
        atomic_write_text(out_dir / "table.csv", multi_csv(table), overwrite=overwrite)
        atomic_write_text(out_dir / "table.json", json.dumps(json_ready(table), indent=1) + "\n", overwrite=overwrite)
        atomic_write_text(out_dir / "table.md", multi_markdown(table), overwrite=overwrite)
    return paths
