import xml.etree.ElementTree as ET

import numpy as np

import pytest

from imukin.errors import InputError
from imukin.model.osim import load_osim
from imukin.simulate import lower_limb_osim, write_lower_limb_osim
from imukin.simulate.builtin import (ANKLE_HEIGHT_RATIO, COORDINATES, IMU_BODIES, SHANK_LENGTH_RATIO,
                                     THIGH_LENGTH_RATIO, default_pelvis_height)
from imukin.rotation import body_fixed_xyz
from tests.conftest import opensim_fk_error

BODIES = ["pelvis", "femur_r", "tibia_r", "calcn_r", "toes_r", "femur_l", "tibia_l", "calcn_l", "toes_l", "torso"]


def _frames(model):
    return [f"/bodyset/{b}" for b in BODIES] + [f"/bodyset/{b}/{b}_imu" for b in IMU_BODIES]


def _random_poses(model, n, seed):
    rng = np.random.default_rng(seed)
    lo = np.array([max(c.range[0], -3.0) for c in model.coordinates])
    hi = np.array([min(c.range[1], 3.0) for c in model.coordinates])
    return rng.uniform(lo, hi, (n, lo.size))


def test_structure(builtin_model):
    m = builtin_model
    assert sorted(m.bodies) == sorted(BODIES)
    assert m.coordinate_names == [c[0] for c in COORDINATES]
    assert len(m.coordinates) == 21 and not m.couplers
    for b in IMU_BODIES:
        assert m.has_frame(f"{b}_imu")
    for c in m.coordinates:
        assert c.range[0] <= c.default <= c.range[1]
    assert m.coordinates[m.coord_index("knee_angle_r")].range == pytest.approx((0.0, np.radians(120)))
    assert m.coordinates[m.coord_index("pelvis_ty")].motion_type == "translational"
    no_imu = ET.fromstring(lower_limb_osim(imus=False))
    assert not [f for f in no_imu.iter("PhysicalOffsetFrame") if f.get("name").endswith("_imu")]


@pytest.mark.parametrize("height", [1.5, 1.75, 1.95])
def test_anthropometric_scaling(tmp_path, height):
    mass = 60.0 + 10 * height
    m = load_osim(write_lower_limb_osim(tmp_path / "m.osim", height, mass))
    _, p = m.forward_kinematics(m.default_q[None], ["femur_r", "tibia_r", "calcn_r", "toes_r", "femur_l",
                                                    "tibia_l", "/jointset/ankle_r/tibia_r_offset"])
    p = p[0]
    assert np.linalg.norm(p[1] - p[0]) == pytest.approx(THIGH_LENGTH_RATIO * height, abs=1e-12)
    assert np.linalg.norm(p[5] - p[4]) == pytest.approx(THIGH_LENGTH_RATIO * height, abs=1e-12)
    assert np.linalg.norm(p[6] - p[1]) == pytest.approx(SHANK_LENGTH_RATIO * height, abs=1e-12)
    assert p[6][1] == pytest.approx(ANKLE_HEIGHT_RATIO * height, abs=1e-12)  # ankle above the floor
    assert p[2][1] == pytest.approx(0.0, abs=1e-12) and p[3][1] == pytest.approx(0.0, abs=1e-12)  # soles on y=0
    assert m.default_q[m.coord_index("pelvis_ty")] == pytest.approx(default_pelvis_height(height))
    root = ET.parse(tmp_path / "m.osim").getroot()
    masses = {b.get("name"): float(b.find("mass").text) for b in root.iter("Body")}
    assert masses["femur_r"] == pytest.approx(0.100 * mass) and masses["tibia_l"] == pytest.approx(0.0465 * mass)
    assert sum(masses.values()) == pytest.approx(mass)


def test_sign_conventions(builtin_model):
    m = builtin_model

    def pose(**kw):
        q = m.default_q.copy()
        for k, v in kw.items():
            q[m.coord_index(k)] = np.radians(v)
        _, p = m.forward_kinematics(q[None], ["femur_r", "tibia_r", "calcn_r", "toes_r", "femur_l", "tibia_l",
                                              "/jointset/ankle_r/tibia_r_offset"])
        return p[0]

    p = pose(hip_flexion_r=30)
    assert p[1][0] > p[0][0] + 0.1                         # flexion: knee forward
    p = pose(knee_angle_r=60)
    assert p[6][0] < p[1][0] - 0.1                         # knee flexion: ankle behind the knee
    p0, p = pose(), pose(ankle_angle_r=15)
    assert p[3][1] > p0[3][1] + 0.02                       # dorsiflexion: toes up
    p = pose(hip_adduction_r=10, hip_adduction_l=10)
    assert p[1][2] < p[0][2] - 0.02 and p[5][2] > p[4][2] + 0.02   # adduction moves both knees medially
    pr, pl = pose(hip_flexion_r=20, hip_adduction_r=8, hip_rotation_r=15, knee_angle_r=40),\
        pose(hip_flexion_l=20, hip_adduction_l=8, hip_rotation_l=15, knee_angle_l=40)
    mirror = np.array([1, 1, -1])
    assert np.allclose(pr[[0, 1]], pl[[4, 5]] * mirror, atol=1e-12)  # left mirrors right


def test_write_refuses_to_overwrite(tmp_path):
    path = write_lower_limb_osim(tmp_path / "m.osim")
    with pytest.raises(InputError):
        write_lower_limb_osim(path)
    write_lower_limb_osim(path, 1.6, 55.0, overwrite=True)
    with pytest.raises(InputError):
        lower_limb_osim(height_m=17.5)


@pytest.mark.parametrize("size", [None, (1.55, 52.0), (1.98, 95.0)])
def test_fk_matches_opensim(opensim, builtin_path, builtin_model, tmp_path, size):
    osim = opensim
    if size is None:
        path, m = builtin_path, builtin_model
    else:
        path = write_lower_limb_osim(tmp_path / "m.osim", *size)
        m = load_osim(path)
    model = osim.Model(str(path))
    state = model.initSystem()
    frames = _frames(m)
    poses = np.vstack([m.default_q[None], _random_poses(m, 25, 7)])
    worst_R, worst_p = opensim_fk_error(osim, model, state, m, poses, frames)
    assert worst_R < 1e-9 and worst_p < 1e-9, (worst_R, worst_p)


def test_imu_frames_are_offset_as_written(builtin_model):
    root = ET.fromstring(lower_limb_osim())
    m = builtin_model
    R, _ = m.forward_kinematics(m.default_q[None], [f"{b}_imu" for b in IMU_BODIES] + list(IMU_BODIES))
    n = len(IMU_BODIES)
    for k, b in enumerate(IMU_BODIES):
        el = next(f for f in root.iter("PhysicalOffsetFrame") if f.get("name") == f"{b}_imu")
        assert el.find("socket_parent").text == ".."
        o = np.array(el.find("orientation").text.split(), float)
        Rbs = R[0, n + k].T @ R[0, k]
        assert np.allclose(Rbs, body_fixed_xyz(o), atol=1e-12)
        assert np.degrees(np.arccos((np.trace(Rbs) - 1) / 2)) > 30  # a non-trivial mounting
    # thigh sensors: x down the segment, z lateral
    Rr = R[0, n + 1].T @ R[0, 1]
    assert Rr[:, 0] @ [0, -1, 0] > 0.95 and Rr[:, 2] @ [0, 0, 1] > 0.95
    Rl = R[0, n + 4].T @ R[0, 4]
    assert Rl[:, 0] @ [0, -1, 0] > 0.95 and Rl[:, 2] @ [0, 0, -1] > 0.95
