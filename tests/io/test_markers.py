"""Marker files: .trc against OpenSim 4.6's TRCFileAdapter, .c3d against the raw bytes, Mokka's export and
OpenSim's analog table, every bad input one clear error (or a warning naming it)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from imukin.errors import InputError
from imukin.io import (MarkerEvent, MarkerTable, inspect_file, read_c3d, read_markers, read_trc, write_trc)
from tests.conftest import SHARED, missing, need

HERE = Path(__file__).resolve().parents[1] / "data" / "markers"
C3D = HERE / "walking5.c3d"
GAIT = SHARED / "gait2354"
REAL_TRC = [GAIT / "subject01_walk1.trc", GAIT / "subject01_static.trc"] + [
    HERE / f for f in ("std_walking5_markers.trc", "exampleFormat.trc", "dataWithEformat.trc",
                       "dataWithNaNsOfDifferentCases.trc", "dataWithBlanksForMissingMarkers.trc")]


def osim_markers(osim, path) -> tuple[list[str], np.ndarray, np.ndarray, dict]:
    """OpenSim 4.6's TRCFileAdapter reading of ``path``: names, time (N,), positions (N, M, 3) in the file's
    units, and the table metadata it keeps."""
    t = osim.TimeSeriesTableVec3(str(path))
    names = list(t.getColumnLabels())
    flat_table = t.flatten()  # kept alive: getMatrix() is a view into it
    mat = flat_table.getMatrix()
    flat = np.array(mat.to_numpy(), copy=True)
    time = np.array(t.getIndependentColumn())
    meta = {k: t.getTableMetaDataAsString(k) for k in ("DataRate", "Units")}
    return names, time, flat.reshape(len(time), len(names), 3), meta


def trc_text(names, rows, *, units="mm", rate="100", num_frames=None, num_markers=None, eol="\n") -> str:
    """A TRC file's text: header as OpenSim writes it, ``rows`` as lists of cells (Frame#, Time, x, y, z, ...)."""
    m = len(names)
    nf = len(rows) if num_frames is None else num_frames
    nm = m if num_markers is None else num_markers
    lines = ["PathFileType\t4\t(X/Y/Z)\tt.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate}\t{rate}\t{nf}\t{nm}\t{units}\t{rate}\t1\t{nf}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"{a}{k}" for k in range(1, m + 1) for a in "XYZ"),
             ""]
    lines += ["\t".join(str(c) for c in r) for r in rows]
    return eol.join(lines) + eol


def simple_rows(n=4, m=2):
    return [[i + 1, f"{i / 100:g}"] + [f"{100 * k + i}.5" for k in range(3 * m)] for i in range(n)]


# ------------------------------------------------------------------ TRC read, against OpenSim


@pytest.mark.parametrize("path", REAL_TRC, ids=lambda p: p.name)
def test_real_trc_matches_opensim(opensim, path):
    """Names, time, NaN masks and positions exactly as OpenSim reads them (divided by the unit)."""
    need(path)
    names, time, pos, meta = osim_markers(opensim, path)
    if path.name == "std_walking5_markers.trc":
        # every 10th frame of a 250 Hz trial, renumbered 1, 2, ...: header 250 Hz, rows 0.04 s apart
        with pytest.warns(UserWarning, match=r"DataRate says 250.000000 Hz but the Time column is spaced at 25 Hz"):
            tab = read_trc(path)
        assert tab.rate_hz == pytest.approx(25.0, rel=1e-9)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            tab = read_trc(path)
        assert tab.rate_hz == float(meta["DataRate"])
    scale = {"mm": 1000.0, "m": 1.0, "cm": 100.0}[tab.units]
    assert tab.units == meta["Units"].strip().lower()
    assert tab.names == names
    np.testing.assert_array_equal(tab.time_s, time)
    np.testing.assert_array_equal(tab.missing, np.isnan(pos).any(axis=2))
    np.testing.assert_array_equal(tab.positions_m, pos / scale)  # same decimal, same division: bit-exact
    assert tab.source == str(path)


def test_walk1_details():
    tab = read_trc(need(GAIT / "subject01_walk1.trc"))
    assert tab.positions_m.shape == (151, 41, 3) and tab.rate_hz == 60.0 and tab.units == "mm"
    np.testing.assert_array_equal(tab.frame_numbers, np.arange(1, 152))
    assert tab.marker("R.ASIS")[0] == pytest.approx([0.61724762, 1.05527502, 0.17078198], abs=1e-15)
    assert tab.index("L.ASIS") == 1 and not tab.missing.any()


def test_blank_cells_missing_as_opensim(opensim):
    """Mokka's blank cells: OpenSim reads NaN; so do we, for the same frames and markers."""
    path = HERE / "dataWithBlanksForMissingMarkers.trc"
    tab = read_trc(path)
    _, _, pos, _ = osim_markers(opensim, path)
    assert tab.missing.any() and not tab.missing.all()
    np.testing.assert_array_equal(tab.missing, np.isnan(pos).any(axis=2))


