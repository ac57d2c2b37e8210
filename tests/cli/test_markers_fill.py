"""``imukin markers fill``: a real trial with cut gaps through the command, the report, --json, and the bad
inputs (one line, exit 2, nothing written)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from imukin.cli import markers as cli_markers
from imukin.cli.main import is_progress_line, main
from imukin.io.markers import read_trc, write_trc
from imukin.signal import markers as signal_markers
from tests.conftest import ROOT, SHARED, need

SEGMENTS = ROOT / "docs" / "segments_gait2354.toml"
CUT = {"R.ASIS": (30, 40), "R.Heel": (40, 100), "L.Thigh.Front": (50, 110), "Top.Head": (0, 6)}


def run(*args, cwd=None):
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", *map(str, args)], capture_output=True, text=True,
                       cwd=cwd)
    return p.returncode, p.stdout, "".join(ln for ln in p.stderr.splitlines(True) if not is_progress_line(ln))


def _cut_walk(tmp_path):
    table = read_trc(need(SHARED / "gait2354" / "subject01_walk1.trc"))
    p = table.positions_m.copy()
    for nm, (a, b) in CUT.items():
        p[a:b, table.index(nm)] = np.nan
    path = tmp_path / "walk_gaps.trc"
    write_trc(table.with_positions(p), path)
    return table, path


def test_fill_walk_trial_report_and_json(tmp_path):
    true, src = _cut_walk(tmp_path)
    out, rep = tmp_path / "filled.trc", tmp_path / "gaps.json"
    rc, stdout, stderr = run("markers", "fill", src, "-o", out, "--segments", SEGMENTS, "--report", rep, "--json")
    assert rc == 0, stderr
    doc = json.loads(stdout)  # stdout holds only the JSON
    assert doc["gaps_by_method"] == {"spline": 1, "rigid": 1, "pattern": 1, "pca": 0, "unfilled": 1}
    assert doc["missing_marker_frames"] == 6
    assert "gaps filled: spline 1, rigid 1, pattern 1" in stderr and "6 marker-frames still missing" in stderr
    assert "Top.Head frames 1-6" in stderr  # the file's Frame# numbers, 1-based
    rows = {r["marker"]: r for r in json.loads(rep.read_text())}
    assert rows["R.Heel"]["method"] == "rigid" and rows["R.Heel"]["first_frame"] == 41
    assert rows["R.Heel"]["n_frames"] == 60 and abs(rows["R.Heel"]["duration_s"] - 1.0) < 1e-12
    assert rows["Top.Head"]["method"] == "unfilled" and "start" in rows["Top.Head"]["detail"]
    filled = read_trc(out)
    assert filled.names == true.names and filled.units == "mm"
    for nm, (a, b) in CUT.items():
        j = true.index(nm)
        if nm == "Top.Head":
            assert np.isnan(filled.positions_m[a:b, j]).all()
            continue
        err_mm = 1000 * np.sqrt(np.mean(np.sum((filled.positions_m[a:b, j] - true.positions_m[a:b, j]) ** 2, -1)))
        assert err_mm < 50, (nm, err_mm)
    untouched = ~np.isnan(read_trc(src).positions_m)
    np.testing.assert_allclose(filled.positions_m[untouched], true.positions_m[untouched], atol=1e-9)


def test_csv_report_and_no_clobber(tmp_path):
    _, src = _cut_walk(tmp_path)
    out, rep = tmp_path / "filled.trc", tmp_path / "gaps.csv"
    assert main(["markers", "fill", str(src), "-o", str(out), "--report", str(rep), "--method", "pca"]) == 0
    lines = rep.read_text().splitlines()
    assert lines[0] == "marker,first_frame,last_frame,first_time_s,last_time_s,n_frames,duration_s,method,detail"
    assert len(lines) == 1 + len(CUT)
    before = out.read_bytes(), rep.read_bytes()
    rc, _, err = run("markers", "fill", src, "-o", out, "--report", rep)
    assert rc == 2 and err.startswith("imukin: error:") and "exists already" in err and len(err.splitlines()) == 1
    assert (out.read_bytes(), rep.read_bytes()) == before
    assert main(["markers", "fill", str(src), "-o", str(out), "--report", str(rep), "--overwrite"]) == 0


def test_bad_inputs_one_line_exit_2_nothing_written(tmp_path):
    _, src = _cut_walk(tmp_path)
    out = tmp_path / "o.trc"
    seg = tmp_path / "seg.toml"
    seg.write_text('[segments]\npelvis = ["R.ASIS", "L.ASIS", "V.Sacrum"]\n')
    cases = [
        (["--segments", seg], r"seg.toml: unknown marker(s) in the segments: 'V.Sacrum' (closest: V.Sacral"),
        (["--method", "rigid"], "method 'rigid' needs segments"),
        (["--report", tmp_path / "r.txt"], "must end in .json or .csv"),
    ]
    for extra, msg in cases:
        rc, stdout, err = run("markers", "fill", src, "-o", out, *extra)
        assert rc == 2 and msg in err and err.startswith("imukin: error:") and len(err.splitlines()) == 1, err
        assert not out.exists()
    rc, _, err = run("markers", "fill", src, "-o", src, "--overwrite")
    assert rc == 2 and "is the input file" in err
    rc, _, err = run("markers", "fill", src, "-o", tmp_path / "o.csv")
    assert rc == 2 and "must be a .trc" in err
    rc, _, err = run("markers", "fill", src, "-o", out, "--max-gap-frames", "-1")
    assert rc == 2 and "--max-gap-frames" in err


def test_skipped_frame_numbers_become_gaps(tmp_path):
    """A TRC whose Frame# skips 5 frames: they are put back as missing rows (named in a warning), filled, and
    the output has every frame."""
    table = read_trc(need(SHARED / "gait2354" / "subject01_walk1.trc"))
    keep = np.ones(table.n_frames, bool)
    keep[70:75] = False
    from dataclasses import replace
    holed = replace(table, time_s=table.time_s[keep], positions_m=table.positions_m[keep],
                    frame_numbers=table.frame_numbers[keep])
    src, out = tmp_path / "holed.trc", tmp_path / "o.trc"
    write_trc(holed, src)
    assert read_trc(src).frame_numbers[70] == 76  # the reader keeps the jump
    rc, _, err = run("markers", "fill", src, "-o", out)
    assert rc == 0 and "5 frame(s) absent from the file (Frame# 71-75)" in err, err
    filled = read_trc(out)
    np.testing.assert_array_equal(filled.frame_numbers, table.frame_numbers)
    np.testing.assert_allclose(filled.time_s, table.time_s, atol=5e-4)  # the file rounds times to 1 ms
    err_mm = 1000 * np.abs(filled.positions_m[70:75] - table.positions_m[70:75]).max()
    assert err_mm < 15, err_mm  # 5 frames at 60 Hz by spline


def test_cli_method_names_match_the_library():
    assert cli_markers.METHODS == signal_markers.METHODS


def test_c3d_in_trc_out_nothing_invented(tmp_path):
    """opensim-core's walking5.c3d (250 Hz, 40 markers): every gap touches the trial's start or end, so no
    method may fill any; the .trc written keeps every sample and every NaN, and the report lists each run."""
    from imukin.io.markers import read_c3d
    src = ROOT / "tests" / "data" / "markers" / "walking5.c3d"
    c3d = read_c3d(src)
    out, rep = tmp_path / "w.trc", tmp_path / "w.csv"
    rc, stdout, err = run("markers", "fill", src, "-o", out, "--report", rep)
    assert rc == 0, err
    filled = read_trc(out)
    assert filled.names == c3d.names and filled.n_frames == c3d.n_frames
    np.testing.assert_array_equal(filled.missing, c3d.missing)
    np.testing.assert_allclose(filled.positions_m[~c3d.missing], c3d.positions_m[~c3d.missing], atol=1e-6)
    runs = []
    for j in range(len(c3d.names)):
        m = np.concatenate([[False], c3d.missing[:, j], [False]]).astype(int)
        runs += [(c3d.names[j], int(a), int(b)) for a, b in zip(np.flatnonzero(np.diff(m) == 1),
                                                               np.flatnonzero(np.diff(m) == -1))]
    rows = rep.read_text().splitlines()[1:]
    assert len(rows) == len(runs) and all(",unfilled," in r for r in rows)
    assert f"gaps unfilled: {len(runs)} ({int(c3d.missing.sum())} marker-frames still missing)" in err
