"""``imukin bench openaxes`` on the real OpenAXES robot recordings (../shared/data/openaxes, read-only; copies of
parts of it only in tmp_path), the arm model against OpenSim 4.6, and the hinge calibration on analytic cases."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.apps.openaxes import (COORD, OpenAxesSettings, arm_osim, find_scenarios, load_scenario, run_openaxes,
                                  sync_quality, truth_angle)
from imukin.calibration import functional_axes
from imukin.calibration.hinge import hinge_heading, two_vector_rotation
from imukin.cli.main import main
from imukin.errors import InputError
from imukin.io.storage import read_mot
from imukin.model import load_osim
from tests.conftest import SHARED, need

OA = SHARED / "openaxes"
GOOD = ("circle-100", "circle-150", "circle-250")
BAD = "circle-200"          # the dataset's README: the IMU recording did not cover the truth's span (padded)


def _q_scipy(q_wxyz):
    return Rotation.from_quat(np.asarray(q_wxyz)[:, [1, 2, 3, 0]])


def _truth_deg_scipy(root, name):
    """The truth's hinge angle by an independent route: scipy rotation vectors of radius^-1 carpus, x component
    (the relative rotation is a pure hinge about link x, checked in test_truth_is_a_hinge_about_link_x)."""
    R = {}
    for link in ("radius", "carpus"):
        a = np.loadtxt(root / "groundtruth" / f"robot-{name}" / f"{link}.csv", delimiter=",", skiprows=1)
        R[link] = _q_scipy(a[:, 1:5])
    return np.degrees((R["radius"].inv() * R["carpus"]).as_rotvec()[:, 0])


# ------------------------------------------------------------------------------------------------ analytic
def test_hinge_axes_recovers_known_axes():
    rng = np.random.default_rng(3)
    n = 3000
    j = np.array([0.3, -0.5, 0.81])
    j /= np.linalg.norm(j)
    # segment 1 tumbles; segment 2 = segment 1 turned about j by a moving angle; sensors at fixed mountings
    w1_seg = np.stack([np.sin(np.linspace(0, 9, n)), np.cos(np.linspace(0, 7, n)),
                       0.5 * np.sin(np.linspace(0, 5, n))], 1)
    th_dot = 1.5 * np.cos(np.linspace(0, 20, n))
    th = np.cumsum(th_dot) / 100.0
    Rrel = Rotation.from_rotvec(th[:, None] * j)
    w2_seg = Rrel.inv().apply(w1_seg) + th_dot[:, None] * j          # in segment-2 coordinates
    M1, M2 = Rotation.random(random_state=1), Rotation.random(random_state=2)   # sensor-to-segment
    g1 = M1.inv().apply(w1_seg) + 0.002 * rng.standard_normal((n, 3))
    g2 = M2.inv().apply(w2_seg) + 0.002 * rng.standard_normal((n, 3))
    # one hint fixes the global sign; the relative sign of the second axis comes from the data
    ax = functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=100.0, hint1=M1.inv().apply(j))
    assert np.degrees(np.arccos(ax.axis1 @ M1.inv().apply(j))) < 0.5
    assert np.degrees(np.arccos(ax.axis2 @ M2.inv().apply(j))) < 0.5
    ax = functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=100.0, hint1=-M1.inv().apply(j))
    assert np.degrees(np.arccos(-ax.axis2 @ M2.inv().apply(j))) < 0.5     # both flip together
    with pytest.raises(InputError, match="does not excite its axis"):
        functional_axes(gyr1_rad_s=np.zeros((100, 3)), gyr2_rad_s=np.zeros((100, 3)), rate_hz=100.0)


def test_hinge_axis_along_a_sensor_z_is_determined():
    """An axis along a sensor's z (the spherical coordinates' pole) is as well determined as any other: the
    refusal is about the movement, not the parameterisation (it refused every OpenAXES scenario before)."""
    rng = np.random.default_rng(5)
    n = 3000
    j = np.array([0.0, 0.0, 1.0])
    w1_seg = np.stack([0.4 * np.sin(np.linspace(0, 9, n)), 0.3 * np.cos(np.linspace(0, 7, n)),
                       np.sin(np.linspace(0, 5, n))], 1)
    th_dot = 1.5 * np.cos(np.linspace(0, 20, n))
    Rrel = Rotation.from_rotvec((np.cumsum(th_dot) / 100.0)[:, None] * j)
    w2_seg = Rrel.inv().apply(w1_seg) + th_dot[:, None] * j
    g1 = w1_seg + 0.005 * rng.standard_normal((n, 3))            # sensors aligned with their segments: axis = +z
    g2 = w2_seg + 0.005 * rng.standard_normal((n, 3))
    ax = functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=100.0, hint1=j)
    assert np.degrees(np.arccos(ax.axis1 @ j)) < 0.5 and np.degrees(np.arccos(ax.axis2 @ j)) < 0.5
    assert ax.axis_sd_deg < 0.5


def test_hinge_heading_and_two_vector_rotation():
    n = 500
    R1 = Rotation.random(n, random_state=4)
    j1 = np.array([0.0, 0.6, 0.8])
    delta = np.linspace(-0.3, 0.4, n)                        # earth 2 = earth 1 turned by -delta about z
    Rz = Rotation.from_rotvec(delta[:, None] * [0, 0, 1])
    R2 = Rz.inv() * R1 * Rotation.from_rotvec([0.2, 0.1, 0.0])   # sensor 2 = sensor 1 rotated: j2 known
    j2 = Rotation.from_rotvec([0.2, 0.1, 0.0]).inv().apply(j1)
    d = hinge_heading(R1.as_quat()[:, [3, 0, 1, 2]], R2.as_quat()[:, [3, 0, 1, 2]], j1, j2, rate_hz=100, window_s=0)
    assert np.max(np.abs(d - delta)) < 1e-9
    M = two_vector_rotation([1, 0, 0], [0, 1, 1], [0, 0, 1], [1, 0, 0])
    assert np.allclose(M @ [1, 0, 0], [0, 0, 1])
    assert np.allclose(M @ [0, 1, 1], [np.sqrt(2), 0, 0])     # the part of b off a lands on b_to
    assert np.allclose(M @ M.T, np.eye(3)) and np.isclose(np.linalg.det(M), 1.0)


# ------------------------------------------------------------------------------------------------ model
def test_arm_model_loads_in_opensim_and_matches_imukin(opensim, tmp_path):
    frames = {"radius": Rotation.from_rotvec([0.3, -1.0, 0.2]).as_matrix(),
              "carpus": Rotation.from_rotvec([-2.0, 0.4, 0.7]).as_matrix()}
    path = tmp_path / "arm.osim"
    path.write_text(arm_osim(frames))
    model = load_osim(path)
    om = opensim.Model(str(path))
    s = om.initSystem()
    cs = om.getCoordinateSet()
    assert sorted(cs.get(i).getName() for i in range(cs.getSize())) == sorted(c.name for c in model.coordinates)
    rng = np.random.default_rng(0)
    names = ["radius", "carpus", "radius_imu", "carpus_imu"]
    paths = ["/bodyset/radius", "/bodyset/carpus", "/bodyset/radius/radius_imu", "/bodyset/carpus/carpus_imu"]
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, len(model.coordinates))
        for i, c in enumerate(model.coordinates):
            cs.get(c.name).setValue(s, q[i], False)
        om.realizePosition(s)
        R, _ = model.forward_kinematics(q[None], names)
        for k, p in enumerate(paths):
            X = opensim.PhysicalFrame.safeDownCast(om.getComponent(p)).getTransformInGround(s)
            Ro = np.array([[X.R().get(a, b) for b in range(3)] for a in range(3)])
            assert np.abs(Ro - R[0, k]).max() < 1e-12, p
        # the hinge: carpus relative to radius is a rotation about the radius link's x by radius_carpus
        rel = R[0, 0].T @ R[0, 1]
        assert np.allclose(rel, Rotation.from_rotvec([q[model.coord_index(COORD)], 0, 0]).as_matrix(), atol=1e-12)
        assert np.allclose(R[0, 0].T @ R[0, 2], frames["radius"], atol=1e-12)


def test_truth_is_a_hinge_about_link_x():
    """The model's hinge axis (radius link x) against the encoders' kinematics, and truth_angle against scipy."""
    sc = load_scenario(need(OA), "circle-150")
    rel = _q_scipy(sc.truth["radius"]).inv() * _q_scipy(sc.truth["carpus"])
    rv = rel.as_rotvec()
    assert np.abs(rv[:, 1:]).max() < 1e-9
    assert np.degrees(np.ptp(rv[:, 0])) > 100                      # it moves
    assert np.allclose(np.degrees(truth_angle(sc.truth["radius"], sc.truth["carpus"])),
                       _truth_deg_scipy(OA, "circle-150"), atol=1e-9)


# ------------------------------------------------------------------------------------------------ sync
def test_sync_detector_flags_the_padded_scenario_and_passes_the_good_ones():
    root = need(OA)
    assert set(find_scenarios(root)) >= set(GOOD) | {BAD}
    bad = sync_quality(load_scenario(root, BAD))
    assert not bad.usable
    assert "radius" in bad.reason and "padded" in bad.reason
    assert bad.speed_r["radius"] < 0.5 and bad.padded_moving_s["radius"] > 5.0
    for n in GOOD:
        q = sync_quality(load_scenario(root, n))
        assert q.usable, (n, q.reason)
        assert min(q.speed_r.values()) > 0.98


# ------------------------------------------------------------------------------------------------ the bench
@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    root = need(OA)
    out = tmp_path_factory.mktemp("openaxes") / "out"
    with pytest.warns(UserWarning, match=f"scenario {BAD}: unusable, not scored"):
        lines = run_openaxes(root, out, as_json=True)
    return out, json.loads(lines[0])


def test_rmse_target_on_every_usable_scenario(bench):
    """Issue 12's target: <= 1.0 deg RMSE on every usable scenario, mean <= 0.8 deg, after the first 5 s."""
    out, res = bench
    sc = res["scenarios"]
    assert sc[BAD]["usable"] is False and "rmse_deg" not in sc[BAD]
    rm = []
    for n in GOOD:
        assert sc[n]["usable"] is True
        assert sc[n]["rmse_deg"] <= 1.0, (n, sc[n]["rmse_deg"])
        rm.append(sc[n]["rmse_deg"])
    assert np.mean(rm) <= 0.8
    assert res["summary"]["n_usable"] == len(GOOD)


