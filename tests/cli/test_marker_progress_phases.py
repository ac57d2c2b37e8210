"""The progress label follows the stage of the optical commands (load, fill, scale, IK, write) instead of
staying at "loading imukin's modules": each command tells its reporter every phase, in order."""

from __future__ import annotations

import shutil

import numpy as np

from imukin.cli.main import build_parser
from tests.conftest import SHARED, need

GAIT = SHARED / "gait2354"


class Recorder:
    """A reporter like the CLI's: ``phase(text)`` and ``(done, total)``."""

    def __init__(self):
        self.phases, self.counts = [], 0

    def phase(self, text):
        self.phases.append(text)

    def __call__(self, done, total):
        self.counts += 1


def _first(phases, word) -> int:
    return next(k for k, p in enumerate(phases) if word in p)


def _in_order(phases, *words):
    ks = [_first(phases, w) for w in words]
    assert ks == sorted(ks), (words, phases)


def test_markers_fill_phases(tmp_path):
    from imukin.cli.markers import run
    from imukin.io.markers import MarkerTable, write_trc
    t = np.arange(40) / 100.0
    p = np.stack([np.column_stack([np.sin(t + k), np.cos(t), t + k]) for k in range(3)], axis=1)
    p[10:13, 0] = np.nan
    src = write_trc(MarkerTable(t, ["a", "b", "c"], p, 100.0), tmp_path / "g.trc")
    a = build_parser().parse_args(["markers", "fill", str(src), "-o", str(tmp_path / "f.trc")])
    a.progress = rec = Recorder()
    run(a)
    _in_order(rec.phases, "reading g.trc", "filling gaps", "writing f.trc")


def test_opensim_scale_phases(tmp_path):
    from imukin.calibration.scale import run_scale_setup
    for f in ("subject01_Setup_Scale.xml", "gait2354_simbody.osim", "subject01_static.trc",
              "gait2354_Scale_MarkerSet.xml"):
        shutil.copy(need(GAIT / f), tmp_path / f)
    rec = Recorder()
    run_scale_setup(tmp_path / "subject01_Setup_Scale.xml", progress=rec)
    _in_order(rec.phases, "reading subject01_Setup_Scale.xml", "loading gait2354_simbody.osim",
              "reading subject01_static.trc", "scaling", "placing markers", "writing")


def test_opensim_pipeline_phases_follow_the_stages(tmp_path):
    from imukin.apps.optical import OpticalSettings, run_optical_pipeline
    for f in ("subject01_Setup_IK.xml", "subject01_simbody.osim", "subject01_walk1.trc"):
        shutil.copy(need(GAIT / f), tmp_path / f)
    setup = tmp_path / "subject01_Setup_IK.xml"
    setup.write_text(setup.read_text().replace("<time_range> 0.4 1.6</time_range>", "<time_range> 0.4 0.6</time_range>"))
    rec = Recorder()
    run_optical_pipeline(OpticalSettings(ik_setup=setup), tmp_path / "out", progress=rec)
    _in_order(rec.phases, "pipeline: checking the inputs", "fill-trial: starting", "fill-trial: filling gaps",
              "fill-trial: writing", "marker-ik: starting", "marker-ik: reading", "marker-ik: solving",
              "marker-ik: writing")
    assert rec.counts > 0   # the IK's frame counts still reach the reporter
