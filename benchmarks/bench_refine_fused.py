"""Movement refinement on VQF-fused data (raw signals, mems-industrial errors; tests/calibration/sixd_sim.py):
static + heading against + movement without (bias_margin=0) and with the bias guard (default), walking 10 s,
calibration pose perfect or off the default pose by random coordinate offsets (SD MIS deg on the 13 coordinates,
knee flexed, faded out over 1.5-2.0 s). Mean RMSE over the 13 coordinates [deg] and the worst coordinate change.

Usage: nice .venv/bin/python benchmarks/bench_refine_fused.py [--seeds 0 1 2] [--mispose 0 3] [--6d]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import tests.calibration.mispose as M  # noqa: E402
import tests.calibration.sixd_sim as S  # noqa: E402
from imukin.calibration import CalibrationSettings, refine_heading, refine_sensor_headings  # noqa: E402
from imukin.calibration.refine import RefineSettings, refine_mountings  # noqa: E402


def posed(motion, mis_deg, seed):
    """``motion`` with the calibration pose (t <= 1.5 s) off the default pose, faded out by 2.0 s."""
    out = dataclasses.replace(motion, values=motion.values.copy())
    rng = np.random.default_rng(500 + seed)
    t = out.time_s
    ramp = np.where(t <= 1.5, 1.0, np.where(t >= 2.0, 0.0, 0.5 * (1 + np.cos(np.pi * (t - 1.5) / 0.5))))
    for j in M.JOINTS:
        k = out.labels.index(j)
        off = rng.normal(0, mis_deg)
        if j.startswith("knee"):
            off = abs(off) * np.sign(np.mean(out.values[:, k]))
        out.values[:, k] += off * ramp
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--mispose", type=float, nargs="+", default=[0.0, 3.0])
    ap.add_argument("--6d", dest="six", action="store_true", help="6D fusion with per-sensor headings")
    a = ap.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    truth, model = M.models(Path(tempfile.mkdtemp()))
    base = M.walking_motion(walk_s=10.0)
    print("| mis-pose | seed | static+heading | +movement, no guard | +movement, guard | worst change no guard | "
          "worst change guard | directions kept |\n|---|---|---|---|---|---|---|---|")
    for mis in a.mispose:
        for seed in a.seeds:
            motion = posed(base, mis, seed) if mis else base
            sim = S.raw_trial(truth, motion, seed=seed)
            tab = S.with_raw(S.fused(sim, not a.six), sim)
            st = CalibrationSettings(tuple(np.radians(S.SO_DEG)), "pelvis_imu", "x", heading="horizontal",
                                     static_window_s=(0.0, 1.5))
            if a.six:
                ps = refine_sensor_headings(model, tab, st, use_raw=True)
                st = dataclasses.replace(st, sensor_heading_rad=ps.sensor_heading_rad)
            head = refine_heading(model, tab, st).calibration
            e0 = M.rmse(M.solve(model, tab, head), motion)
            res = []
            for margin in (0.0, RefineSettings().bias_margin):
                mv = refine_mountings(model, tab, head, settings=RefineSettings(bias_margin=margin),
                                      static_window_s=st.static_window_s)
                res.append((M.rmse(M.solve(model, tab, mv.calibration), motion), mv))
            worst = [f"{(e - e0).max():+.2f} ({M.JOINTS[int(np.argmax(e - e0))]})" for e, _ in res]
            print(f"| {mis:g} | {seed} | {e0.mean():.3f} | {res[0][0].mean():.3f} | {res[1][0].mean():.3f} | "
                  f"{worst[0]} | {worst[1]} | {res[1][1].directions_kept} of {res[1][1].directions_observed} |",
                  flush=True)


if __name__ == "__main__":
    main()
