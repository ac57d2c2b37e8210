"""Marker IK speed and agreement: OpenSim 4.6's InverseKinematicsTool and imukin side by side, in one run.

Usage: nice .venv/bin/python benchmarks/bench_marker_ik.py [--repeats N] [--opensim-repeats N] [--long-frames N]
Reads ../shared/data/gait2354 (subject01_Setup_IK.xml: subject01_simbody.osim, walk1, 0.4-1.6 s).
Prints a markdown table: OpenSim's tool (whole run) and its solver alone (InverseKinematicsSolver.track per
frame, the tool's loop), imukin batch and streaming, the end-to-end run of both, frames/s and ratios; then the
agreement with OpenSim (angles, cost, marker errors). Then the same on longer trials, so that fixed costs
weigh less: the whole walk1 trial (151 frames) and walk1 tiled to ``--long-frames`` frames (forwards, then
backwards, ..., each copy with 0.3 mm of seeded Gaussian noise on every marker; written as a TRC that both
read), one OpenSim run each (``--long-opensim-repeats``).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
GAIT = ROOT.parent / "shared" / "data" / "gait2354"
SETUP = GAIT / "subject01_Setup_IK.xml"


def read_trc(path):
    from imukin.io.markers import read_trc as rt
    tab = rt(path)
    return tab.time_s, tab.names, tab.positions_m


def setup_for(setup_text: str, trc: Path, t0: float, t1: float) -> str:
    """The setup on another marker file and time range."""
    import re
    s = re.sub(r"<marker_file>[^<]*</marker_file>", f"<marker_file>{trc.name}</marker_file>", setup_text)
    return re.sub(r"<time_range>[^<]*</time_range>", f"<time_range> {t0!r} {t1!r}</time_range>", s)


def opensim_tool(osim, setup_text, out_dir: Path, trc: Path = GAIT / "subject01_walk1.trc") -> float:
    """The whole InverseKinematicsTool run (model loading included) [s]."""
    for f in (GAIT / "subject01_simbody.osim", trc):
        if not (out_dir / f.name).exists():
            shutil.copy(f, out_dir / f.name)
    setup = out_dir / "setup.xml"
    setup.write_text(setup_text.replace("<model_file>subject01_simbody.osim",
                                        f"<model_file>{out_dir / 'subject01_simbody.osim'}"))
    tool = osim.InverseKinematicsTool(str(setup))
    tool.setResultsDir(str(out_dir))
    tool.setOutputMotionFileName(str(out_dir / "out.mot"))
    t = time.perf_counter()
    tool.run()
    return time.perf_counter() - t


CPU: list[float] = []  # CPU seconds [s] of the last OpenSim solver runs (process time, all threads)


def opensim_solver(osim, st, t0, t1, trc: Path = GAIT / "subject01_walk1.trc") -> tuple[float, int]:
    """OpenSim's solver alone: InverseKinematicsSolver.assemble, then track on every frame, as the tool's loop
    (seconds for the track loop, frames)."""
    model = osim.Model(str(GAIT / "subject01_simbody.osim"))
    s = model.initSystem()
    mw = osim.SetMarkerWeights()
    for m, w in st.marker_weights.items():
        mw.cloneAndAppend(osim.MarkerWeight(m, w))
    cref = osim.SimTKArrayCoordinateReference()
    for c in st.coordinate_tasks:
        if c.apply:
            v = model.getCoordinateSet().get(c.name).getDefaultValue() if c.value_type == "default_value" else c.value
            r = osim.CoordinateReference(c.name, osim.Constant(v))
            r.setWeight(c.weight)
            cref.push_back(r)
    mref = osim.MarkersReference(str(trc), mw)
    solver = osim.InverseKinematicsSolver(model, mref, cref, st.constraint_weight)
    solver.setAccuracy(st.accuracy)
    times = np.array(list(mref.getMarkerTable().getIndependentColumn()))
    a, b = int(np.argmin(abs(times - t0))), int(np.argmin(abs(times - t1)))
    s.setTime(times[a])
    solver.assemble(s)
    t, c = time.perf_counter(), time.process_time()
    for i in range(a, b + 1):
        s.setTime(times[i])
        solver.track(s)
    CPU.append(time.process_time() - c)
    return time.perf_counter() - t, b - a + 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30, help="imukin batch repeats in all (median)")
    ap.add_argument("--opensim-repeats", type=int, default=3, help="OpenSim repeats (median)")
    ap.add_argument("--long-frames", type=int, default=1208, help="frames of the tiled trial (0: none)")
    ap.add_argument("--long-opensim-repeats", type=int, default=1, help="OpenSim repeats on the longer trials")
    a = ap.parse_args()
    import opensim as osim
    osim.Logger.setLevelString("Error")
    from imukin.ik.markers import CoordinateTask, MarkerIK, MarkerIKSettings
    from imukin.io import read_mot
    from imukin.io.marker_setup import read_marker_ik_setup
    from imukin.model import load_osim
    st = read_marker_ik_setup(SETUP)
    model = load_osim(GAIT / "subject01_simbody.osim")
    t, names, P = read_trc(GAIT / "subject01_walk1.trc")
    i0, i1 = int(np.argmin(abs(t - st.time_range[0]))), int(np.argmin(abs(t - st.time_range[1])))
    sel = slice(i0, i1 + 1)
    n = i1 - i0 + 1
    tasks = [CoordinateTask(c.name, c.weight, value=c.value if c.value_type == "manual_value" else None)
             for c in st.coordinate_tasks if c.apply]
    ik = MarkerIK(model, st.marker_weights, tasks, MarkerIKSettings(constraint_weight=st.constraint_weight))
    ik.solve(t[sel][:3], P[sel][:3], names)  # compiled kernels loaded outside the timing
    # interleave imukin and OpenSim so that both see the same load
    batch, os_tool, os_solver, e2e, lat, batch_cpu = [], [], [], [], [], []
    CPU.clear()
    tmp = Path(tempfile.mkdtemp())
    from imukin.workflow import run_marker_ik_setup
    per = max(1, a.repeats // a.opensim_repeats)
    for r in range(a.opensim_repeats):
        d = tmp / f"os{r}"
        d.mkdir()
        os_tool.append(opensim_tool(osim, SETUP.read_text(), d))
        os_solver.append(opensim_solver(osim, st, *st.time_range)[0])
        for _ in range(per):
            t1, c1 = time.perf_counter(), time.process_time()
            res = ik.solve(t[sel], P[sel], names)
            batch.append(time.perf_counter() - t1)
            batch_cpu.append(time.process_time() - c1)
        s = ik.streaming(marker_names=names)
        for i in range(i0, i1 + 1):
            t1 = time.perf_counter()
            s.update(P[i])
            lat.append(time.perf_counter() - t1)
        e = tmp / f"im{r}"
        t1 = time.perf_counter()
        run_marker_ik_setup(SETUP, results_dir=e)
        e2e.append(time.perf_counter() - t1)
    ref = read_mot(tmp / "os0" / "out.mot")
    err = read_mot(tmp / "os0" / "subject01_ik_marker_errors.sto")
    os_cpu = list(CPU)  # before the longer trials add theirs
    longer = longer_trials(a, osim, st, ik, t, names, P, tmp, run_marker_ik_setup)
    shutil.rmtree(tmp)
    fps_tool = n / statistics.median(os_tool)
    fps_solver = n / statistics.median(os_solver)
    fps_b = n / statistics.median(batch)
    fps_s = 1 / np.median(lat)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# marker IK benchmark {time.strftime('%Y-%m-%d %H:%M')} on {platform.node()} "
          f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average {load:.1f}), "
          f"gait2354 subject01 walk1 {st.time_range[0]:g}-{st.time_range[1]:g} s: {n} frames, "
          f"{len(res.marker_names)} markers, {len(ik.free)} free coordinates")
    print("\n| solver | median time [s] | frames/s | ratio to OpenSim's solver |\n|---|---|---|---|")
    print(f"| OpenSim 4.6 InverseKinematicsTool, whole run (median of {len(os_tool)}) | {statistics.median(os_tool):.3f} "
          f"| {fps_tool:,.0f} | {fps_tool / fps_solver:.2f}x |")
    print(f"| OpenSim 4.6 InverseKinematicsSolver, assemble + track per frame (median of {len(os_solver)}) | "
          f"{statistics.median(os_solver):.3f} | {fps_solver:,.0f} | 1 |")
    print(f"| imukin MarkerIK.solve, batch (median of {len(batch)}) | {statistics.median(batch):.4f} | {fps_b:,.0f} | "
          f"{fps_b / fps_solver:,.0f}x |")
    print(f"| imukin streaming update(), per frame ({len(lat)} frames) | median {np.median(lat) * 1e3:.3f} ms, p99 "
          f"{np.percentile(lat, 99) * 1e3:.3f} ms | {fps_s:,.0f} | {fps_s / fps_solver:,.0f}x |")
    print(f"| CPU time (process time): OpenSim's solver {statistics.median(os_cpu):.3f} s, imukin batch "
          f"{statistics.median(batch_cpu):.4f} s | | | {statistics.median(os_cpu) / statistics.median(batch_cpu):,.0f}x |")
    if e2e:
        print(f"| imukin run_marker_ik_setup, whole run (`imukin opensim ik`, median of {len(e2e)}) | "
              f"{statistics.median(e2e):.3f} | {n / statistics.median(e2e):,.0f} | "
              f"{statistics.median(os_tool) / statistics.median(e2e):,.1f}x OpenSim's whole run |")
    if longer:
        print("\n| trial | frames | OpenSim tool, whole run [s] | OpenSim solver [frames/s] | imukin batch [frames/s] "
              "| batch / OpenSim's solver | same in CPU time | imukin whole run [s] | whole run / OpenSim's whole run |\n"
              "|---|---|---|---|---|---|---|---|---|")
        for row in longer:
            print("| " + " | ".join(row) + " |")
    rot = res.rotational
    q_ref = np.column_stack([np.radians(ref.column(c)) if rot[k] else ref.column(c)
                             for k, c in enumerate(model.coordinate_names)])
    d = res.q - q_ref
    d[:, rot] = np.degrees(d[:, rot])
    c_ref = ik.cost(q_ref, P[sel], names)
    print(f"\nagreement with OpenSim 4.6 (accuracy {st.accuracy:g}): worst coordinate RMS "
          f"{np.sqrt(np.mean(d ** 2, axis=0)).max():.4f} deg, max {np.abs(d).max():.4f} deg; imukin cost - OpenSim's "
          f"cost: max {np.max(res.cost - c_ref):.2e}, min {np.min(res.cost - c_ref):.2e}; marker error RMS column "
          f"max diff {1e3 * np.abs(res.rms_m - err.column('marker_error_RMS')).max():.4f} mm, max column "
          f"{1e3 * np.abs(res.max_m - err.column('marker_error_max')).max():.4f} mm")


def tiled(t, P, n_frames: int, noise_m: float = 3e-4, seed: int = 11):
    """walk1 forwards, backwards, forwards, ... to n_frames, each copy with seeded noise [m]; time at the
    trial's rate from 0."""
    rng = np.random.default_rng(seed)
    parts, k = [], 0
    while sum(len(p) for p in parts) < n_frames:
        c = P if k % 2 == 0 else P[::-1]
        parts.append(c + rng.normal(0.0, noise_m, c.shape))
        k += 1
    Q = np.concatenate(parts)[:n_frames]
    dt = float(np.median(np.diff(t)))
    return np.arange(n_frames) * dt, Q


