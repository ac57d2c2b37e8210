"""Mis-posed calibration: static only, + heading refinement, + movement refinement, against OpenSense with its
heading removed by hand; and the functional hinge axis of the real dual-IMU joint against the optical one.

Scenarios (tests/calibration/mispose.py): imukin's lower-limb model, every sensor mis-posed by MIS deg about a
random axis during the static window (0-1.5 s), walking (8 s) or sit-to-stand, orientation noise 1 deg/axis,
optionally each sensor's heading wandering by up to 3 deg (magnetic disturbance). Per coordinate RMSE [deg] over
the movement, mean over the seeds.

Usage: nice .venv/bin/python benchmarks/bench_calibration.py [--seeds 10] [--mispose 0 3 6]
       [--motions walking sit-to-stand] [--mag 0 3] [--axes-only]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import tests.calibration.mispose as M  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "dual_imu_joint"
METHODS = ("static", "static+heading", "static+heading+movement", "opensense-by-hand")


def scenario(truth, model, motion, mis, mag, seeds):
    acc = {m: [] for m in METHODS}
    t = time.perf_counter()
    for seed in range(seeds):
        tab = M.data(truth, motion, mispose_deg=mis, seed=seed, mag_deg=mag)
        hand = M.data(truth, motion, mispose_deg=mis, seed=seed, mag_deg=mag, heading_deg=0.0)
        out = M.methods(model, truth, motion, tab, hand)
        for m in METHODS:
            acc[m].append(out[m][0])
    return {m: np.mean(v, axis=0) for m, v in acc.items()}, (time.perf_counter() - t) / seeds


def table(res, title):
    ref = res["opensense-by-hand"]
    lines = [f"\n{title}\n", "| coordinate | " + " | ".join(METHODS) + " | movement - OpenSense |",
             "|---|" + "---|" * (len(METHODS) + 1)]
    for k, j in enumerate(M.JOINTS):
        lines.append(f"| {j} | " + " | ".join(f"{res[m][k]:.2f}" for m in METHODS)
                     + f" | {res['static+heading+movement'][k] - ref[k]:+.2f} |")
    lines.append("| **mean** | " + " | ".join(f"{res[m].mean():.3f}" for m in METHODS)
                 + f" | ratio {res['static+heading+movement'].mean() / ref.mean():.3f} |")
    return lines


def axes():
    from imukin.apps.dual_imu_bench import load_trial
    from imukin.calibration import functional_axes
    lines = ["\nreal dual-IMU joints: functional axes against the axes the Vicon orientations show\n",
             "| trial | from | angle to optical axis 1 [deg] | axis 2 [deg] | fit residual | range [deg] |",
             "|---|---|---|---|---|---|"]
    for f in sorted(DATA.glob("data_[12]D_*.mat")):
        rate, a1, g1, a2, g2, q1, q2, dof = load_trial(f)
        opt = functional_axes(q1=q1, q2=q2, dof=dof, joint=f.stem)
        cands = [("Vicon orientations", opt)]
        if dof == 1:
            cands.append(("gyroscopes", functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=rate, joint=f.stem,
                                                        hint1=opt.axis1)))
        for name, fa in cands:
            ang = [np.degrees(np.arccos(np.clip(abs(a @ b), -1, 1))) for a, b in ((fa.axis1, opt.axis1),
                                                                                 (fa.axis2, opt.axis2))]
            lines.append(f"| {f.stem} ({dof}-DOF) | {name} | {ang[0]:.2f} | {ang[1]:.2f} | "
                         f"{fa.residual:.3g} {fa.residual_unit} | {', '.join(f'{r:.0f}' for r in fa.range_deg)} |")
    return lines


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--mispose", type=float, nargs="+", default=[0.0, 3.0, 6.0])
    ap.add_argument("--motions", nargs="+", default=["walking", "sit-to-stand"])
    ap.add_argument("--mag", type=float, nargs="+", default=[0.0, 3.0])
    ap.add_argument("--axes-only", action="store_true")
    a = ap.parse_args()
    out = axes()
    print("\n".join(out), flush=True)
    if a.axes_only:
        return
    warnings.simplefilter("ignore", UserWarning)
    d = Path(tempfile.mkdtemp())
    truth, model = M.models(d)
    motions = {"walking": M.walking_motion, "sit-to-stand": M.sit_to_stand_motion}
    for mname in a.motions:
        motion = motions[mname]()
        for mis in a.mispose:
            for mag in a.mag:
                res, per = scenario(truth, model, motion, mis, mag, a.seeds)
                title = (f"{mname}, mis-pose {mis:g} deg, noise 1 deg/axis, magnetic heading wander {mag:g} deg; "
                         f"RMSE [deg], mean of {a.seeds} seeds ({per:.1f} s per seed for all four)")
                print("\n".join(table(res, title)), flush=True)


if __name__ == "__main__":
    main()
