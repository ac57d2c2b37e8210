"""Marker gap filling on real trials: cut artificial gaps into complete trajectories, fill them, compare with
the withheld true positions. RMSE [mm] of the 3-D position over the gap frames, per method and gap length,
beside linear interpolation and kineticstoolkit (``TimeSeries.fill_missing_samples`` linear and cubic, and
its rigid-cluster reconstruction ``kinematics.create_cluster`` + ``track_cluster``).

Trials: gait2354 walk and static (60 Hz, 41 / 49 markers; docs/segments_gait2354.toml), the 5-segment
chain (30 Hz, 4 markers per segment; its straight-line pre-filled occlusions are set NaN and no artificial
gap comes within 2 frames of them). One gap per fill: one marker, its frames cut, all else as recorded.

Usage: nice .venv/bin/python benchmarks/bench_gapfill.py [--positions 8] [--markdown]
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from datetime import date
from pathlib import Path

import numpy as np

from imukin.io.markers import read_trc
from imukin.signal.markers import fill_gaps, read_segments

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
LENGTHS = (5, 10, 20, 40, 80, 120)
METHODS = ("linear", "ktk-linear", "ktk-cubic", "spline", "pattern", "rigid", "ktk-cluster", "pca", "auto")


def chain_trial():
    """(names, rate_hz, positions (N, 20, 3) m, occluded (N,) bool, segments)."""
    path = SHARED / "chain" / "trial1" / "omc.csv"
    with open(path) as f:
        f.readline()
        f.readline()
        hdr = f.readline().strip().split(",")
        data = np.genfromtxt(f, delimiter=",", filling_values=np.nan)
    names = [f"seg{s}_marker{k}" for s in range(1, 6) for k in range(1, 5)]
    cols = np.array([[hdr.index(f"{nm}_{c}") for c in "xyz"] for nm in names])
    occluded = np.zeros(len(data), bool)
    for s in range(1, 6):
        occluded |= np.isnan(data[:, hdr.index(f"seg{s}_quat_w")])
    segments = {f"seg{s}": names[4 * (s - 1):4 * s] for s in range(1, 6)}
    return names, 30.0, data[:, cols], occluded, segments


def trials():
    out = []
    seg_file = ROOT / "docs" / "segments_gait2354.toml"
    for stem in ("subject01_walk1", "subject01_static"):
        t = read_trc(SHARED / "gait2354" / f"{stem}.trc")
        out.append((stem, list(t.names), t.rate_hz, t.positions_m, np.zeros(t.n_frames, bool),
                    read_segments(seg_file, t.names)))
    names, rate, pos, occ, seg = chain_trial()
    pos = pos.copy()
    pos[occ] = np.nan
    out.append(("chain trial1", names, rate, pos, occ, seg))
    return out


def placements(n_frames, occluded, length, k, rng):
    """k gap starts of ``length`` frames, interior with 2 clean frames each side, none touching an occlusion."""
    bad = np.convolve(occluded.astype(float), np.ones(2 * 2 + 1), mode="same") > 0
    ok = [a for a in range(3, n_frames - length - 3) if not bad[a - 3:a + length + 3].any()]
    if not ok:
        return []
    return sorted(rng.choice(ok, size=min(k, len(ok)), replace=False).tolist())


def linear_fill(pos, j, a, b):
    x = np.arange(pos.shape[0])
    good = ~np.isnan(pos[:, j, 0])
    return np.column_stack([np.interp(np.arange(a, b), x[good], pos[good, j, c]) for c in range(3)])


def ktk_timeseries(pos, names, rate):
    import kineticstoolkit as ktk
    ts = ktk.TimeSeries(time=np.arange(pos.shape[0]) / rate)
    for j, nm in enumerate(names):
        ts.data[nm] = np.column_stack([pos[:, j], np.ones(pos.shape[0])])  # ktk points are (N, 4) homogeneous
    return ts


def ktk_fill(pos, names, rate, j, a, b, method):
    ts = ktk_timeseries(pos[:, [j]], [names[j]], rate)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = ts.fill_missing_samples(0, method=method)
    return out.data[names[j]][a:b, :3]


def ktk_cluster(pos, names, rate, j, a, b, segments):
    import kineticstoolkit as ktk
    seg = [s for s in segments.values() if names[j] in s]
    if not seg or len(seg[0]) < 4:
        return None
    idx = [names.index(x) for x in seg[0]]
    ts = ktk_timeseries(pos[:, idx], list(seg[0]), rate)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cluster = ktk.kinematics.create_cluster(ts, names=list(seg[0]))  # mean local shape over complete frames
        out = ktk.kinematics.track_cluster(ts, cluster)
    v = out.data[names[j]][a:b, :3]
    return None if np.isnan(v).any() else v


def run_trial(name, names, rate, pos, occluded, segments, k, rng, with_ktk, rigid_only=False):
    """{method: {length: (sum of squared errors [m^2], frames, filled gaps, gaps)}}; gaps in markers of the
    segments (``rigid_only``: of segments with >= 4 markers, where a rigid-body fill is possible)."""
    seg_of = {m: s for s, ms in segments.items() for m in ms if not rigid_only or len(ms) >= 4}
    cands = [j for j, nm in enumerate(names) if nm in seg_of and not np.isnan(pos[:, j]).all()]
    acc = {m: {L: [0.0, 0, 0, 0] for L in LENGTHS} for m in METHODS}
    secs = {m: 0.0 for m in METHODS}
    for L in LENGTHS:
        for a in placements(pos.shape[0], occluded, L, k, rng):
            j = int(rng.choice(cands))
            b = a + L
            cut = pos.copy()
            cut[a:b, j] = np.nan
            truth = pos[a:b, j]
            for m in METHODS:
                if m.startswith("ktk") and not with_ktk:
                    continue
                t0 = time.perf_counter()
                if m == "linear":
                    v = linear_fill(cut, j, a, b)
                elif m == "ktk-linear":
                    v = ktk_fill(cut, names, rate, j, a, b, "linear")
                elif m == "ktk-cubic":
                    v = ktk_fill(cut, names, rate, j, a, b, "cubic")
                elif m == "ktk-cluster":
                    v = ktk_cluster(cut, names, rate, j, a, b, segments)
                else:
                    meth = "spline" if m == "spline" else m
                    r = fill_gaps(cut, method=meth, max_gap_frames=L if m == "spline" else 20,
                                  segments=segments if m != "spline" else None, rate_hz=rate, names=names)
                    v = r.positions[a:b, j]
                    v = None if np.isnan(v).any() else v
                secs[m] += time.perf_counter() - t0
                c = acc[m][L]
                c[3] += 1
                if v is not None:
                    c[0] += float(np.sum((v - truth) ** 2))
                    c[1] += L
                    c[2] += 1
    return acc, secs


def table(name, acc, with_ktk):
    head = "| method | " + " | ".join(f"{L} fr" for L in LENGTHS) + " |"
    lines = [head, "|---|" + "---|" * len(LENGTHS)]
    for m in METHODS:
        if m.startswith("ktk") and not with_ktk:
            continue
        cells = []
        for L in LENGTHS:
            sse, nf, filled, total = acc[m][L]
            if total == 0:
                cells.append("")
            elif filled == 0:
                cells.append(f"- (0/{total})")
            else:
                rm = 1000 * np.sqrt(sse / nf)
                cells.append((f"{rm:.2f}" if rm >= 0.1 else f"{rm:.1e}") + ("" if filled == total else f" ({filled}/{total})"))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--positions", type=int, default=8, help="gaps per trial and length")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-ktk", action="store_true")
    a = ap.parse_args()
    with_ktk = not a.no_ktk
    if with_ktk:
        from importlib.metadata import version
        ktk_version = version("kineticstoolkit")
    print(f"# bench_gapfill {date.today()} {platform.machine()} {platform.python_version()}, "
          f"{a.positions} gaps per trial and length, seed {a.seed}"
          + (f", kineticstoolkit {ktk_version}" if with_ktk else ""))
    runs = []
    for trial in trials():
        runs.append((trial, False))
        if trial[0].startswith("subject01"):
            runs.append((trial, True))  # the feet: the segments of >= 4 markers, where rigid fill applies
    for (name, names, rate, pos, occ, seg), rigid_only in runs:
        rng = np.random.default_rng(a.seed)
        acc, secs = run_trial(name, names, rate, pos, occ, seg, a.positions, rng, with_ktk, rigid_only)
        which = "gaps in foot markers only (6-marker segments)" if rigid_only else "gaps in any segment's markers"
        print(f"\n## {name}: {pos.shape[0]} frames at {rate:g} Hz, {pos.shape[1]} markers, {which}; RMSE [mm] "
              "(filled/cut when not all)")
        print("\n".join(table(name, acc, with_ktk)))
        n = sum(acc["auto"][L][3] for L in LENGTHS)
        print("time per fill [ms]: " + ", ".join(f"{m} {1000 * secs[m] / max(n, 1):.1f}" for m in METHODS
                                                 if with_ktk or not m.startswith("ktk")))


if __name__ == "__main__":
    main()
