"""``imukin bench chain`` on the real RING chain recording (../shared/data/chain, read-only; licence not stated, so
copies of it live only in tmp_path): the chain model against OpenSim 4.6, the marker-fit orientations against the
dataset's own quaternions, the issue's targets on trial 1 recomputed from the written files by an independent route
(scipy), and bad input."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from imukin.apps.chain import (COORDS, HINGES, PARENT, SEGMENTS, ChainSettings, chain_osim, check_against_dataset,
                               estimate_lag, load_trial, marker_orientations, run_chain, run_trial)
from imukin.cli.main import main
from imukin.errors import InputError
from imukin.model import load_osim
from tests.conftest import SHARED, need

CHAIN = SHARED / "chain"


@pytest.fixture(scope="module")
def trial1():
    return load_trial(need(CHAIN / "trial1"))


@pytest.fixture(scope="module")
def bench_out(tmp_path_factory):
    need(CHAIN / "trial1")
    out = tmp_path_factory.mktemp("chain") / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # trial 1 runs without a warning
        lines = run_chain(CHAIN, out, as_json=True)
    return out, json.loads(lines[0])


def _scipy(q_wxyz):
    return Rotation.from_quat(np.asarray(q_wxyz)[:, [1, 2, 3, 0]])


# ------------------------------------------------------------------------------------------------ model
def test_chain_model_loads_in_opensim_and_matches_imukin(opensim, tmp_path):
    path = tmp_path / "chain.osim"
    path.write_text(chain_osim())
    model = load_osim(path)
    om = opensim.Model(str(path))
    s = om.initSystem()
    cs = om.getCoordinateSet()
    names = sorted(cs.get(i).getName() for i in range(cs.getSize()))
    assert names == sorted(c.name for c in model.coordinates) == sorted(("seg1_rx", "seg1_ry", "seg1_rz") + COORDS)
    rng = np.random.default_rng(0)
    frames = list(SEGMENTS) + [f"{b}_imu" for b in SEGMENTS]
    paths = [f"/bodyset/{b}" for b in SEGMENTS] + [f"/bodyset/{b}/{b}_imu" for b in SEGMENTS]
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, len(model.coordinates))
        for i, c in enumerate(model.coordinates):
            cs.get(c.name).setValue(s, q[i], False)
        om.realizePosition(s)
        R, p = model.forward_kinematics(q[None], frames)
        for k, fp in enumerate(paths):
            X = opensim.PhysicalFrame.safeDownCast(om.getComponent(fp)).getTransformInGround(s)
            Ro = np.array([[X.R().get(a, b) for b in range(3)] for a in range(3)])
            po = np.array([X.p().get(a) for a in range(3)])
            assert np.abs(Ro - R[0, k]).max() < 1e-12, fp
            assert np.abs(po - p[0, k]).max() < 1e-12, fp
        # arm.xml's joints: each hinge child turns relative to its parent about x / y / z by its coordinate
        for child, ax in HINGES.items():
            i, j = SEGMENTS.index(PARENT[child]), SEGMENTS.index(child)
            coord = f"{child}_r{'xyz'[int(np.argmax(ax))]}"
            rel = R[0, i].T @ R[0, j]
            assert np.allclose(rel, Rotation.from_rotvec(q[model.coord_index(coord)] * ax).as_matrix(), atol=1e-12)
        # seg1 -> seg2 (spherical) is body-fixed X-Y-Z; each child sits 0.2 m along its parent's x
        e = [q[model.coord_index(f"seg2_r{a}")] for a in "xyz"]
        assert np.allclose(R[0, 0].T @ R[0, 1], Rotation.from_euler("XYZ", e).as_matrix(), atol=1e-12)
        assert np.allclose(R[0, 0].T @ (p[0, 1] - p[0, 0]), [0.2, 0, 0], atol=1e-12)


# ------------------------------------------------------------------------------------------------ optical
def test_marker_orientations_against_the_dataset_quaternions(trial1):
    q, gap, fill = marker_orientations(trial1)
    check = check_against_dataset(trial1, q, gap)
    # segments whose quaternions the authors fitted to these markers agree to numerical precision; seg4's rows
    # include their own straight-line bridges (its quaternion is never NaN), 0.03 deg on average
    for s in SEGMENTS:
        assert check[s]["mean_deg"] < (0.05 if s == "seg4" else 1e-3), (s, check[s])
    # an independent rigid fit (scipy's align_vectors) on some tracked rows gives the same orientations
    for s in ("seg1", "seg3"):
        rows = np.flatnonzero(~gap[s])[::400]
        ref = trial1.markers[s][rows[0]] - trial1.markers[s][rows[0]].mean(axis=0)
        R0 = _scipy(q[s][rows[:1]])[0]
        for k in rows[1:]:
            cur = trial1.markers[s][k] - trial1.markers[s][k].mean(axis=0)
            Rk, _ = Rotation.align_vectors(cur, ref)
            assert (Rk * R0).inv().__mul__(_scipy(q[s][[k]])[0]).magnitude() < np.radians(0.05)
    # gaps: the occluded rows (quaternion NaN) were refilled by fill_gaps (spline; every marker of a segment is lost
    # at once, so there is no rigid donor). The reference there: the rigid IMU's gyroscope integrated from the last
    # tracked row (its frame is the segment's to ~1 deg; 0.4 s at most). The marker fill follows it, and more
    # closely than slerping the dataset's quaternions across the gap.
    assert fill["seg1"]["gap_rows"] > 150 and "spline" in fill["seg1"]["methods"]
    lag = 0.016
    for s in ("seg1", "seg2", "seg3", "seg5"):
        qd = trial1.quat[s]
        ok = np.isfinite(qd).all(axis=1)
        t = np.arange(ok.size) / trial1.omc_rate_hz
        g = trial1.imu["rigid"][s]["gyr"]
        ti = np.arange(g.shape[0]) / trial1.imu_rate_hz
        sl = Slerp(t[ok], _scipy(qd[ok]))
        e_fill, e_slerp = [], []
        starts = np.flatnonzero(np.diff(ok.astype(int)) == -1) + 1
        for a in starts:
            b = a + int(np.argmax(ok[a:]))
            if b == a or b >= ok.size:
                continue
            tt = np.linspace(t[a - 1], t[b], 400)
            w = np.stack([np.interp(tt - lag, ti, g[:, k]) for k in range(3)], axis=1)
            steps = Rotation.from_rotvec(0.5 * (w[1:] + w[:-1]) * (tt[1] - tt[0]))
            R = [_scipy(qd[[a - 1]])[0]]
            for st in steps:
                R.append(R[-1] * st)
            Rg = Rotation.concatenate(R)[[int(np.argmin(np.abs(tt - t[k]))) for k in range(a, b)]]
            e_fill += list(np.degrees((Rg.inv() * _scipy(q[s][a:b])).magnitude()))
            e_slerp += list(np.degrees((Rg.inv() * sl(t[a:b])).magnitude()))
        assert len(e_fill) > 150
        assert np.median(e_fill) < 3.5 and np.mean(e_fill) < 0.8 * np.mean(e_slerp), (s, np.median(e_fill))


def test_clock_offset_follows_a_known_shift(trial1):
    """Dropping the first two IMU samples (50 ms at 40 Hz) must move the estimated offset by +50 ms."""
    q, gap, _ = marker_orientations(trial1)
    lag0, r0 = estimate_lag(trial1, q, gap, "rigid", 0.1)
    cut = load_trial(trial1.files["omc"].rsplit("/", 1)[0])
    for s in SEGMENTS:
        for c in ("acc", "gyr", "mag"):
            cut.imu["rigid"][s][c] = cut.imu["rigid"][s][c][2:]
    lag1, r1 = estimate_lag(cut, q, gap, "rigid", 0.1)
    assert r0 > 0.99 and r1 > 0.99
    assert abs((lag1 - lag0) - 0.050) < 0.002, (lag0, lag1)
    # beyond the search range: refused, not a silent wrong lag
    with pytest.raises(InputError, match="search limit"):
        estimate_lag(cut, q, gap, "rigid", 0.04)


# ------------------------------------------------------------------------------------------------ targets
def _optical_at(trial, imu_time_s, lag_s):
    """The dataset's own quaternions (not ours) slerped onto IMU time + lag, and their tracked rows."""
    out, ok = {}, {}
    to = np.arange(trial.quat["seg1"].shape[0]) / trial.omc_rate_hz
    for s in SEGMENTS:
        q = trial.quat[s]
        good = np.isfinite(q).all(axis=1)
        t = imu_time_s + lag_s
        out[s] = Slerp(to[good], _scipy(q[good]))(np.clip(t, to[good][0], to[good][-1]))
        k = np.clip(np.floor(t * trial.omc_rate_hz).astype(int), 0, len(to) - 2)
        ok[s] = good[k] & good[k + 1] & (t <= to[-1])
    return out, ok


