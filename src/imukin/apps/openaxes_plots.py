"""Figures of :mod:`imukin.apps.openaxes`: the hinge angle of one scenario against the truth, and the RMSE by
shape and speed; :class:`matplotlib.figure.Figure` only (no pyplot state)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imukin.io.files import atomic_write

__all__ = ["plot_scenario", "plot_table"]


def _save(fig, path: Path):
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), overwrite=True)


def plot_scenario(time_s, truth_deg, estimate_deg, skip_s: float, path: Path, title: str):
    """Truth and imukin's hinge angle [deg] over time [s], and their difference; the unscored start shaded."""
    from matplotlib.figure import Figure   # lazy: matplotlib is slow to import; no pyplot, no global backend
    fig = Figure(figsize=(8.0, 5.2))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.plot(time_s, truth_deg, "k", lw=2.0, label="robot encoders (truth)")
    a1.plot(time_s, estimate_deg, "C1", lw=0.9, label="imukin (IMUs, 6D)")
    a1.set_ylabel("radius_carpus [deg]")
    a1.legend(fontsize=8)
    e = np.asarray(estimate_deg) - np.asarray(truth_deg)
    a2.plot(time_s, e, "C3", lw=0.8)
    a2.axhline(0.0, color="0.5", lw=0.5)
    a2.set_ylabel("imukin - truth [deg]")
    a2.set_xlabel("time [s]")
    k = np.asarray(time_s) >= skip_s
    if k.any():
        lim = max(0.5, 1.2 * float(np.nanmax(np.abs(e[k]))))
        a2.set_ylim(-lim, lim)
    for ax in (a1, a2):
        ax.axvspan(time_s[0], skip_s, color="0.92", zorder=-1)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def plot_table(shapes, speeds, rows, path: Path, title: str):
    """Bars of RMSE [deg] per shape, one bar per speed (unusable scenarios left out, marked on the axis)."""
    from matplotlib.figure import Figure   # lazy: matplotlib is slow to import; no pyplot, no global backend
    fig = Figure(figsize=(max(4.5, 2.2 * len(shapes) + 1.5), 3.8))
    ax = fig.subplots()
    w = 0.8 / max(len(speeds), 1)
    x = np.arange(len(shapes))
    for k, v in enumerate(speeds):
        vals = [row[k] if isinstance(row[k], float) else np.nan for row in rows]
        pos = x + (k - (len(speeds) - 1) / 2) * w
        ax.bar(pos, vals, w, label=f"{v:g}")
        for p, row in zip(pos, rows):
            if row[k] == "unusable":
                ax.text(p, 0.02, "unusable", rotation=90, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, shapes)
    ax.set_xlabel("shape")
    ax.set_ylabel("RMSE [deg]")
    ax.legend(title="speed", fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    _save(fig, path)