def test_crlf_trailing_tabs_and_blank_lines_as_opensim(opensim, tmp_path):
    src = need(GAIT / "subject01_walk1.trc")
    lines = src.read_text().splitlines()
    # blank lines before the data, one trailing tab on every row (a second would be an extra empty cell)
    lines = lines[:6] + ["", ""] + [ln.rstrip("\t") + "\t" for ln in lines[6:]] + ["", ""]
    f = tmp_path / "crlf.trc"
    f.write_bytes("\r\n".join(lines).encode() + b"\r\n")
    names, time, pos, _ = osim_markers(opensim, f)
    tab = read_trc(f)
    base = read_trc(src)
    np.testing.assert_array_equal(tab.positions_m, base.positions_m)
    np.testing.assert_array_equal(tab.positions_m, pos / 1000.0)
    assert tab.names == names == base.names


def test_nan_text_and_partial_markers(tmp_path):
    """NaN in any case or a blank coordinate: the marker is missing as a whole in that frame."""
    rows = simple_rows(4, 2)
    rows[1][2] = "NaN"            # marker a frame 2: x NaN only
    rows[2][5:8] = ["", "", ""]    # marker b frame 3 blank
    rows[3][6] = "nan"            # marker b frame 4: y nan
    f = tmp_path / "a.trc"
    f.write_text(trc_text(["a", "b"], rows))
    tab = read_trc(f)
    np.testing.assert_array_equal(tab.missing, [[0, 0], [1, 0], [0, 1], [0, 1]])
    assert np.isnan(tab.positions_m[1, 0]).all() and np.isnan(tab.positions_m[3, 1]).all()
    assert tab.positions_m[0, 1, 2] == 0.5005  # 500.5 mm


def test_short_rows_trailing_markers_missing(opensim, tmp_path):
    """A row ending early (a tracker dropping trailing empty cells): the missing markers are NaN.
    OpenSim refuses such a row; imukin reads it."""
    rows = simple_rows(3, 3)
    rows[1] = rows[1][:5]  # only marker a
    rows[2] = rows[2][:7]  # a, and 2 of b's 3 coordinates
    f = tmp_path / "short.trc"
    f.write_text(trc_text(["a", "b", "c"], rows))
    tab = read_trc(f)
    np.testing.assert_array_equal(tab.missing, [[0, 0, 0], [0, 1, 1], [0, 1, 1]])
    with pytest.raises(Exception, match="reading rows"):
        opensim.TimeSeriesTableVec3(str(f))


def test_frame_gaps_kept_time_from_column(tmp_path):
    rows = simple_rows(4, 1)
    for r, fr, t in zip(rows, (10, 11, 15, 16), ("0.09", "0.1", "0.14", "0.15")):
        r[0], r[1] = fr, t
    f = tmp_path / "gaps.trc"
    f.write_text(trc_text(["a"], rows))
    tab = read_trc(f)
    np.testing.assert_array_equal(tab.frame_numbers, [10, 11, 15, 16])
    np.testing.assert_array_equal(tab.time_s, [0.09, 0.1, 0.14, 0.15])
    rep = inspect_file(f)
    assert rep.frames == [10, 16]


@pytest.mark.parametrize("units,scale", [("mm", 1e3), ("m", 1.0), ("cm", 1e2), ("MM", 1e3), ("meters", 1.0),
                                         ("millimeters", 1e3)])
def test_units(tmp_path, units, scale):
    f = tmp_path / "u.trc"
    f.write_text(trc_text(["a"], [[1, 0, "1.5", "-2", "30"]], units=units))
    tab = read_trc(f)
    np.testing.assert_array_equal(tab.positions_m[0, 0], np.array([1.5, -2, 30]) / scale)
    assert tab.units in ("mm", "m", "cm")


# ------------------------------------------------------------------ TRC bad input

def _err(tmp_path, text, name="bad.trc") -> str:
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(InputError) as e:
        read_trc(f)
    assert str(f) in str(e.value)
    return str(e.value)


def test_unknown_units(tmp_path):
    msg = _err(tmp_path, trc_text(["a"], simple_rows(2, 1), units="in"))
    assert ":3:" in msg and "'in'" in msg and "mm" in msg


def test_duplicate_names_named_with_columns(tmp_path):
    msg = _err(tmp_path, trc_text(["a", "b", "a", "c", "b"], simple_rows(2, 5)))
    assert ":4:" in msg and "duplicate" in msg
    assert "'a' as markers 1 (columns 3-5) and 3 (columns 9-11)" in msg
    assert "'b' as markers 2 (columns 6-8) and 5 (columns 15-17)" in msg


