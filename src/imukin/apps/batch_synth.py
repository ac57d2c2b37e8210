"""A synthetic study for ``imukin batch`` (tests, benchmark, trying it out): simulated subjects written as
vendor files in the BIDS-motion-like tree :func:`imukin.apps.batch.discover_tree` reads.

Subjects differ as in :func:`imukin.apps.subjects.subject_specs` (stature, mass, gait); each has its
built-in model (``sub-<n>/sub-<n>_model.osim``, no IMU frames), a calibration recording
(``task-static``: standing still, then walking, for the heading refinement) and ``n_trials`` walking
trials (``task-walk_run-<k>``), each an Xsens MT Manager export folder with its OpenSense mapping (raw
acc/gyr/mag with MEMS errors, as ``imukin demo`` writes), and the true angles beside them
(``sub-<n>/truth/<trial>.mot``, outside ``motion/``, so batch does not read them).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from imukin.apps.demo import forward_axis
from imukin.apps.subjects import subject_specs
from imukin.io import write_mot
from imukin.io.files import atomic_write_text
from imukin.model import load_osim
from imukin.simulate import SimulationSettings, lower_limb_osim, simulate_imu, trial, write_xsens

__all__ = ["write_synthetic_study"]


def write_synthetic_study(root, n_subjects: int = 2, n_trials: int = 2, *, walk_s: float = 4.0, static_s: float = 2.0,
                          rate_hz: float = 100.0, noise: str = "mems-industrial", seed: int = 0,
                          refine_heading: bool = True) -> Path:
    """Write the study into ``root`` (created) with its ``study.toml``; returns ``root``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    base_heading = None
    for k, spec in enumerate(subject_specs(n_subjects, seed)):
        sub = f"sub-{k + 1:02d}"
        sdir = root / sub
        (sdir / "motion").mkdir(parents=True, exist_ok=True)
        (sdir / "truth").mkdir(exist_ok=True)
        atomic_write_text(sdir / f"{sub}_model.osim", lower_limb_osim(spec.height_m, spec.mass_kg, imus=False),
                          overwrite=True)
        truth_path = sdir / "truth" / "model_with_true_imus.osim"
        atomic_write_text(truth_path, lower_limb_osim(spec.height_m, spec.mass_kg, imus=True), overwrite=True)
        truth_model = load_osim(truth_path)
        base_heading = base_heading or forward_axis(truth_model, "pelvis_imu")
        settings = SimulationSettings(noise=noise, seed=spec.seed, gyro_sampling="interval-mean",
                                      mounting_rotation_sd_deg=0.0)
        trials = {"static": trial(static_s=static_s, walk_s=walk_s, rate_hz=rate_hz, params=spec.gait,
                                  height_m=spec.height_m)}
        for r in range(n_trials):
            gp = replace(spec.gait, seed=spec.gait.seed * 100 + r + 1)
            trials[f"walk_run-{r + 1:02d}"] = trial(static_s=1.0, walk_s=walk_s, rate_hz=rate_hz, params=gp,
                                                    height_m=spec.height_m)
        for j, (name, motion) in enumerate(trials.items()):
            stem = f"{sub}_task-{name}"
            motion.name = stem
            write_mot(motion, sdir / "truth" / f"{name}.mot", overwrite=True)
            sim = simulate_imu(truth_model, motion, settings=replace(settings, seed=spec.seed * 1000 + j))
            write_xsens(sim.measured, sdir / "motion" / stem, trial_prefix=f"MT_{stem}", overwrite=True)
    toml = (f'[study]\nname = "synthetic"\ncalibration = "static"\n\n'
            f'[calibration]\nbase_imu = "pelvis_imu"\nbase_heading = "{base_heading}"\n'
            f'sensor_to_opensim_deg = [-90, 0, 0]\nstatic_window_s = [0.0, {static_s * 0.8:g}]\n'
            f'refine_heading = {str(refine_heading).lower()}\n\n'
            f'[fusion]\nmethod = "vqf"\n')
    atomic_write_text(root / "study.toml", toml, overwrite=True)
    return root