def test_targets_on_trial1_from_the_written_files(opensim, trial1, bench_out):
    """The issue's targets (mean angle between estimated and optical relative orientations over the three hinges
    after 5 s: <= 3.0 deg rigid, <= 5.5 deg loose), recomputed from relative_orientations.sto (read by OpenSim)
    against the dataset's own quaternions with scipy."""
    out, res = bench_out
    f = res["trials"]["trial1"]["sets"]
    for st, limit in (("rigid", 3.0), ("nonrigid", 5.5)):
        path = out / "trial1" / st / "relative_orientations.sto"
        tab = opensim.TimeSeriesTableQuaternion(str(path))
        labels = list(tab.getColumnLabels())
        assert labels == ["seg2", "seg3", "seg4", "seg5"]
        t = np.array(tab.getIndependentColumn())
        assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / 40)
        lag = f[st]["clock_offset_ms"] / 1e3
        assert 0.005 < lag < 0.03              # the clocks differ by some milliseconds (README: tens of ms)
        assert tab.getNumRows() == t.size
        opt, ok = _optical_at(trial1, t, lag)
        # the values, parsed as plain text (w,x,y,z cells after the header)
        body = path.read_text().split("endheader\n", 1)[1].splitlines()[1:]
        cells = [row.split("\t") for row in body]
        assert np.allclose([float(r[0]) for r in cells], t)
        errs = {}
        for i, c in enumerate(labels):
            q = np.array([[float(x) for x in r[i + 1].split(",")] for r in cells])
            rel_o = opt[PARENT[c]].inv() * opt[c]
            k = ok[c] & ok[PARENT[c]] & (t >= 5.0)
            errs[c] = float(np.degrees((rel_o[k].inv() * _scipy(q[k])).magnitude().mean()))
            assert abs(errs[c] - f[st]["default"]["orientation_deg"][c]) < 0.05, (st, c)
        hinge = np.mean([errs[c] for c in HINGES])
        assert hinge <= limit, (st, errs)
        # plain 9D fusion without the joint structure is far worse (the anchors' 19-25 deg)
        assert f[st]["plain_9d"]["hinge_mean_deg"] > 15.0
    # the validate tables and plots of the joint angles beside them
    cmp = json.loads((out / "trial1" / "rigid" / "comparison.json").read_text())
    assert [c["name"] for c in cmp["coordinates"]] == list(COORDS)
    assert (out / "trial1" / "nonrigid" / "bland_altman_seg5_rz.png").stat().st_size > 1000
    # joint-angle RMSE of the hinges, rigid set, from the written .mot files against the optical ones
    from imukin.io.storage import read_mot
    est = read_mot(out / "trial1" / "rigid" / "joint_angles.mot")
    for c in ("seg3_rx", "seg4_ry", "seg5_rz"):
        assert f["rigid"]["default"]["angles"][c]["rmse_deg"] < 3.0
        assert np.isfinite(est.column(c)).all()


