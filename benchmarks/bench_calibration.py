"""Mis-posed calibration: static only, + heading refinement, + movement refinement, against OpenSense with its
heading removed by hand; and the functional hinge axis of the real dual-IMU joint against the optical one.

The last column is a bound, not a method: every leg sensor's mounting exact (fitted to the true poses), pelvis
and torso static + heading; no refinement from the data can beat it (``leg_oracle``).

Scenarios (tests/calibration/mispose.py): imukin's lower-limb model, every sensor mis-posed by MIS deg about a
random axis during the static window (0-1.5 s), walking (8 s) or sit-to-stand, orientation noise 1 deg/axis,
optionally each sensor's heading wandering by up to 3 deg (magnetic disturbance). Per coordinate RMSE [deg] over
the movement, mean over the seeds.

Usage: nice .venv/bin/python benchmarks/bench_calibration.py [--seeds 10] [--mispose 0 3 6]
       [--motions walking sit-to-stand] [--mag 0 3] [--axes-only] [--observable]
       nice .venv/bin/python benchmarks/bench_calibration.py --sixd [--seeds 10] [--motions walking sit-to-stand]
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
BOUND = "bound: leg mountings exact"
OBSERVABLE = "observable part exact"
LEG_BODIES = ("femur", "tibia", "talus", "calcn", "toes")


def leg_oracle(model, motion, table, cal):
    """RMSE per coordinate when every leg sensor's mounting is the exact one (what the movement shows, fitted
    to the true poses: more than any estimate from the data can know, since it includes each sensor's rotation
    about its hinge axes) and the pelvis and torso sensors keep ``cal``'s (static + heading). A lower bound
    on the error of any refinement of the leg mountings; the pelvis and torso mountings, joined to the rest
    only through 3-DOF joints, are not observable from the movement at all."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    from imukin.rotation import quat_to_matrix
    from imukin.simulate.orientations import motion_to_q
    mov = motion.time_s >= M.STATIC_S
    q = motion_to_q(model, motion)[mov]
    names = list(table.names)
    Rb, _ = model.forward_kinematics(q, [cal.body_of[s] for s in names])
    R_bs = dict(cal.R_body_sensor)
    for k, s in enumerate(names):
        if any(b in cal.body_of[s] for b in LEG_BODIES):
            Rm = cal.data_rotation(s) @ quat_to_matrix(table.sensors[s].quat[mov])
            R_bs[s] = Rotation.from_matrix(np.einsum("nji,njk->nik", Rb[:, k], Rm)).mean().as_matrix()
    return M.rmse(M.solve(model, table, dataclasses.replace(cal, R_body_sensor=R_bs)), motion)


def observable_oracle(model, truth, motion, table, cal, mis, mag, seed):
    """RMSE per coordinate with the observable part of every mounting error exact: the refinement run on the
    same trial without noise and without the bias guard (which then finds that part exactly), its correction
    applied to ``cal`` (static + heading of the noisy trial). The best any estimate of the observable part can do."""
    import dataclasses

    from imukin.calibration import CalibrationSettings, refine_heading
    from imukin.calibration.refine import RefineSettings, refine_mountings
    st = CalibrationSettings(M.SO, "pelvis_imu", "x", heading="horizontal", static_window_s=(0.0, 1.5))
    clean = M.data(truth, motion, mispose_deg=mis, seed=seed, mag_deg=mag, noise_deg=0.0)
    hc = refine_heading(model, clean, st).calibration
    rc = refine_mountings(model, clean, hc, settings=RefineSettings(bias_margin=0),
                          static_window_s=st.static_window_s).calibration
    R = {s: cal.R_body_sensor[s] @ (hc.R_body_sensor[s].T @ rc.R_body_sensor[s]) for s in cal.R_body_sensor}
    return M.rmse(M.solve(model, table, dataclasses.replace(cal, R_body_sensor=R)), motion)


def scenario(truth, model, motion, mis, mag, seeds, observable=False):
    acc = {m: [] for m in (*METHODS, BOUND, *((OBSERVABLE,) if observable else ()))}
    t = time.perf_counter()
    for seed in range(seeds):
        tab = M.data(truth, motion, mispose_deg=mis, seed=seed, mag_deg=mag)
        hand = M.data(truth, motion, mispose_deg=mis, seed=seed, mag_deg=mag, heading_deg=0.0)
        out = M.methods(model, truth, motion, tab, hand)
        for m in METHODS:
            acc[m].append(out[m][0])
        acc[BOUND].append(leg_oracle(model, motion, tab, out["static+heading"][1]))
        if observable:
            acc[OBSERVABLE].append(observable_oracle(model, truth, motion, tab, out["static+heading"][1], mis, mag,
                                                     seed))
    return {m: np.mean(v, axis=0) for m, v in acc.items()}, (time.perf_counter() - t) / seeds