def test_written_angles_score_as_reported(bench):
    """The .mot read back against the truth computed independently (scipy) gives the reported statistics."""
    out, res = bench
    for n in GOOD:
        m = read_mot(out / n / "joint_angle.mot")
        assert m.labels == [COORD] and m.in_degrees
        tru = _truth_deg_scipy(OA, n)
        assert m.time_s[0] == 0.0 and np.allclose(np.diff(m.time_s), 0.008)
        k = m.time_s >= 5.0
        e = m.values[k, 0] - tru[k]
        assert np.isclose(np.sqrt(np.mean(e ** 2)), res["scenarios"][n]["rmse_deg"], rtol=1e-6)
        assert np.isclose(e.mean(), res["scenarios"][n]["bias_deg"], rtol=1e-6, atol=1e-9)
        assert np.isclose(np.abs(e).max(), res["scenarios"][n]["max_deg"], rtol=1e-6)
        assert (out / n / "arm.osim").is_file() and (out / n / "joint_angle.png").stat().st_size > 1000
    table = (out / "table.md").read_text()
    assert "| circle |" in table and "unusable" in table
    assert not (out / BAD).exists()


def test_cli_json_and_no_clobber(bench, capsys):
    out, _ = bench
    rc = main(["bench", "openaxes", str(OA), "-o", str(out), "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and "exists already" in err


# ------------------------------------------------------------------------------------------------ bad input
def _mini(tmp_path, names=("circle-250",)):
    """A copy of some scenarios (radius and carpus only) in tmp_path."""
    root = tmp_path / "oa"
    for n in names:
        for link in ("radius", "carpus"):
            for src, dst in ((OA / "groundtruth" / f"robot-{n}" / f"{link}.csv", root / "groundtruth" / f"robot-{n}"),
                             (OA / "synced_imu" / n / f"{link}_adx.csv", root / "synced_imu" / n)):
                dst.mkdir(parents=True, exist_ok=True)
                shutil.copy(need(src), dst)
    return root


def test_bad_scenarios_one_line_each_others_still_run(tmp_path, capsys):
    root = _mini(tmp_path, ("circle-250", "circle-150"))
    # a scenario missing a file
    (root / "synced_imu" / "missing-100").mkdir(parents=True)
    shutil.copy(root / "synced_imu" / "circle-150" / "radius_adx.csv", root / "synced_imu" / "missing-100")
    # truth and IMU row counts differ
    for sub in ("groundtruth/robot-short-100", "synced_imu/short-100"):
        shutil.copytree(root / sub.replace("short-100", "circle-150"), root / sub)
    p = root / "synced_imu" / "short-100" / "carpus_adx.csv"
    p.write_text("\n".join(p.read_text().splitlines()[:-10]) + "\n")
    # a NaN run in the truth
    for sub in ("groundtruth/robot-nan-100", "synced_imu/nan-100"):
        shutil.copytree(root / sub.replace("nan-100", "circle-150"), root / sub)
    p = root / "groundtruth" / "robot-nan-100" / "radius.csv"
    L = p.read_text().splitlines()
    for k in range(200, 230):
        c = L[k].split(",")
        L[k] = ",".join([c[0]] + ["nan"] * 4)
    p.write_text("\n".join(L) + "\n")
    shutil.rmtree(root / "groundtruth" / "robot-circle-150")
    shutil.rmtree(root / "synced_imu" / "circle-150")
    rc = main(["bench", "openaxes", str(root), "-o", str(tmp_path / "out"), "--json", "--no-plots"])
    cap = capsys.readouterr()
    assert rc == 0
    res = json.loads(cap.out)                                   # stdout: only the JSON
    sc = res["scenarios"]
    assert sc["circle-250"]["usable"] is True and sc["circle-250"]["rmse_deg"] <= 1.0
    assert "file missing" in sc["missing-100"]["reason"] and "carpus_adx.csv" in sc["missing-100"]["reason"]
    assert "IMU rows but" in sc["short-100"]["reason"]
    assert "NaN in 30 row(s)" in sc["nan-100"]["reason"] and "line 201" in sc["nan-100"]["reason"]
    warn = [line for line in cap.err.splitlines() if line.startswith("warning:")]
    assert len(warn) == 3
    assert all(not sc[n]["usable"] for n in ("missing-100", "short-100", "nan-100"))


def test_nothing_usable_exits_2(tmp_path, capsys):
    root = _mini(tmp_path)
    (root / "synced_imu" / "circle-250" / "radius_adx.csv").unlink()
    rc = main(["bench", "openaxes", str(root), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "imukin: error:" in err and "no usable scenario" in err and "file missing" in err
    assert not (tmp_path / "out").exists()


def test_padding_in_motion_is_detected_on_a_doctored_copy(tmp_path):
    """A good scenario with 2 s of its IMU rows replaced by copies of the first row while the robot moves."""
    root = _mini(tmp_path)
    p = root / "synced_imu" / "circle-250" / "carpus_adx.csv"
    L = p.read_text().splitlines()
    first = L[1].split(",", 1)[1]
    for k in range(1500, 1750):
        L[k] = f"{k - 1}," + first
    p.write_text("\n".join(L) + "\n")
    q = sync_quality(load_scenario(root, "circle-250"), OpenAxesSettings())
    assert not q.usable and "carpus IMU" in q.reason and "padded" in q.reason
    assert q.padded_moving_s["carpus"] > 1.5


def test_imus_that_do_not_share_a_hinge_are_not_scored():
    """The carpus gyroscope given a wobble about an axis across the hinge (0.3 rad/s at 0.2 Hz): the clocks still
    agree, but the joint-axis residual (0.01 rad/s on the real data) exceeds its limit and the scenario is refused."""
    from imukin.apps.openaxes import Scenario, run_scenario
    sc = load_scenario(need(OA), "circle-250")
    g = sc.gyr["carpus"].copy()
    g[:, 0] += 0.3 * np.sin(2 * np.pi * 0.2 * sc.time_s)
    bad = Scenario(sc.name, sc.time_s, sc.truth, sc.acc, {"radius": sc.gyr["radius"], "carpus": g})
    assert sync_quality(bad).usable
    r = run_scenario(bad)
    assert not r.usable and r.stats is None and "do not turn about one hinge" in r.reason
    assert run_scenario(sc).calibration["axis_residual_rad_s"] < 0.02


def test_unreadable_inputs_name_file_and_line(tmp_path, capsys):
    assert main(["bench", "openaxes", str(tmp_path), "-o", str(tmp_path / "out")]) == 2
    assert "no scenario found" in capsys.readouterr().err
    root = _mini(tmp_path)
    p = root / "synced_imu" / "circle-250" / "radius_adx.csv"
    L = p.read_text().splitlines()
    L[7] = L[7].replace(L[7].split(",")[3], "x")
    p.write_text("\n".join(L) + "\n")
    with pytest.raises(InputError) as e:
        load_scenario(root, "circle-250")
    assert f"{p}:8:" in str(e.value) and "not a number" in str(e.value)
    q = root / "groundtruth" / "robot-circle-250" / "carpus.csv"
    q.write_text(q.read_text().replace("QUATERNION_3", "Q3", 1))
    with pytest.raises(InputError, match="no column.*QUATERNION_3"):
        load_scenario(root, "circle-250")