def longer_trials(a, osim, st, ik, t, names, P, tmp: Path, run_marker_ik_setup) -> list[list[str]]:
    """The whole walk1 trial and walk1 tiled to a.long_frames: OpenSim's tool and solver, imukin batch and
    whole run (medians)."""
    from imukin.io.markers import MarkerTable, write_trc
    trials = [("walk1, whole trial", GAIT / "subject01_walk1.trc", t, P)]
    if a.long_frames > 0:
        tl, Pl = tiled(t, P, a.long_frames)
        trc = tmp / "walk1_tiled.trc"
        write_trc(MarkerTable(tl, names, Pl, rate_hz=1.0 / float(np.median(np.diff(t)))), trc)
        trials.append((f"walk1 tiled, 0.3 mm noise", trc, tl, Pl))
    rows = []
    for label, trc, tt, PP in trials:
        n = len(tt)
        text = setup_for(SETUP.read_text(), trc, float(tt[0]), float(tt[-1]))
        setup = tmp / f"setup_{trc.stem}.xml"
        setup.write_text(text.replace("<model_file>subject01_simbody.osim",
                                      f"<model_file>{GAIT / 'subject01_simbody.osim'}"))
        if trc.parent != tmp:
            shutil.copy(trc, tmp / trc.name)
        os_tool, os_solver, batch, e2e, bcpu = [], [], [], [], []
        CPU.clear()
        for r in range(a.long_opensim_repeats):
            d = tmp / f"long_{trc.stem}_{r}"
            d.mkdir()
            os_tool.append(opensim_tool(osim, text, d, trc))
            os_solver.append(opensim_solver(osim, st, float(tt[0]), float(tt[-1]), trc)[0])
            for _ in range(3):
                t1, c1 = time.perf_counter(), time.process_time()
                ik.solve(tt, PP, names)
                batch.append(time.perf_counter() - t1)
                bcpu.append(time.process_time() - c1)
            e = tmp / f"long_im_{trc.stem}_{r}"
            t1 = time.perf_counter()
            run_marker_ik_setup(setup, results_dir=e)
            e2e.append(time.perf_counter() - t1)
        ot, osv, b, w = (statistics.median(x) for x in (os_tool, os_solver, batch, e2e))
        rows.append([label, f"{n}", f"{ot:.2f}", f"{n / osv:,.0f}", f"{n / b:,.0f}", f"{osv / b:,.0f}x",
                     f"{statistics.median(CPU) / statistics.median(bcpu):,.0f}x", f"{w:.3f}", f"{ot / w:,.1f}x"])
    return rows


if __name__ == "__main__":
    main()
