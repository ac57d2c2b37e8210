"""A small `imukin run` of a simulated walking trial, shared by the report tests (module-scoped, built once)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    """``<d>/res``: `imukin run` output (calibration, IK, report.html, imukin-run.json) of 1 s standing then
    5 s of simulated walking on the built-in model; ``<d>/truth.mot`` is the true motion."""
    from imukin.config import run_config
    from imukin.io import write_mot
    from imukin.simulate import GaitParams, lower_limb_osim
    from imukin.simulate.cli_simulate import run_simulate
    from imukin.simulate.gait import trial
    d = tmp_path_factory.mktemp("reportrun")
    (d / "model.osim").write_text(lower_limb_osim(imus=False))
    motion = trial(1.0, 5.0, 100.0, params=GaitParams(seed=3))
    write_mot(motion, d / "truth.mot")
    (d / "truth.osim").write_text(lower_limb_osim(imus=True))
    run_simulate(d / "truth.osim", motion, None, d / "sim", formats=("sto",))
    (d / "run.toml").write_text(f'[trial]\nmodel = "model.osim"\norientations = "sim/orientations.sto"\n'
                                '[calibration]\nstatic_window_s = [0.0, 0.8]\n[output]\ndir = "res"\n')
    run_config(d / "run.toml")
    return d