def test_non_numeric_cell_names_line_and_marker(tmp_path):
    rows = simple_rows(4, 2)
    rows[2][6] = "12,5"
    msg = _err(tmp_path, trc_text(["a", "b"], rows))
    assert ":9:" in msg and "'b Y'" in msg and "'12,5'" in msg  # header 6 lines, row 3 is line 9


def test_num_markers_disagreeing_is_an_error(tmp_path):
    msg = _err(tmp_path, trc_text(["a", "b"], simple_rows(2, 2), num_markers=3))
    assert ":3:" in msg and "NumMarkers says 3" in msg and "names 2" in msg


def test_num_frames_disagreeing_is_a_warning(tmp_path):
    f = tmp_path / "nf.trc"
    f.write_text(trc_text(["a"], simple_rows(4, 1), num_frames=10))
    with pytest.warns(UserWarning, match=r"NumFrames says 10 but the file has 4 data rows"):
        tab = read_trc(f)
    assert tab.n_frames == 4


def test_blank_line_inside_data_warns(tmp_path):
    rows = simple_rows(5, 1)
    text = trc_text(["a"], rows).replace("\n3\t", "\n\n3\t")
    f = tmp_path / "blank.trc"
    f.write_text(text)
    with pytest.warns(UserWarning, match=r"blank\.trc:9: blank line inside the data; OpenSim.*3 rows after it"):
        tab = read_trc(f)
    assert tab.n_frames == 5


def test_row_longer_than_header(tmp_path):
    rows = simple_rows(3, 1)
    rows[1] += ["7", "8", "9"]
    msg = _err(tmp_path, trc_text(["a"], rows))
    assert ":8:" in msg and "1 markers" in msg


def test_extra_empty_cells_are_fine(tmp_path):
    rows = simple_rows(3, 1)
    rows[1] += ["", "", ""]
    f = tmp_path / "ok.trc"
    f.write_text(trc_text(["a"], rows))
    assert not read_trc(f).missing.any()


@pytest.mark.parametrize("edit,expect", [
    (lambda t: t.replace("PathFileType", "Path"), "PathFileType"),
    (lambda t: "", "empty"),
    (lambda t: "\n".join(t.splitlines()[:3]), "header incomplete"),
    (lambda t: t.replace("DataRate\t", "Rate\t", 1), "no DataRate"),
    (lambda t: t.replace("\tUnits\t", "\tUnit\t", 1), "no Units"),
    (lambda t: t.replace("100\t100\t", "0\t100\t", 1), "DataRate '0'"),
    (lambda t: t.replace("Frame#\tTime", "Frame\tTime"), "Frame# and Time"),
    (lambda t: t.replace("\tX2\tY2\tZ2", ""), "X/Y/Z labels"),
    (lambda t: "\n".join(t.splitlines()[:6]) + "\n", "no data rows"),
    (lambda t: t.replace("\n3\t0.02\t", "\n3\t0.005\t"), "time does not increase"),
    (lambda t: t.replace("\n2\t0.01\t", "\n2\t\t"), "Time cell is blank"),
    (lambda t: t.replace("\n2\t0.01\t", "\n2.5\t0.01\t"), "Frame# '2.5'"),
    (lambda t: t.replace("\t1\t4\n", "\t1\tx\n"), "lengths"),  # placeholder replaced below
])
def test_header_and_row_errors(tmp_path, edit, expect):
    text = trc_text(["a", "b"], simple_rows(4, 2))
    new = edit(text)
    if expect == "lengths":  # the values line shorter than the keys line
        new = text.replace("\t1\t4\n", "\n", 1)
        expect = "header keys"
    assert new != text
    msg = _err(tmp_path, new)
    assert expect in msg


def test_missing_and_binary_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_trc(tmp_path / "no.trc")
    f = tmp_path / "bin.trc"
    f.write_bytes(b"\x00\x01\x02PathFileType")
    with pytest.raises(InputError):
        read_trc(f)


# ------------------------------------------------------------------ TRC write

def test_write_read_exact_and_opensim_reads_it(opensim, tmp_path):
    """read -> write -> read is bit-exact in the file's unit and in m; OpenSim reads our file to the same
    numbers, names, NaN masks, rate and units."""
    for src in (need(GAIT / "subject01_walk1.trc"), need(GAIT / "subject01_static.trc"),
                HERE / "dataWithBlanksForMissingMarkers.trc", C3D):
        tab = read_markers(src)
        for units in (tab.units, "m"):
            out = write_trc(tab, tmp_path / f"{src.stem}_{units}.trc", units=units)
            back = read_trc(out)
            np.testing.assert_array_equal(back.positions_m, tab.positions_m)
            np.testing.assert_array_equal(back.time_s, tab.time_s)
            np.testing.assert_array_equal(back.frame_numbers, tab.frame_numbers)
            assert back.names == tab.names and back.units == units and back.rate_hz == tab.rate_hz
            names, time, pos, meta = osim_markers(opensim, out)
            scale = 1000.0 if units == "mm" else 1.0
            assert names == tab.names and meta["Units"] == units and float(meta["DataRate"]) == tab.rate_hz
            np.testing.assert_array_equal(np.isnan(pos).any(axis=2), tab.missing)
            np.testing.assert_allclose(pos[~tab.missing] / scale, tab.positions_m[~tab.missing], rtol=1e-15, atol=0)
            np.testing.assert_allclose(time, tab.time_s, rtol=1e-15, atol=0)


