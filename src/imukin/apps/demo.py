"""``imukin demo``: simulate one subject with 8 IMUs and run the whole pipeline on it.

Two recordings with the same sensors: a calibration-and-walking trial (3 s standing still, then 10 s of
walking) and two sit-to-stand-to-sit repetitions. Raw acc/gyr/mag come from the simulator with realistic
MEMS errors (``mems-industrial``), written as Xsens MT Manager exports, read back through imukin's Xsens
reader, fused (VQF 9D), calibrated on the still pose (base IMU heading, refined on the walking), solved by
IK, and compared with the true joint angles. When the prediction stage is installed, a small LSTM+MSK is
trained on the walking and evaluated beside the constant-velocity baseline.

Writes into the output folder (a new ``run-<time>`` subfolder when it already holds results): ``model.osim``,
``raw/<trial>/*.txt`` (simulated Xsens exports), ``<trial>_truth.mot``, ``<trial>_orientations.sto``,
``model_calibrated.osim``, ``ik_<trial>.mot`` (+ ``_orientationErrors.sto``), ``joint_angles_<trial>.png``,
``report.html`` (the walking trial against its truth, docs/report.md) and ``summary.txt``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from imukin.io import read_mot, read_xsens_mapping, read_xsens_trial, write_mot, write_sto
from imukin.io.files import atomic_write, atomic_write_text
from imukin.model import load_osim
from imukin.simulate import (GaitParams, SimulationSettings, lower_limb_osim, simulate_imu, sit_to_stand, trial,
                             write_xsens)
from imukin.workflow import fuse_table, native_calibrate, native_ik

__all__ = ["run_demo", "forward_axis", "JOINTS"]

JOINTS = ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
          "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l"]


def _out_dir(base: Path) -> Path:
    if base.exists() and any(base.iterdir()):
        return base / time.strftime("run-%Y%m%d-%H%M%S")
    return base


def forward_axis(model, sensor: str) -> str:
    """The base IMU axis that points most nearly along its body's +X (what a user reads off the mounting)."""
    R = model.nodes[model.frame_index(sensor)].ops[0].R
    k = int(np.argmax(np.abs(R[0])))
    return ("" if R[0, k] > 0 else "-") + "xyz"[k]


