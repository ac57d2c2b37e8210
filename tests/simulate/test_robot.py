import xml.etree.ElementTree as ET

import numpy as np

import pytest

from imukin.errors import InputError
from imukin.model.osim import load_osim
from imukin.simulate import multi_joint_trial, robot_protocol, robot_trial, tm5_900_osim, write_tm5_900_osim
from imukin.simulate.robot import (BODIES, COORDINATES, IMU_BODIES, JOINT_RANGE_DEG, LINK_LENGTHS_M,
                                   MAX_SPEED_DEG_S, NEUTRAL_POSE_DEG, SENSORS, activation_movement, sweep)
from tests.conftest import opensim_fk_error


@pytest.fixture(scope="module")
def robot_path(tmp_path_factory):
    return write_tm5_900_osim(tmp_path_factory.mktemp("robot") / "tm5_900.osim")


@pytest.fixture(scope="module")
def robot(robot_path):
    return load_osim(robot_path)


def _frames():
    return [f"/bodyset/{b}" for b in BODIES] + [f"/bodyset/{b}/{b}_imu" for b in IMU_BODIES]


def test_table_3_1_constants():
    assert JOINT_RANGE_DEG == (270, 180, 155, 180, 180, 270)
    assert MAX_SPEED_DEG_S == (190, 190, 190, 235, 235, 235)
    assert NEUTRAL_POSE_DEG == (0, 0, 0, 90, 0, 0)
    # nominal TM5-900 dimensions (Techman's ROS description)
    L = LINK_LENGTHS_M
    assert (L["base_height"], L["upper_arm"], L["forearm"]) == (0.1452, 0.429, 0.4115)
    assert (L["elbow_offset"], L["wrist_1"], L["wrist_2"]) == (0.1223, 0.106, 0.11315)


def test_structure(robot):
    m = robot
    assert sorted(m.bodies) == sorted(BODIES)
    assert m.coordinate_names == list(COORDINATES)
    assert not m.couplers
    for c, r, n in zip(m.coordinates, JOINT_RANGE_DEG, NEUTRAL_POSE_DEG):
        assert c.range == pytest.approx((-np.radians(r), np.radians(r)))
        assert c.clamped and not c.locked and c.motion_type == "rotational"
        assert c.default == pytest.approx(np.radians(n))
    for s in SENSORS:
        assert m.has_frame(s)
    no_imu = ET.fromstring(tm5_900_osim(imus=False))
    assert not [f for f in no_imu.iter("PhysicalOffsetFrame") if f.get("name").endswith("_imu")]
    locked = load_osim(write_tm5_900_osim(m.source + ".locked.osim", locked=("joint_2", "joint_4")))
    assert [c.locked for c in locked.coordinates] == [False, True, False, True, False, False]
    with pytest.raises(InputError):
        tm5_900_osim(locked=("joint_7",))


def test_geometry_and_axes(robot):
    m = robot
    q = m.default_q
    names = list(BODIES)
    R, p = m.forward_kinematics(q[None], names)
    R, p = R[0], p[0]
    L = LINK_LENGTHS_M
    assert p[1] == pytest.approx([0, L["base_height"], 0], abs=1e-12)           # shoulder above the base
    assert np.linalg.norm(p[3] - p[2]) == pytest.approx(L["upper_arm"], abs=1e-12)
    assert np.linalg.norm(p[4] - p[3]) == pytest.approx(np.hypot(L["forearm"], L["elbow_offset"]), abs=1e-12)
    assert np.linalg.norm(p[5] - p[4]) == pytest.approx(L["wrist_1"], abs=1e-12)
    assert np.linalg.norm(p[6] - p[5]) == pytest.approx(L["wrist_2"], abs=1e-12)
    # neutral pose: joint 1 turns about the vertical, joints 2-5 about horizontal axes
    axes = R[1:, :, 2]  # each link's z axis is its joint's axis
    assert abs(axes[0] @ [0, 1, 0]) == pytest.approx(1.0)
    for k in (1, 2, 3, 4):
        assert abs(axes[k][1]) < 1e-12
    assert abs(axes[1] @ axes[2]) == pytest.approx(1.0)  # joints 2 and 3 parallel
    # with every joint at 0 the arm stands straight up
    _, p0 = m.forward_kinematics(np.zeros((1, 6)), ["link_3", "link_4"])
    assert p0[0, 0, [0, 2]] == pytest.approx([0, 0], abs=1e-12)
    assert p0[0, 0, 1] == pytest.approx(L["base_height"] + L["upper_arm"])