def table(res, title):
    ref = res["opensense-by-hand"]
    cols = (*METHODS, BOUND, *((OBSERVABLE,) if OBSERVABLE in res else ()))
    lines = [f"\n{title}\n", "| coordinate | " + " | ".join(cols) + " | movement - OpenSense |",
             "|---|" + "---|" * (len(cols) + 1)]
    for k, j in enumerate(M.JOINTS):
        lines.append(f"| {j} | " + " | ".join(f"{res[m][k]:.2f}" for m in cols)
                     + f" | {res['static+heading+movement'][k] - ref[k]:+.2f} |")
    lines.append("| **mean** | " + " | ".join(f"{res[m].mean():.3f}" for m in cols)
                 + f" | ratio {res['static+heading+movement'].mean() / ref.mean():.3f} (bound "
                   f"{res[BOUND].mean() / ref.mean():.3f}) |")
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


def sixd(seeds, motion_names):
    """Whole-body 6D (VQF without magnetometer: every sensor its own heading) against 9D on the same trial."""
    import tests.calibration.sixd_sim as S
    d = Path(tempfile.mkdtemp())
    truth, model = M.models(d)
    motions = {"walking": lambda: M.walking_motion(walk_s=10.0), "sit-to-stand": M.sit_to_stand_motion}
    cases = [("9D", True, None), ("6D, no per-sensor heading", False, None),
             ("6D, per-sensor heading (accelerometers)", False, "raw")]
    lines = []
    for mname in motion_names:
        motion = motions[mname]()
        for refine in (False, True):
            res = {c[0]: [] for c in cases}
            for seed in range(seeds):
                sim = S.raw_trial(truth, motion, seed=seed)
                for name, mag, ps in cases:
                    res[name].append(S.errors(model, truth, motion, seed, mag=mag, per_sensor=ps, refine=refine,
                                              sim=sim))
            means = {k: np.array([r.mean() for r in v]) for k, v in res.items()}
            ratio = means[cases[2][0]] / means["9D"]
            lines += [f"\n{mname}, {'static+heading+movement' if refine else 'static+heading'}, mems-industrial "
                      f"errors, VQF; mean RMSE over the 13 coordinates [deg], {seeds} seeds\n",
                      "| case | median | min | max |", "|---|---|---|---|"]
            lines += [f"| {k} | {np.median(v):.3f} | {v.min():.3f} | {v.max():.3f} |" for k, v in means.items()]
            lines.append(f"| 6D per-sensor / 9D ratio | {np.median(ratio):.2f} | {ratio.min():.2f} | {ratio.max():.2f} |")
            per = {k: np.median(np.array(v), axis=0) for k, v in res.items()}
            lines += ["", "| coordinate | " + " | ".join(per) + " |", "|---|" + "---|" * len(per)]
            lines += [f"| {j} | " + " | ".join(f"{per[k][i]:.2f}" for k in per) + " |" for i, j in enumerate(M.JOINTS)]
            print("\n".join(lines[-(len(M.JOINTS) + len(means) + 7):]), flush=True)
    return lines


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--mispose", type=float, nargs="+", default=[0.0, 3.0, 6.0])
    ap.add_argument("--motions", nargs="+", default=["walking", "sit-to-stand"])
    ap.add_argument("--mag", type=float, nargs="+", default=[0.0, 3.0])
    ap.add_argument("--axes-only", action="store_true")
    ap.add_argument("--observable", action="store_true",
                    help="also the column 'observable part exact' (one more refinement per seed, on noise-free data)")
    ap.add_argument("--sixd", action="store_true", help="only the whole-body 6D vs 9D comparison")
    a = ap.parse_args()
    if a.sixd:
        warnings.simplefilter("ignore", UserWarning)
        sixd(a.seeds, a.motions)
        return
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
                res, per = scenario(truth, model, motion, mis, mag, a.seeds, a.observable)
                title = (f"{mname}, mis-pose {mis:g} deg, noise 1 deg/axis, magnetic heading wander {mag:g} deg; "
                         f"RMSE [deg], mean of {a.seeds} seeds ({per:.1f} s per seed for all four)")
                print("\n".join(table(res, title)), flush=True)


if __name__ == "__main__":
    main()
