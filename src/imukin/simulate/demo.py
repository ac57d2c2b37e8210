"""``imukin demo``: simulate one subject with 8 IMUs and run the whole pipeline on it.

Writes into the output folder (a fresh ``run-<time>`` subfolder when it already holds results):
``model.osim`` (built-in, uncalibrated), ``truth.mot``, ``orientations.sto`` (what the IMUs report,
in their own z-up world frame, with noise and an unknown heading), ``model_calibrated.osim``,
``ik.mot``, ``ik_orientationErrors.sto``, ``joint_angles.png`` and ``summary.txt``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from imukin.io import write_mot, write_sto
from imukin.io._files import atomic_write_text
from imukin.io.storage import read_mot

__all__ = ["run_demo", "JOINTS"]

JOINTS = ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
          "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l"]


def _out_dir(base: Path) -> Path:
    if base.exists() and any(base.iterdir()):
        return base / time.strftime("run-%Y%m%d-%H%M%S")
    return base


def _forward_axis(model, sensor: str) -> str:
    """The base IMU axis that points most nearly along its body's +X (what a user reads off the mounting)."""
    node = model.nodes[model.frame_index(sensor)]
    R = node.ops[0].R
    k = int(np.argmax(np.abs(R[0])))
    return ("" if R[0, k] > 0 else "-") + "xyz"[k]


def run_demo(output="imukin-demo", seed: int = 1, walk_s: float = 10.0, static_s: float = 2.0,
             noise_deg: float = 0.5, heading_deg: float = 25.0) -> list[str]:
    from rich.progress import Progress
    from imukin.model import load_osim
    from imukin.simulate import GaitParams, lower_limb_osim, simulate_orientations, trial
    from imukin.workflow import native_calibrate, native_ik

    out = _out_dir(Path(output))
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    with Progress(transient=True) as prog:
        task = prog.add_task("demo", total=6)
        truth_model_path = out / "model_with_true_imus.osim"
        atomic_write_text(truth_model_path, lower_limb_osim(1.75, 75.0, imus=True))
        atomic_write_text(out / "model.osim", lower_limb_osim(1.75, 75.0, imus=False))
        truth_model = load_osim(truth_model_path)
        prog.update(task, advance=1, description="simulating")
        motion = trial(static_s=static_s, walk_s=walk_s, rate_hz=100.0, params=GaitParams(seed=seed))
        motion.name = "truth"
        write_mot(motion, out / "truth.mot")
        sensors = [n.name for n in truth_model.nodes if n.name.endswith("_imu")]
        so = (-np.pi / 2, 0.0, 0.0)
        table = simulate_orientations(truth_model, motion, sensors, heading_deg=heading_deg, sensor_to_opensim_rad=so,
                                      noise_deg=noise_deg, seed=seed)
        write_sto(table, out / "orientations.sto")
        prog.update(task, advance=1, description="calibrating")
        axis = _forward_axis(truth_model, "pelvis_imu")
        cal = native_calibrate(out / "model.osim", out / "orientations.sto", out / "model_calibrated.osim",
                               base_imu="pelvis_imu", base_heading=axis, sensor_to_opensim_deg=np.degrees(so),
                               static_window_s=(0.0, static_s * 0.75))
        lines += cal.lines + (cal.refinement.report_lines() if cal.refinement else [])
        prog.update(task, advance=2, description="inverse kinematics")
        ik = native_ik(out / "model_calibrated.osim", out / "orientations.sto", out / "ik.mot")
        lines += ik.lines
        prog.update(task, advance=1, description="report")
        est = read_mot(out / "ik.mot")
        rows = []
        for j in JOINTS:
            d = est.column(j) - motion.column(j)
            rows.append((j, float(np.sqrt(np.mean(d ** 2))), float(np.abs(d).max())))
        _plot(out / "joint_angles.png", motion, est)
        prog.update(task, advance=1)
    table_lines = [f"{'joint':<18s} {'RMSE [deg]':>10s} {'max [deg]':>10s}"] + \
                  [f"{j:<18s} {r:10.3f} {m:10.3f}" for j, r, m in rows]
    atomic_write_text(out / "summary.txt", "\n".join(lines + [""] + table_lines) + "\n")
    return lines + [""] + table_lines + ["", f"results in {out}/ (joint_angles.png, ik.mot, summary.txt, ...)"]


def _plot(path: Path, truth, est):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for col, side in enumerate("rl"):
        for row, j in enumerate(["hip_flexion", "knee_angle", "ankle_angle"]):
            ax = axes[row, col]
            name = f"{j}_{side}"
            ax.plot(truth.time_s, truth.column(name), "k-", lw=1.5, label="truth")
            ax.plot(est.time_s, est.column(name), "C1--", lw=1.2, label="imukin IK")
            ax.set_title(name)
            ax.set_ylabel("deg")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("imukin demo: simulated walking, estimated against true joint angles")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