def test_fk_matches_opensim(opensim, robot_path, robot):
    osim = opensim
    m = robot
    model = osim.Model(str(robot_path))
    state = model.initSystem()
    frames = _frames()
    rng = np.random.default_rng(3)
    lim = np.radians(JOINT_RANGE_DEG)
    poses = np.vstack([m.default_q[None], np.zeros((1, 6)), rng.uniform(-lim, lim, (30, 6))])
    worst_R, worst_p = opensim_fk_error(osim, model, state, m, poses, frames)
    assert worst_R < 1e-9 and worst_p < 1e-9, (worst_R, worst_p)
    cs = model.getCoordinateSet()
    # defaults (the neutral pose) and ranges as OpenSim reads them
    for i, c in enumerate(m.coordinates):
        oc = cs.get(c.name)
        assert oc.getDefaultValue() == pytest.approx(c.default)
        assert (oc.getRangeMin(), oc.getRangeMax()) == pytest.approx(c.range)


def test_locked_model_loads_in_opensim(opensim, tmp_path):
    path = write_tm5_900_osim(tmp_path / "locked.osim", imus=False, locked=("joint_2", "joint_4", "joint_6"))
    model = opensim.Model(str(path))
    state = model.initSystem()
    assert model.getCoordinateSet().get("joint_4").getLocked(state)
    assert model.getCoordinateSet().get("joint_4").getValue(state) == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("rng_deg,speed", [(30, 9.5), (90, 47.5), (45, 58.75), (75, 11.75)])
def test_sweep_amplitude_and_constant_speed(rng_deg, speed):
    rate = 200.0
    t, x = sweep(rng_deg, speed, rate, cycles=3, ramp_s=0.25)
    assert x.max() == pytest.approx(rng_deg, abs=1e-6) and x.min() == pytest.approx(-rng_deg, abs=1e-6)
    assert x[0] == 0 and x[-1] == 0
    v = np.diff(x) * rate
    assert np.abs(v).max() <= speed * (1 + 1e-9)
    # cruising at the requested speed most of the time
    cruise = np.isclose(np.abs(v), speed, rtol=1e-9)
    T = 12 * rng_deg / speed
    assert cruise.mean() > (T - 7 * 0.25) / (T + 7 * 0.25) - 0.02
    # 3 cycles: travel 12 A, duration 12 A / v plus one ramp per leg
    assert t[-1] == pytest.approx(12 * rng_deg / speed + 7 * 0.25, abs=7 / rate)
    assert np.abs(np.diff(v) * rate).max() < 3.0 * speed / 0.25  # finite acceleration: smooth ramps


def test_robot_trial_sections():
    m = robot_trial(3, 60, 20, 100.0)
    h = {k: float(v) for k, v in m.header.items() if k.endswith("_s")}
    t = m.time_s
    assert m.labels == list(COORDINATES) and m.in_degrees
    assert np.allclose(np.diff(t), 0.01)
    still = (t >= h["still_start_s"]) & (t <= h["still_end_s"])
    assert h["still_end_s"] - h["still_start_s"] == pytest.approx(5.0 - 0.01)
    assert np.allclose(m.values[still], NEUTRAL_POSE_DEG)
    sw = (t >= h["sweep_start_s"]) & (t <= h["sweep_end_s"])
    j3 = m.column("joint_3")[sw]
    assert j3.max() == pytest.approx(60, abs=1e-6) and j3.min() == pytest.approx(-60, abs=1e-6)
    v = np.abs(np.diff(m.column("joint_3")[sw])) * 100
    assert v.max() == pytest.approx(0.20 * 190, rel=1e-9)
    after = t >= h["sweep_start_s"]
    others = [c for c in COORDINATES if c != "joint_3"]
    assert np.allclose(np.column_stack([m.column(c) for c in others])[after], [0, 0, 90, 0, 0])
    # activation: every joint moves a little, one after the other, and returns
    act = t < h["activation_end_s"]
    moved = np.ptp(m.values[act], axis=0)
    assert np.all(moved > 5) and np.all(moved < 12)
    assert m.values[act][0] == pytest.approx(NEUTRAL_POSE_DEG)
    # nothing ever exceeds its range or its maximum speed
    speeds = np.abs(np.diff(m.values, axis=0)) * 100
    assert np.all(speeds.max(axis=0) <= np.array(MAX_SPEED_DEG_S))
    assert np.all(np.abs(m.values - NEUTRAL_POSE_DEG) <= np.array(JOINT_RANGE_DEG))


