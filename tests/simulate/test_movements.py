import numpy as np
import pytest

from imukin.errors import InputError
from imukin.simulate import SitToStandParams, sit_to_stand, static_pose_20s
from imukin.simulate.builtin import COORDINATES, default_pelvis_height
from imukin.simulate.movements import minimum_jerk
from imukin.simulate.orientations import motion_to_q


def _keytimes(m):
    return [(k.split("@")[0], float(k.split("@")[1])) for k in m.header["keyframes"].split(";")]


def test_seated_and_standing_postures():
    m = sit_to_stand(100.0)
    assert m.labels == [c[0] for c in COORDINATES] and m.in_degrees
    # seated at start and end: knee about 90, hip about 90, ankle dorsiflexion 10-15
    for row in (0, -1):
        for s in "rl":
            assert m.column(f"knee_angle_{s}")[row] == pytest.approx(90, abs=5)
            assert m.column(f"hip_flexion_{s}")[row] == pytest.approx(90, abs=10)
            assert 10 <= m.column(f"ankle_angle_{s}")[row] <= 15
    # standing in the middle: everything near zero, pelvis at standing height
    kt = _keytimes(m)
    stand = [t for name, t in kt if name == "stand"]
    i = int(round(np.mean(stand) * 100))
    assert m.column("knee_angle_r")[i] == pytest.approx(0, abs=1e-9)
    assert m.column("pelvis_ty")[i] == pytest.approx(default_pelvis_height(1.75))
    assert m.column("pelvis_ty")[0] < default_pelvis_height(1.75) - 0.3
    assert m.column("pelvis_tx")[0] < -0.2   # seated, the pelvis is behind the feet
    # clamped coordinates within range
    for j, (name, _, mt, (lo, hi), clamped) in enumerate(COORDINATES):
        if clamped and mt == "rotational":
            assert np.all(m.values[:, j] >= np.degrees(lo) - 1e-9) and np.all(m.values[:, j] <= np.degrees(hi) + 1e-9)


def test_feet_stay_on_the_floor(builtin_model):
    m = sit_to_stand(100.0, SitToStandParams(seated_knee_deg=95, seated_ankle_deg=14, lean_trunk_deg=40))
    q = motion_to_q(builtin_model, m)
    R, p = builtin_model.forward_kinematics(q, ["calcn_r", "calcn_l", "toes_r", "torso"])
    assert np.ptp(p[:, :3], axis=0).max() < 1e-12            # heels and toes do not move
    assert np.abs(p[:, :3, 1]).max() < 1e-12                  # soles on y = 0
    assert np.abs(R[:, 0] - np.eye(3)).max() < 1e-12          # feet flat
    # the trunk is upright when seated and leans forward (top ahead of the base) at seat-off
    up = R[:, 3][:, :, 1]
    assert up[0] == pytest.approx([0, 1, 0], abs=1e-12)
    assert up[:, 0].max() == pytest.approx(np.sin(np.radians(40)), abs=1e-6)


def test_minimum_jerk_transitions():
    rate = 200.0
    m = sit_to_stand(rate, repetitions=2)
    x = m.column("knee_angle_r")
    v = np.gradient(x, 1 / rate)
    a = np.gradient(v, 1 / rate)
    # rest at every keyframe, peak speed of a minimum-jerk move = 1.875 x mean speed
    for name, t in _keytimes(m):
        i = min(int(round(t * rate)), x.size - 1)
        assert abs(v[i]) < 1.0
    rise = SitToStandParams().rise_s
    assert np.abs(v).max() == pytest.approx(1.875 * 90 / rise, rel=1e-3)
    assert np.abs(np.diff(a)).max() < 50  # no acceleration jumps
    s = minimum_jerk(np.linspace(0, 1, 11))
    assert s[0] == 0 and s[-1] == 1 and s[5] == pytest.approx(0.5)


def test_static_pose_20s(builtin_model):
    m = static_pose_20s()
    assert m.values.shape == (2000, len(COORDINATES))
    assert m.time_s[-1] == pytest.approx(19.99)
    q = motion_to_q(builtin_model, m)
    assert np.allclose(q, builtin_model.default_q)


def test_bad_params():
    with pytest.raises(InputError):
        SitToStandParams(seated_knee_deg=170)
    with pytest.raises(InputError):
        sit_to_stand(repetitions=0)
