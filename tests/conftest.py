"""Shared fixtures: the read-only data beside the clone (../shared/data) and OpenSim as a reference.

A missing reference (shared data, ``opensim``, ``torch``, ``vqf``, ``ahrs``...) goes through
:func:`missing`: under CI (``CI`` set to anything but ``""``/``0``/``false``/``no``) it FAILS the test,
so a CI run cannot pass by skipping; elsewhere it skips, and ``-rs`` (pyproject addopts) lists every
skip with its reason. Use :func:`need` for files, :func:`require` for modules, never
``pytest.skip``/``importorskip``/``skipif`` directly (tests/test_reference_gate.py checks that).
"""

from __future__ import annotations

import importlib
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests._paths import ROOT, shared_dir


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


SHARED = shared_dir()
EXAMPLE = SHARED / "opensense_example"
REFERENCE = SHARED / "opensense_reference"
ORIENT = REFERENCE / "MT_012005D6_009-001_orientations.sto"


def missing(what: str):
    """A reference the test needs is absent: fail under CI, skip (listed by -rs) elsewhere."""
    if in_ci():
        pytest.fail(f"reference missing in CI (CI={os.environ.get('CI')!r}): {what}", pytrace=False)
    # allowed at module level too, as pytest.importorskip is
    raise pytest.skip.Exception(f"reference missing: {what}", allow_module_level=True)


def need(path: Path) -> Path:
    """``path`` (shared data) if it exists, else :func:`missing`."""
    path = Path(path)
    if not path.exists():
        missing(f"shared data {path} (set IMUKIN_SHARED_DATA or put shared/data beside the clone)")
    return path


def require(module: str):
    """Import ``module`` (a reference such as opensim, torch, vqf, ahrs), else :func:`missing`."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        missing(f"module {module!r} ({e}); install the test extras: pip install -e '.[predict,fusion,test,bench]'")


@pytest.fixture(scope="session")
def opensim():
    osim = require("opensim")
    osim.Logger.setLevelString("Error")
    return osim


@pytest.fixture
def example_dir(tmp_path):
    """A writable copy of the OpenSense example setup (+ OpenSim's orientations table)."""
    need(EXAMPLE)
    need(ORIENT)
    for f in ["myIMUIK_Setup.xml", "myIMUPlacer_Setup.xml", "myIMUMappings.xml", "Rajagopal_2015.osim"]:
        shutil.copy(EXAMPLE / f, tmp_path / f)
    shutil.copy(ORIENT, tmp_path / ORIENT.name)
    for f in tmp_path.iterdir():
        f.chmod(0o644)
    return tmp_path


@pytest.fixture(scope="session")
def opensense_reference():
    """OpenSim's calibrated example model, its orientations table, the sensors in model order and the
    sensor-to-ground rotations (N, S, 3, 3) after OpenSense's (-pi/2, 0, 0) data rotation."""
    from imukin.io import read_sto
    from imukin.model import load_osim
    from imukin.rotation import quat_to_matrix, space_fixed_xyz
    model = load_osim(need(REFERENCE / "Rajagopal_2015_calibrated.osim"))
    table = read_sto(need(ORIENT))
    sensors = sorted(table.names, key=model.frame_index)
    R = space_fixed_xyz([-np.pi / 2, 0, 0]) @ quat_to_matrix(table.orientations(sensors))
    return model, table, sensors, R


def opensim_fk_error(osim, osim_model, state, model, poses, frames):
    """Worst |R| and |p| difference between imukin's FK and OpenSim's frames in ground over poses (P, n)."""
    R, p = model.forward_kinematics(poses, frames)
    cs = osim_model.getCoordinateSet()
    worst_R = worst_p = 0.0
    for k, q in enumerate(poses):
        for i, c in enumerate(model.coordinates):
            cs.get(c.name).setValue(state, float(q[i]), False)
        osim_model.realizePosition(state)
        for j, path in enumerate(frames):
            T = osim.PhysicalFrame.safeDownCast(osim_model.getComponent(path)).getTransformInGround(state)
            Ro = np.array([[T.R().get(a, b) for b in range(3)] for a in range(3)])
            po = np.array([T.p().get(a) for a in range(3)])
            worst_R = max(worst_R, np.abs(Ro - R[k, j]).max())
            worst_p = max(worst_p, np.abs(po - p[k, j]).max())
    return worst_R, worst_p


def reference_q(model, mot):
    """OpenSim .mot -> (N, n_coord) radians/metres; OpenSim 4.6 leaves *_beta columns in radians."""
    q = np.tile(model.default_q, (mot.values.shape[0], 1))
    for j, lab in enumerate(mot.labels):
        i = model.coord_index(lab)
        v = mot.values[:, j]
        if model.coordinates[i].motion_type == "rotational" and not lab.endswith("_beta"):
            v = np.radians(v)
        q[:, i] = v
    return q