# ------------------------------------------------------------------------------------------------ bad input
def _copy_trial(dst):
    dst.mkdir(parents=True)
    for n in ("omc.csv", "imu_rigid.csv", "imu_nonrigid.csv"):
        shutil.copy(CHAIN / "trial1" / n, dst / n)


def test_bad_trials_each_one_line_and_the_others_run(tmp_path, capsys):
    need(CHAIN / "trial1")
    root = tmp_path / "data"
    _copy_trial(root / "a_good")
    _copy_trial(root / "b_missing")
    (root / "b_missing" / "imu_nonrigid.csv").unlink()
    _copy_trial(root / "c_nan")
    p = root / "c_nan" / "imu_rigid.csv"
    lines = p.read_text().splitlines()
    for k in range(500, 520):                      # a 20-row NaN run in the IMU (file lines 501-520)
        cells = lines[k].split(",")
        cells[3] = "nan"
        lines[k] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    _copy_trial(root / "d_length")
    p = root / "d_length" / "imu_nonrigid.csv"
    p.write_text("\n".join(p.read_text().splitlines()[:-40]) + "\n")
    _copy_trial(root / "e_short")                  # the optical file covers 10 s less than the IMUs
    p = root / "e_short" / "omc.csv"
    p.write_text("\n".join(p.read_text().splitlines()[:-300]) + "\n")
    _copy_trial(root / "f_marker_nan")             # a marker NaN where the segment is tracked
    p = root / "f_marker_nan" / "omc.csv"
    lines = p.read_text().splitlines()
    cells = lines[1003].split(",")
    cells[0] = ""
    lines[1003] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning) as rec:
        run_chain(root, tmp_path / "out", plots=False)
    msgs = [str(w.message) for w in rec]
    assert len(msgs) == 5
    assert "e_short" in msgs[3] and "not cover the same recording" in msgs[3]
    assert "f_marker_nan" in msgs[4] and "seg1 marker NaN in 1 row" in msgs[4] and "line 1004" in msgs[4]
    assert "b_missing" in msgs[0] and "file missing: imu_nonrigid.csv" in msgs[0]
    assert "c_nan" in msgs[1] and "NaN" in msgs[1] and "from line 501" in msgs[1]  # lines[500] is line 501
    assert "d_length" in msgs[2] and "2610" in msgs[2] and "2650" in msgs[2]
    assert all("\n" not in m for m in msgs)
    assert (tmp_path / "out" / "a_good" / "rigid" / "relative_orientations.sto").is_file()
    assert not (tmp_path / "out" / "b_missing").exists()
    # the CLI: nothing runnable -> one error line, exit 2; existing outputs are not clobbered
    shutil.rmtree(root / "a_good")
    assert main(["bench", "chain", str(root), "-o", str(tmp_path / "out2"), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "imukin: error: " in err and "no trial could be run" in err and "Traceback" not in err


def test_cli_json_and_no_clobber(tmp_path, capsys):
    need(CHAIN / "trial1")
    out = tmp_path / "out"
    assert main(["bench", "chain", str(CHAIN / "trial1"), "-o", str(out), "--json", "--no-plots"]) == 0
    res = json.loads(capsys.readouterr().out)            # stdout holds only the JSON
    assert set(res["trials"]) == {"trial1"} and res["settings"] == json.loads(json.dumps(
        ChainSettings().__dict__))
    assert main(["bench", "chain", str(CHAIN / "trial1"), "-o", str(out), "--no-plots"]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_run_trial_refuses_a_misspelt_setting(trial1):
    with pytest.raises(InputError, match="spherical_heading"):
        run_trial(trial1, ChainSettings(spherical_heading="magnetic"))