def test_write_cm_within_one_ulp(tmp_path):
    tab = read_trc(need(GAIT / "subject01_walk1.trc"))
    back = read_trc(write_trc(tab, tmp_path / "cm.trc", units="cm"))
    np.testing.assert_allclose(back.positions_m, tab.positions_m, rtol=2.3e-16, atol=0)


def test_write_layout_is_opensims(tmp_path):
    """Header lines and data cells as TRCFileAdapter::extendWrite lays them out (tab after every cell)."""
    tab = MarkerTable(time_s=[0.0, 0.01], names=["a", "b"], rate_hz=100.0, units="m",
                      positions_m=[[[0.001, 0.002, 0.003], [np.nan] * 3], [[1, 2, 3], [4, 5, 6]]])
    f = write_trc(tab, tmp_path / "x.trc")
    lines = f.read_text().split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tx.trc"
    assert lines[1] == "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
    assert lines[2] == "100\t100\t2\t2\tmm\t100\t1\t2"
    assert lines[3] == "Frame#\tTime\ta\t\t\tb\t\t\t"
    assert lines[4] == "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t"
    assert lines[5] == ""
    assert lines[6] == "1\t0\t1\t2\t3\t\t\t\t"
    assert lines[7] == "2\t0.01\t1000\t2000\t3000\t4000\t5000\t6000\t"


def test_write_refuses_to_clobber_and_bad_units(tmp_path):
    tab = read_trc(HERE / "exampleFormat.trc")
    f = write_trc(tab, tmp_path / "o.trc")
    before = f.read_text()
    with pytest.raises(InputError, match="exists already"):
        write_trc(tab.with_positions(tab.positions_m * 2), f)
    assert f.read_text() == before
    write_trc(tab.with_positions(tab.positions_m * 2), f, overwrite=True)
    assert f.read_text() != before
    with pytest.raises(InputError, match="'inch'"):
        write_trc(tab, tmp_path / "p.trc", units="inch")
    tabbed = MarkerTable(time_s=tab.time_s, names=["a\tb", "c", "d"], positions_m=tab.positions_m, rate_hz=100.0)
    with pytest.raises(InputError, match="cannot be written to a TRC"):
        write_trc(tabbed, tmp_path / "q.trc")
    with pytest.raises(InputError, match="no frames"):
        write_trc(MarkerTable(time_s=np.empty(0), names=["a"], positions_m=np.empty((0, 1, 3)), rate_hz=100.0),
                  tmp_path / "r.trc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.trc"]  # nothing half written


# ------------------------------------------------------------------ C3D

