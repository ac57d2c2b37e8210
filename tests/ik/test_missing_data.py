"""Missing data in IK: frames whose sensors cannot observe every coordinate are NaN (never a repeated pose),
each sensor's missing stretches are reported, and the solve does not carry a pose across a gap."""

from __future__ import annotations

import numpy as np
import pytest

from imukin.cli.main import main
from imukin.ik import OrientationIK
from imukin.ik.assembler import OpenSenseIK
from imukin.io import read_mot, read_sto, write_sto
from imukin.io.files import atomic_write_text
from imukin.model import load_osim
from imukin.rotation import quat_to_matrix
from imukin.simulate import GaitParams, lower_limb_osim, simulate_orientations, trial


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    d = tmp_path_factory.mktemp("missing")
    atomic_write_text(d / "m.osim", lower_limb_osim(imus=True))
    model = load_osim(d / "m.osim")
    motion = trial(static_s=0.3, walk_s=0.9, rate_hz=50.0, params=GaitParams(seed=2))
    table = simulate_orientations(model, motion)
    names = sorted(table.names, key=model.frame_index)
    return d, model, table, names, quat_to_matrix(table.orientations(names))


def _holes(R, names):
    """Every sensor NaN on frames 20-24, tibia_r_imu on 30-39 (the knee and ankle axes of this model are
    parallel, so calcn_r_imu alone cannot separate them), calcn_l_imu on frame 50."""
    R = R.copy()
    R[20:25] = np.nan
    R[30:40, names.index("tibia_r_imu")] = np.nan
    R[50, names.index("calcn_l_imu")] = np.nan
    return R


def _check(res, full, t):
    bad = np.zeros(len(t), bool)
    bad[20:25] = bad[30:40] = bad[50] = True
    assert np.array_equal(res.unsolved, bad) and res.n_unsolved == 16
    assert np.all(np.isnan(res.q[bad])) and np.all(np.isfinite(res.q[~bad]))   # NaN, not the last pose
    assert np.all(np.isnan(res.cost[bad]))
    # each sensor's missing stretches (start, end, frames)
    assert res.missing["tibia_r_imu"] == [(t[20], t[24], 5), (t[30], t[39], 10)]
    assert res.missing["calcn_l_imu"] == [(t[20], t[24], 5), (t[50], t[50], 1)]
    assert res.missing["pelvis_imu"] == [(t[20], t[24], 5)]
    text = "\n".join(res.notes)
    assert f"no sensor has data on 5 frame(s): {t[20]:.3f}-{t[24]:.3f} s" in text
    assert f"tibia_r_imu has no data on 10 more frame(s): {t[30]:.3f}-{t[39]:.3f} s (10 frames)" in text
    assert "16 of 60 frame(s) not solved (NaN in the output)" in text


def test_exact_solver_nan_frames_and_stretches(walk):
    d, model, table, names, R = walk
    ik = OrientationIK(model, names)
    full = ik.solve(table.time_s, R)
    res = ik.solve(table.time_s, _holes(R, names))
    _check(res, full, table.time_s)
    # the solved frames are those of the complete data (a fresh start after each gap finds the same minimum)
    ok = ~res.unsolved
    assert np.degrees(np.abs(res.q[ok] - full.q[ok])).max() < 1e-6


def test_warm_start_does_not_cross_a_gap(walk):
    """After a gap the solve starts from the start pose: the first frame after the gap is solved exactly as
    a trial beginning there is, whatever the pose before the gap was."""
    d, model, table, names, R = walk
    ik = OrientationIK(model, names, settings=None)
    Rg = R.copy()
    Rg[25:30] = np.nan
    res = ik.solve(table.time_s, Rg)
    alone = ik.solve(table.time_s[30:], R[30:])
    np.testing.assert_array_equal(res.iterations[30:], alone.iterations)
    np.testing.assert_allclose(res.q[30:], alone.q, atol=0, rtol=0)


def test_opensense_solver_nan_frames_and_stretches(walk):
    d, model, table, names, R = walk
    n = 52
    res = OpenSenseIK(model, names).solve(table.time_s[:n], _holes(R, names)[:n])
    bad = np.zeros(n, bool)
    bad[20:25] = bad[30:40] = bad[50] = True
    assert np.array_equal(res.unsolved, bad)
    assert np.all(np.isnan(res.q[bad])) and np.all(np.isfinite(res.q[~bad]))
    assert res.missing["tibia_r_imu"] == [(table.time_s[20], table.time_s[24], 5),
                                          (table.time_s[30], table.time_s[39], 10)]
    assert any("16 of 52 frame(s) not solved" in x for x in res.notes)