def test_activation_is_smooth():
    a = activation_movement(100.0, 6.0, 5.0)
    assert a.shape == (600, 6)
    assert np.abs(a).max() == pytest.approx(5.0, abs=0.01)
    v = np.diff(a, axis=0) * 100
    assert np.abs(v).max() < 60  # at most about a quarter of the slowest joint's maximum speed
    assert np.abs(np.diff(v, axis=0)).max() * 100 < 600  # no velocity jumps


def test_protocol_has_75_trials():
    p = robot_protocol()
    assert len(p) == 75 and len({t.name for t in p}) == 75
    assert {t.joint for t in p} == {1, 3, 5}
    assert sorted({t.range_deg for t in p}) == [30, 45, 60, 75, 90]
    assert sorted({t.speed_pct for t in p}) == [5, 10, 15, 20, 25]
    t = next(t for t in p if t.joint == 5 and t.speed_pct == 20)
    assert t.speed_deg_s == pytest.approx(47.0)
    assert next(t for t in p if t.joint == 1).plane == "horizontal"


def test_every_protocol_trial_within_limits():
    for spec in robot_protocol():
        m = robot_trial(spec.joint, spec.range_deg, spec.speed_pct, 50.0, activation_s=0.0, still_s=1.0)
        v = np.abs(np.diff(m.values, axis=0)) * 50
        assert v[:, spec.joint - 1].max() <= spec.speed_deg_s * (1 + 1e-9)
        assert np.abs(m.column(f"joint_{spec.joint}")).max() == pytest.approx(spec.range_deg, abs=1e-6)


def test_multi_joint_trial():
    m = multi_joint_trial(rate_hz=100.0)
    h = {k: float(v) for k, v in m.header.items() if k.endswith("_s")}
    sw = (m.time_s >= h["sweep_start_s"]) & (m.time_s <= h["sweep_end_s"])
    amp = {1: 60, 3: 45, 5: 75}
    for j, a in amp.items():
        x = m.column(f"joint_{j}")[sw]
        assert x.max() == pytest.approx(a, abs=1e-6) and x.min() == pytest.approx(-a, abs=1e-6)
    # all three move at once
    moving = np.abs(np.diff(m.values[sw], axis=0)) > 1e-9
    assert np.any(moving[:, 0] & moving[:, 2] & moving[:, 4])
    assert np.allclose(m.values[sw][:, [1, 3, 5]], [0, 90, 0])
    v = np.abs(np.diff(m.values, axis=0)) * 100
    assert np.all(v.max(axis=0) <= np.array(MAX_SPEED_DEG_S))


def test_bad_input():
    with pytest.raises(InputError):
        robot_trial(7, 30, 5)
    with pytest.raises(InputError):
        robot_trial(3, 160, 5)       # +-160 leaves joint 3's +-155
    with pytest.raises(InputError):
        robot_trial(1, 30, 120)      # above the maximum speed
    with pytest.raises(InputError):
        sweep(-5, 10)
    with pytest.raises(InputError):
        multi_joint_trial(((1, 30, 5), (1, 45, 5)))


def test_write_refuses_to_overwrite(tmp_path):
    p = write_tm5_900_osim(tmp_path / "r.osim")
    with pytest.raises(InputError):
        write_tm5_900_osim(p)
    write_tm5_900_osim(p, overwrite=True, imus=False)
