"""stdout of the optical commands (``imukin markers fill``, ``imukin opensim ik|scale|pipeline``) holds only
what was asked for: the summary (none for ``markers fill``), or with ``--json`` exactly one JSON document.
Timing ("done in"), progress and every warning go to stderr."""

from __future__ import annotations

import json
import shutil

import numpy as np

from imukin.cli.main import is_progress_line, main
from imukin.io.markers import MarkerTable, write_trc
from tests.conftest import SHARED, need

GAIT = SHARED / "gait2354"


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, "".join(ln for ln in err.splitlines(True) if not is_progress_line(ln))


def _gappy_trc(path):
    t = np.arange(50) / 100.0
    p = np.stack([np.column_stack([np.sin(t + k), np.cos(t + k), 0.1 * k + t]) for k in range(3)], axis=1)
    p[20:24, 1] = np.nan
    write_trc(MarkerTable(t, ["a", "b", "c"], p, 100.0), path)
    return path


def _json_only(out):
    lines = out.splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


def test_markers_fill_stdout_is_empty_or_only_json(tmp_path, capsys):
    src = _gappy_trc(tmp_path / "g.trc")
    rc, out, err = _run(["markers", "fill", src, "-o", tmp_path / "f.trc"], capsys)
    assert rc == 0, err
    assert out == ""                       # nothing was asked for on stdout: the summary and timing are on stderr
    assert "done in" in err and "gaps filled: spline 1" in err
    rc, out, err = _run(["markers", "fill", src, "-o", tmp_path / "f2.trc", "--json"], capsys)
    assert rc == 0, err
    assert _json_only(out)["gaps_by_method"]["spline"] == 1 and "done in" in err


def _ik_trial(tmp_path, time_range="0.4 3"):
    for f in ("subject01_Setup_IK.xml", "subject01_simbody.osim", "subject01_walk1.trc"):
        shutil.copy(need(GAIT / f), tmp_path / f)
    setup = tmp_path / "subject01_Setup_IK.xml"
    setup.write_text(setup.read_text().replace("<time_range> 0.4 1.6</time_range>",
                                               f"<time_range> {time_range}</time_range>"))
    return setup


def test_opensim_ik_warnings_and_timing_on_stderr(tmp_path, capsys):
    """A time range past the end of walk1 (2.5 s) is solved clipped, with a warning: on stderr, not stdout."""
    setup = _ik_trial(tmp_path)
    rc, out, err = _run(["opensim", "ik", setup, "--results-dir", tmp_path / "r"], capsys)
    assert rc == 0, err
    assert "warning: time range 0.4-3 s reaches past the marker data" in err
    assert "warning:" not in out and "done in" not in out and "done in" in err
    assert "marker error RMS" in out                     # the summary stays on stdout
    rc, out, err = _run(["opensim", "ik", setup, "--results-dir", tmp_path / "r2", "--json"], capsys)
    assert rc == 0, err
    doc = _json_only(out)
    assert any("reaches past the marker data" in ln for ln in doc["summary"])
    assert "warning: time range" in err


def test_ik_markers_warnings_on_stderr(tmp_path, capsys):
    _ik_trial(tmp_path)
    rc, out, err = _run(["ik", "--model", tmp_path / "subject01_simbody.osim", "--markers",
                         tmp_path / "subject01_walk1.trc", "--time", "2.3", "3", "-o", tmp_path / "w.mot"], capsys)
    assert rc == 0, err
    assert "warning: time range 2.3-3 s reaches past" in err and "warning:" not in out and "done in" not in out


def test_opensim_scale_json_only_and_timing_on_stderr(tmp_path, capsys):
    for f in ("subject01_Setup_Scale.xml", "gait2354_simbody.osim", "subject01_static.trc",
              "gait2354_Scale_MarkerSet.xml"):
        shutil.copy(need(GAIT / f), tmp_path / f)
    rc, out, err = _run(["opensim", "scale", tmp_path / "subject01_Setup_Scale.xml", "--json"], capsys)
    assert rc == 0, err
    assert _json_only(out) and "done in" in err
    rc, out, err = _run(["opensim", "scale", tmp_path / "subject01_Setup_Scale.xml", "--overwrite"], capsys)
    assert rc == 0, err
    assert "scale factors" in out and "done in" not in out and "warning:" not in out


def test_opensim_pipeline_warnings_on_stderr(tmp_path, capsys):
    setup = _ik_trial(tmp_path, "2.2 3")
    rc, out, err = _run(["opensim", "pipeline", "--ik", setup, "-o", tmp_path / "out"], capsys)
    assert rc == 0, err
    assert "warning: time range 2.2-3 s reaches past the marker data" in err
    assert "warning:" not in out and "done in" not in out and "summary:" in out