def run_demo(output="imukin-demo", seed: int = 1, walk_s: float = 10.0, static_s: float = 3.0,
             noise: str = "mems-industrial", predict: bool = True, report: bool = True) -> list[str]:
    from rich.progress import Progress

    out = _out_dir(Path(output))
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []
    with Progress(transient=True) as prog:
        task = prog.add_task("simulating", total=7)
        atomic_write_text(out / "model_with_true_imus.osim", lower_limb_osim(1.75, 75.0, imus=True))
        atomic_write_text(out / "model.osim", lower_limb_osim(1.75, 75.0, imus=False))
        truth_model = load_osim(out / "model_with_true_imus.osim")
        motions = {"walk": trial(static_s=static_s, walk_s=walk_s, rate_hz=100.0, params=GaitParams(seed=seed)),
                   "sit_to_stand": sit_to_stand(100.0, repetitions=2)}
        settings = SimulationSettings(noise=noise, seed=seed, gyro_sampling="interval-mean",
                                      mounting_rotation_sd_deg=0.0)
        for name, motion in motions.items():
            motion.name = f"{name}_truth"
            write_mot(motion, out / f"{name}_truth.mot")
            sim = simulate_imu(truth_model, motion, settings=settings)
            write_xsens(sim.measured, out / "raw" / name, trial_prefix=f"MT_demo_{name}")
        prog.update(task, advance=1, description="reading + fusing (VQF 9D)")
        for name in motions:
            mapping = read_xsens_mapping(out / "raw" / name / f"MT_demo_{name}_mappings.xml")
            raw = read_xsens_trial(mapping, out / "raw" / name)
            fused, _ = fuse_table(raw, "vqf")
            write_sto(fused, out / f"{name}_orientations.sto")
        prog.update(task, advance=2, description="calibrating")
        cal = native_calibrate(out / "model.osim", out / "walk_orientations.sto", out / "model_calibrated.osim",
                               base_imu="pelvis_imu", base_heading=forward_axis(truth_model, "pelvis_imu"),
                               sensor_to_opensim_deg=(-90.0, 0.0, 0.0), static_window_s=(0.0, static_s * 0.8))
        lines += cal.lines + (cal.refinement.report_lines() if cal.refinement else [])
        prog.update(task, advance=1, description="inverse kinematics")
        rows = {}
        for name, motion in motions.items():
            ik = native_ik(out / "model_calibrated.osim", out / f"{name}_orientations.sto", out / f"ik_{name}.mot")
            lines += [f"[{name}] " + s for s in ik.lines]
            est = read_mot(out / f"ik_{name}.mot")
            rows[name] = [(j, float(np.sqrt(np.mean((est.column(j) - motion.column(j)) ** 2))),
                           float(np.abs(est.column(j) - motion.column(j)).max())) for j in JOINTS]
            _plot(out / f"joint_angles_{name}.png", motion, est, name)
        prog.update(task, advance=1, description="prediction")
        pred_lines = _prediction(out, motions["walk"], read_mot(out / "ik_walk.mot")) if predict else []
        prog.update(task, advance=2)
    table = [f"{'joint':<18s}" + "".join(f"{n + ' RMSE':>20s}{'max':>8s}" for n in rows)]
    for k, j in enumerate(JOINTS):
        table.append(f"{j:<18s}" + "".join(f"{rows[n][k][1]:20.2f}{rows[n][k][2]:8.2f}" for n in rows))
    head = [f"simulated subject (seed {seed}), 8 IMUs, noise '{noise}', Xsens exports -> VQF 9D -> calibration -> IK"]
    if report:   # the walking trial against its truth (docs/report.md)
        from imukin.report import ReportInputs, write_report
        rep = write_report(ReportInputs(
            model=out / "model_calibrated.osim", motion=out / "ik_walk.mot",
            errors=out / "ik_walk_orientationErrors.sto",
            reference=out / "walk_truth.mot", title="imukin demo: simulated walking (raw IMU -> VQF 9D -> IK)",
            command=["imukin", "demo", "-o", str(output), "--seed", str(seed)],
            settings={"static_window_s": [0.0, static_s * 0.8], "noise": noise, "seed": seed}), out / "report.html")
        lines += rep.lines
    atomic_write_text(out / "summary.txt", "\n".join(head + lines + [""] + table + [""] + pred_lines) + "\n")
    return head + lines + ["", "joint-angle error against the truth [deg]:"] + table + [""] + pred_lines + \
        ["", f"results in {out}/ (" + ("report.html, " if report else "")
         + "joint_angles_*.png, ik_*.mot, summary.txt, raw/ ...)"]


def _prediction(out: Path, truth, est) -> list[str]:
    """A small LSTM+MSK on the IMU-derived walking angles, 100 ms ahead, against the baselines."""
    try:
        from imukin.apps.demo_prediction import demo_prediction   # lazy: the prediction stage imports torch
    except ImportError:
        return ["prediction: imukin.predict is not available in this build"]
    try:
        return demo_prediction(out, truth, est)
    except Exception as exc:  # the demo must still finish; the error is shown, not hidden
        return [f"prediction failed: {exc}"]


def _plot(path: Path, truth, est, title: str):
    from matplotlib.figure import Figure   # lazy: matplotlib is slow to import; no pyplot, no global backend
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 2, sharex=True)
    for col, side in enumerate("rl"):
        for row, j in enumerate(["hip_flexion", "knee_angle", "ankle_angle"]):
            ax = axes[row, col]
            name = f"{j}_{side}"
            ax.plot(truth.time_s, truth.column(name), "k-", lw=1.5, label="truth")
            ax.plot(est.time_s, est.column(name), "C1--", lw=1.2, label="imukin (raw IMU -> VQF -> IK)")
            ax.set_title(name)
            ax.set_ylabel("deg")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"imukin demo ({title}): estimated against true joint angles")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), overwrite=True)