def _raw_c3d_float(path: Path):
    """The point block of a float, Intel C3D parsed from its bytes (independent of ezc3d):
    (first frame, xyz (N, P, 3) in file units, residual words (N, P), analog (N * per-frame, A))."""
    b = path.read_bytes()
    w = np.frombuffer(b[:512], dtype="<u2")
    n_pts, n_an, first, last, start, per = (int(w[1]), int(w[2]), int(w[3]), int(w[4]), int(w[8]), int(w[9]))
    assert np.frombuffer(b[12:16], "<f4")[0] < 0 and b[512 + 3] == 84  # float data, Intel
    n = last - first + 1
    width = 4 * n_pts + n_an
    frames = np.frombuffer(b[(start - 1) * 512:(start - 1) * 512 + n * width * 4], "<f4").reshape(n, width)
    pts = frames[:, :4 * n_pts].reshape(n, n_pts, 4).astype(float)
    analog = frames[:, 4 * n_pts:].reshape(n * per, n_an // per).astype(float)
    return first, pts[:, :, :3], pts[:, :, 3], analog


def test_c3d_against_raw_bytes():
    tab = read_c3d(C3D)
    first, xyz, res, analog = _raw_c3d_float(C3D)
    invalid = res < 0
    assert tab.positions_m.shape == xyz.shape == (1103, 40, 3)
    np.testing.assert_array_equal(tab.missing, invalid)
    np.testing.assert_array_equal(tab.positions_m[~invalid], xyz[~invalid] / 1000.0)
    np.testing.assert_array_equal(tab.frame_numbers, first + np.arange(1103))
    np.testing.assert_array_equal(tab.time_s, np.arange(1103) / 250.0)
    assert tab.rate_hz == 250.0 and tab.units == "mm"
    assert np.isnan(tab.residuals[invalid]).all() and (tab.residuals[~invalid] >= 0).all()
    np.testing.assert_array_equal(tab.analog.values, analog)  # float file, scale 1, offset 0
    assert tab.analog.rate_hz == 2000.0 and tab.analog.values.shape == (8824, 12)
    np.testing.assert_array_equal(tab.analog.time_s, np.arange(8824) / 2000.0)


def _opensim_downsample(n: int, step: int) -> np.ndarray:
    """Rows opensim-core's testC3DFileAdapter keeps (downsample_table): 0, multiples of step, the last."""
    return np.array([r for r in range(n) if r == 0 or r == n - 1 or r % step == 0])


def test_c3d_against_mokka_trc_as_opensim_reads_it(opensim):
    """opensim-core's reference for walking5.c3d: Mokka's TRC (5 significant digits), read by OpenSim."""
    tab = read_c3d(C3D)
    names, time, pos, meta = osim_markers(opensim, HERE / "std_walking5_markers.trc")
    rows = _opensim_downsample(tab.n_frames, 10)
    assert names == tab.names and float(meta["DataRate"]) == tab.rate_hz and meta["Units"] == tab.units
    np.testing.assert_allclose(time, tab.time_s[rows], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.isnan(pos).any(axis=2), tab.missing[rows])
    ok = ~tab.missing[rows]
    ref = pos[ok] / 1000.0
    ours = tab.positions_m[rows][ok]
    # 5 significant digits: within one unit of the 5th (a few values sit just past half a unit:
    # Mokka rounds a float32 it has rounded before), and most within half a unit
    unit = 10.0 ** (np.floor(np.log10(np.abs(ref))) - 4)
    err = np.abs(ours - ref) / unit
    assert err.max() <= 0.51 and np.mean(err <= 0.5) > 0.999


def test_c3d_analog_against_opensim_table(opensim):
    """Analog channels against OpenSim 4.5's C3DFileAdapter analog table for the same file."""
    tab = read_c3d(C3D)
    t = opensim.TimeSeriesTable(str(HERE / "std_walking5_analog.sto"))
    mat = t.getMatrix()
    ref = np.array(mat.to_numpy(), copy=True)
    rows = _opensim_downsample(tab.analog.values.shape[0], 1000)
    assert list(t.getColumnLabels()) == tab.analog.names
    assert tab.analog.units == ["N", "N", "N", "Nmm", "Nmm", "Nmm"] * 2
    assert float(t.getTableMetaDataAsString("DataRate")) == tab.analog.rate_hz
    np.testing.assert_allclose(np.array(t.getIndependentColumn()), tab.analog.time_s[rows], atol=1e-12)
    np.testing.assert_allclose(ref, tab.analog.values[rows], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(tab.analog.channel("Fz2"), tab.analog.values[:, 8])


def _need_ezc3d():
    """ezc3d installed (not imported here: see _in_child)."""
    import importlib.util
    if importlib.util.find_spec("ezc3d") is None:
        missing("module 'ezc3d'; install the package: pip install -e .")


def _in_child(fn, *args, **kwargs):
    """Run ``fn`` in a forked process: ezc3d and OpenSim must not share one process (their SWIG modules share
    a type table; whichever registers std::vector<int> second fails on it), and other tests here use OpenSim."""
    import multiprocessing as mp
    proc = mp.get_context("fork").Process(target=fn, args=args, kwargs=kwargs)
    proc.start()
    proc.join(60)
    assert proc.exitcode == 0, f"writing the test C3D failed in its process (exit {proc.exitcode})"


def _write_c3d(path: Path, **kwargs):
    """A C3D written with ezc3d (see _write_c3d_here), in a child process."""
    _need_ezc3d()
    _in_child(_write_c3d_here, path, **kwargs)
    return path


def _write_c3d_here(path: Path, *, names=("A", "B", "C"), n=20, rate=100.0, units="m", first_frame=11,
                    residual_missing=(), events=(), extra=None):
    """A C3D written with ezc3d: marker k at (k, 2k, 3k) + frame/1000 metres-or-units; ``residual_missing``
    (frame, marker) pairs get residual -1."""
    import ezc3d
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(names)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    p = np.zeros((4, len(names), n))
    for k in range(len(names)):
        p[0, k], p[1, k], p[2, k] = k + np.arange(n) / 1000, 2 * k, 3 * k
    p[3] = 1.0
    res = np.zeros((1, len(names), n))
    for f, k in residual_missing:
        res[0, k, f] = -1
    c["data"]["points"] = p
    c["data"]["meta_points"]["residuals"] = res
    c["header"]["points"]["first_frame"] = first_frame - 1
    for ev in events:
        c.add_event(**ev)
    if extra:
        extra(c)
    c.write(str(path))
    return path


def test_c3d_written_by_ezc3d_units_residuals_first_frame_events(tmp_path):
    f = _write_c3d(tmp_path / "s.c3d", units="mm", residual_missing=[(3, 1), (4, 1), (0, 2)], events=[
        dict(time=[0, 0.25], context="Left", label="Foot Strike", description="heel"),
        dict(time=[0, 0.15], context="Right", label="Foot Off")])
    tab = read_c3d(f)
    assert tab.names == ["A", "B", "C"] and tab.units == "mm" and tab.rate_hz == 100.0
    np.testing.assert_array_equal(tab.frame_numbers, np.arange(11, 31))
    np.testing.assert_array_equal(tab.time_s, np.arange(20) / 100.0)
    expect = np.zeros((20, 3), bool)
    expect[[3, 4], 1] = True
    expect[0, 2] = True
    np.testing.assert_array_equal(tab.missing, expect)
    np.testing.assert_allclose(tab.marker("C")[5], [(2 + 0.005) / 1000, 4 / 1000, 6 / 1000], rtol=1e-6)  # mm
    # events: seconds from the capture's frame 1; the table's time starts at frame 11 (0.1 s)
    assert [(e.context, e.label) for e in tab.events] == [("Right", "Foot Off"), ("Left", "Foot Strike")]
    assert tab.events[1].time_s == pytest.approx(0.15) and tab.events[1].frame == 26
    assert tab.events[1].description == "heel" and isinstance(tab.events[0], MarkerEvent)
    rep = inspect_file(f)
    assert rep.markers["B"]["missing_frames"] == 2 and rep.markers["B"]["longest_gap_frames"] == 2
    assert rep.markers["B"]["longest_gap_s"] == pytest.approx(0.02) and rep.frames == [11, 30]
    assert any("Foot Strike" in n for n in rep.notes)


def test_c3d_model_outputs_are_not_markers(tmp_path):
    """Points listed in POINT:ANGLES etc. are model outputs; OpenSim's C3DFileAdapter leaves them out too."""
    def angles(c):
        c.add_parameter("POINT", "ANGLES", ["B"])
    tab = read_c3d(_write_c3d(tmp_path / "a.c3d", extra=angles))
    assert tab.names == ["A", "C"]
    np.testing.assert_allclose(tab.marker("C")[0], [2, 4, 6])


def test_c3d_errors(tmp_path):
    _need_ezc3d()

    def write_empty(path):
        import ezc3d
        empty = ezc3d.c3d()
        del empty["data"]["rotations"]  # ezc3d 1.7 cannot write its own empty rotations block
        empty.write(str(path))
    _in_child(write_empty, tmp_path / "nopoints.c3d")
    with pytest.raises(InputError, match="no marker points") as e:
        read_c3d(tmp_path / "nopoints.c3d")
    assert "nopoints.c3d" in str(e.value)
    with pytest.raises(InputError, match=r"duplicate marker names: 'A' at points 1, 3"):
        read_c3d(_write_c3d(tmp_path / "dup.c3d", names=("A", "B", "A")))
    with pytest.raises(InputError, match="POINT:UNITS 'in'"):
        read_c3d(_write_c3d(tmp_path / "in.c3d", units="in"))
    with pytest.raises(InputError, match="POINT:UNITS is blank"):
        read_c3d(_write_c3d(tmp_path / "blank.c3d", units=""))
    whole = C3D.read_bytes()
    for cut in (100, 600, 7000, 300_000, len(whole) - 512):
        part = tmp_path / f"cut{cut}.c3d"
        part.write_bytes(whole[:cut])
        with pytest.raises(InputError, match="not a readable C3D|truncated") as e:
            read_c3d(part)
        assert str(part) in str(e.value)
    with pytest.raises(InputError, match=r"truncated: its header announces 1103 frames, the file holds 286"):
        read_c3d(tmp_path / "cut300000.c3d")
    junk = tmp_path / "junk.c3d"
    junk.write_bytes(b"not a c3d at all" * 10)
    with pytest.raises(InputError, match="not a readable C3D"):
        read_c3d(junk)
    with pytest.raises(InputError, match="not found"):
        read_c3d(tmp_path / "none.c3d")


def _mutated(tmp_path, name, edits, keep=None) -> Path:
    b = bytearray(C3D.read_bytes()[:keep])
    for pos, val in edits:
        b[pos] = val
    f = tmp_path / name
    f.write_bytes(bytes(b))
    return f


def test_c3d_that_crashes_or_hangs_ezc3d_is_one_error(tmp_path, monkeypatch):
    """Corrupt parameter sections found by fuzzing: ezc3d 1.7 dies of SIGSEGV on the first and loops forever
    on the second. read_c3d runs ezc3d in a child process, so both are an InputError and the caller lives."""
    import imukin.io.markers as mk
    crash = _mutated(tmp_path, "crash.c3d", [(280, 196), (3237, 228), (4296, 138), (6556, 166)])
    with pytest.raises(InputError, match=r"not a readable C3D file \(ezc3d crashed on it") as e:
        read_c3d(crash)
    assert str(crash) in str(e.value) and "corrupt" in str(e.value)
    monkeypatch.setattr(mk, "C3D_TIMEOUT_S", 2.0)
    hang = _mutated(tmp_path, "hang.c3d", [(5449, 88), (6371, 167)], keep=20000)
    with pytest.raises(InputError, match=r"ezc3d gave no answer within 2 s"):
        read_c3d(hang)
    assert read_c3d(C3D).n_frames == 1103  # and the next read works


# ------------------------------------------------------------------ MarkerTable

def test_marker_table_api():
    tab = read_c3d(C3D)
    with pytest.raises(InputError) as e:
        tab.marker("RASIS")
    assert "no marker 'RASIS'" in str(e.value) and "RASI" in str(e.value) and str(C3D) in str(e.value)
    sub = tab.select(["RASI", "LASI"])
    assert sub.names == ["RASI", "LASI"]
    np.testing.assert_array_equal(sub.positions_m[:, 1], tab.marker("LASI"))
    np.testing.assert_array_equal(sub.residuals[:, 0], tab.residuals[:, tab.index("RASI")])
    win = tab.between(1.0, 2.0)
    assert win.time_s[0] == 1.0 and win.time_s[-1] == 2.0 and win.n_frames == 251
    assert win.frame_numbers[0] == 251 and win.analog.time_s[0] == 1.0 and win.analog.time_s[-1] == 2.0
    with pytest.raises(InputError, match=r"holds no frame of the data \(\[0, 4.408\] s\)"):
        tab.between(10, 20)
    with pytest.raises(InputError, match="start after end"):
        tab.between(2, 1)
    filled = tab.with_positions(np.nan_to_num(tab.positions_m))
    assert not filled.missing.any() and filled.names == tab.names and filled.analog is tab.analog
    with pytest.raises(InputError, match="shape"):
        tab.with_positions(tab.positions_m[:, :3])
    with pytest.raises(InputError, match="no analog channel 'Fz3'"):
        tab.analog.channel("Fz3")


def test_marker_table_checks():
    p = np.zeros((3, 2, 3))
    p[1, 0, 1] = np.nan
    tab = MarkerTable(time_s=[0, 1, 2], names=["a", "b"], positions_m=p, rate_hz=1.0)
    assert np.isnan(tab.positions_m[1, 0]).all() and tab.missing.sum() == 1  # missing as a whole
    np.testing.assert_array_equal(tab.frame_numbers, [1, 2, 3])
    with pytest.raises(InputError, match="duplicate marker names: a"):
        MarkerTable(time_s=[0, 1, 2], names=["a", "a"], positions_m=p, rate_hz=1.0)
    with pytest.raises(InputError, match=r"expected \(N, M, 3\)"):
        MarkerTable(time_s=[0, 1], names=["a", "b"], positions_m=p, rate_hz=1.0)
    with pytest.raises(InputError, match="rate_hz"):
        MarkerTable(time_s=[0, 1, 2], names=["a", "b"], positions_m=p, rate_hz=0.0)
    with pytest.raises(InputError, match="inf"):
        MarkerTable(time_s=[0, 1, 2], names=["a", "b"], positions_m=np.full((3, 2, 3), np.inf), rate_hz=1.0)


def test_read_markers_dispatch(tmp_path):
    assert read_markers(C3D).n_frames == 1103
    assert read_markers(HERE / "exampleFormat.trc").names == ["marker1", "marker2", "marker3"]
    with pytest.raises(InputError, match=r"not a marker file \('.csv'\)"):
        read_markers(tmp_path / "x.csv")


# ------------------------------------------------------------------ inspect

def test_inspect_trc_and_cli_json(capsys):
    from imukin.cli.main import main
    path = HERE / "dataWithBlanksForMissingMarkers.trc"
    tab = read_trc(path)
    rep = inspect_file(path)
    assert rep.format == "trc markers" and rep.sensors == tab.names and rep.units == "mm"
    assert rep.rate_hz == 250.0 and rep.n_rows == 464
    k = tab.index("LTH3")
    miss = tab.missing[:, k]
    assert rep.markers["LTH3"]["missing_frames"] == int(miss.sum())
    assert rep.markers["LTH3"]["percent_missing"] == pytest.approx(100 * miss.mean())
    # the longest run of missing frames, counted independently of inspect's helper
    runs = [len(s) for s in "".join("1" if m else "0" for m in miss).split("0") if s]
    assert rep.markers["LTH3"]["longest_gap_frames"] == max(runs, default=0)
    text = "\n".join(rep.lines())
    assert "40 markers, units mm" in text and "LTH3" in text
    assert main(["inspect", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["markers"]["LTH3"]["gaps"] == len(runs) and out["units"] == "mm"


def test_inspect_bad_marker_file_is_one_error(tmp_path, capsys):
    from imukin.cli.main import main
    f = tmp_path / "bad.trc"
    f.write_text(trc_text(["a", "a"], simple_rows(2, 2)))
    assert main(["inspect", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imukin: error:") and "duplicate" in err and err.count("\n") == 1


def test_no_warnings_on_clean_files():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_trc(need(GAIT / "subject01_walk1.trc"))
        read_c3d(C3D)


# ------------------------------------------------------------------ DataRate against the Time column

def test_data_rate_disagreeing_with_time_column_warns_and_uses_time(opensim, tmp_path):
    """Header 60 Hz, rows 1/100 s apart: a warning names the file and both rates; the times are the Time
    column's, as OpenSim 4.6's TRCFileAdapter reads them, and so is the rate."""
    f = tmp_path / "rate.trc"
    f.write_text(trc_text(["a"], simple_rows(6, 1), rate="60"))
    with pytest.warns(UserWarning) as rec:
        tab = read_trc(f)
    msg = " ".join(str(w.message) for w in rec)
    assert str(f) in msg and "DataRate says 60 Hz" in msg and "100 Hz" in msg and "Time column" in msg
    _, time, _, meta = osim_markers(opensim, f)
    assert float(meta["DataRate"]) == 60.0          # OpenSim keeps the header's number as metadata only ...
    np.testing.assert_array_equal(tab.time_s, time)  # ... and takes every time from the Time column
    assert tab.rate_hz == pytest.approx(100.0, rel=1e-12)


def test_data_rate_agreeing_with_rounded_times_is_silent(tmp_path):
    """120 Hz times written with 4 decimals (off by up to 5e-5 s a row) are no disagreement."""
    n = 600
    rows = [[i + 1, f"{i / 120:.4f}", "1", "2", "3"] for i in range(n)]
    f = tmp_path / "r120.trc"
    f.write_text(trc_text(["a"], rows, rate="120"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tab = read_trc(f)
    assert tab.rate_hz == 120.0


# ------------------------------------------------------------------ inspect: Units against the magnitudes

def _relabel_units(src: Path, dst: Path, units: str) -> Path:
    """``src`` with line 3's Units cell replaced (nothing else touched)."""
    lines = src.read_text().splitlines(keepends=True)
    keys = lines[1].rstrip("\r\n").split("\t")
    cells = lines[2].rstrip("\r\n").split("\t")
    cells[keys.index("Units")] = units
    lines[2] = "\t".join(cells) + "\n"
    dst.write_text("".join(lines))
    return dst


def test_inspect_says_when_units_m_hold_millimetres(tmp_path, capsys):
    """walk1 (mm, markers about 1.2 m from the origin) relabelled Units m: the numbers are 1000x too big
    for metres, and inspect says they look like mm; the true file has no such note."""
    from imukin.cli.main import main
    walk = need(GAIT / "subject01_walk1.trc")
    assert not any("Units" in n for n in inspect_file(walk).notes)
    f = _relabel_units(walk, tmp_path / "walk_m.trc", "m")
    assert main(["inspect", str(f)]) == 0
    out = capsys.readouterr().out
    tab = read_trc(walk)
    r = np.median(np.linalg.norm(tab.positions_m[~tab.missing], axis=1))  # metres, from the true file
    line = next(ln for ln in out.splitlines() if "Units say m" in ln)
    assert "look like mm" in line and f"{1000 * r:.4g} m from the origin" in line, line
    assert main(["inspect", str(f), "--json"]) == 0
    assert any("look like mm" in n for n in json.loads(capsys.readouterr().out)["notes"])


def test_inspect_says_when_units_mm_hold_metres(tmp_path):
    """exampleFormat.trc is in metres; relabelled mm its markers sit 1000x too close to the origin."""
    src = HERE / "exampleFormat.trc"
    assert not any("Units" in n for n in inspect_file(src).notes)
    notes = inspect_file(_relabel_units(src, tmp_path / "ex_mm.trc", "mm")).notes
    assert any("Units say mm" in n and "look like m " in n for n in notes), notes


# ------------------------------------------------------------------ unknown marker names

def test_unknown_marker_suggests_only_similar_names():
    """'R.Shoulder' is like no marker of walk1 (difflib ratio < 0.6 against all): no suggestion, but the
    count and a few of the file's markers; a near miss gets the near names only."""
    import difflib
    tab = read_trc(need(GAIT / "subject01_walk1.trc"))
    assert max(difflib.SequenceMatcher(None, "R.Shoulder", n).ratio() for n in tab.names) < 0.6
    with pytest.raises(InputError) as e:
        tab.index("R.Shoulder")
    msg = str(e.value)
    assert "closest" not in msg and "R.Shank" not in msg.split("markers:")[0]
    assert "41 markers: R.ASIS, L.ASIS, V.Sacral" in msg
    with pytest.raises(InputError, match=r"no marker 'R\.Hel'; closest: R\.Heel$"):
        tab.index("R.Hel")   # not R.Temple (ratio 0.62, far below R.Heel's 0.91)