def test_a_missing_sensor_the_others_make_up_for_is_solved_and_reported(opensense_reference):
    """Rajagopal's knee, ankle and subtalar axes are not parallel: without tibia_r_imu the foot sensor still
    observes them, so the frames are solved (from the others) and the missing stretch is reported."""
    model, table, sensors, R = opensense_reference
    sl = slice(1000, 1040)
    Rs = R[sl].copy()
    Rs[10:30, sensors.index("tibia_r_imu")] = np.nan
    res = OrientationIK(model, sensors).solve(table.time_s[sl], Rs)
    assert res.n_unsolved == 0 and np.all(np.isfinite(res.q))
    t = table.time_s[sl]
    assert res.missing == {"tibia_r_imu": [(t[10], t[29], 20)]}
    assert any(f"tibia_r_imu has no data on 20 frame(s): {t[10]:.3f}-{t[29]:.3f} s" in x for x in res.notes)
    # without calcn_r_imu instead, the subtalar angle is unobservable: those frames are NaN
    Rs = R[sl].copy()
    Rs[10:30, sensors.index("calcn_r_imu")] = np.nan
    res = OrientationIK(model, sensors).solve(table.time_s[sl], Rs)
    assert res.n_unsolved == 20 and np.all(np.isnan(res.q[10:30]))


def _nan_sto(walk, name):
    d, model, table, names, R = walk
    q = {s: table.sensors[s].quat.copy() for s in names}
    for s in names:
        q[s][20:25] = np.nan
    q["tibia_r_imu"][30:40] = np.nan
    from imukin.io.table import ImuTable, SensorData
    t = ImuTable(table.time_s, table.rate_hz, {s: SensorData(quat=q[s]) for s in names}, {})
    write_sto(t, d / name, overwrite=True)
    return d / name


@pytest.mark.parametrize("method", ["exact", "opensense"])
def test_native_cli_writes_nan_and_says_so(walk, method, capsys):
    d, *_ = walk
    sto = _nan_sto(walk, f"nan_{method}.sto")
    assert np.isnan(read_sto(sto).sensors["pelvis_imu"].quat[20]).all()
    out = d / f"ik_{method}.mot"
    assert main(["ik", "--model", str(d / "m.osim"), "--orientations", str(sto), "--time", "0", "0.9",
                 "-o", str(out), "--method", method, "--overwrite"]) == 0
    cap = capsys.readouterr()
    text = cap.err   # warnings go to stderr; stdout holds only the summary
    mot = read_mot(out)
    bad = np.isnan(mot.values).all(axis=1)
    assert np.flatnonzero(bad).tolist() == list(range(20, 25)) + list(range(30, 40))
    assert not np.isnan(mot.values[~bad]).any()
    assert "15 of 46 frame(s) not solved (NaN in the output)" in text
    assert "tibia_r_imu has no data on 10 more frame(s)" in text
    assert "warning:" not in cap.out and "46 frames" in cap.out


@pytest.mark.parametrize("solver", ["exact", "opensense"])
def test_opensense_cli_writes_nan_and_says_so(walk, solver, capsys):
    d, *_ = walk
    sto = _nan_sto(walk, f"os_nan_{solver}.sto")
    setup = d / f"ik_{solver}.xml"
    setup.write_text(f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><IMUInverseKinematicsTool>
<time_range>0 0.9</time_range><model_file>m.osim</model_file><orientations_file>{sto.name}</orientations_file>
<results_directory>res_{solver}</results_directory></IMUInverseKinematicsTool></OpenSimDocument>
""")
    assert main(["opensense", "ik", str(setup), "--solver", solver]) == 0
    cap = capsys.readouterr()
    text = cap.err   # warnings go to stderr; stdout holds only the summary
    mot = read_mot(d / f"res_{solver}" / f"ik_{sto.stem}.mot")
    bad = np.isnan(mot.values).all(axis=1)
    assert np.flatnonzero(bad).tolist() == list(range(20, 25)) + list(range(30, 40))
    assert "15 of 46 frame(s) not solved (NaN in the output)" in text
    assert f"no sensor has data on 5 frame(s)" in text
    assert "warning:" not in cap.out and "46 frames" in cap.out
