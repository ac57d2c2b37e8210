"""functional_axes against analytic joints (known axes) and against the real dual-IMU hinge's optical truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.calibration import functional_axes
from imukin.errors import InputError
from tests.conftest import SHARED, need

RATE = 100.0


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(abs(a @ b), -1, 1)))


def _hinge(seed=0, n=3000, amp_deg=60.0, parent_turns=True):
    """Segment 1 turning about everything (if parent_turns), segment 2 = segment 1 * A * Rz(theta) * B: the hinge
    is A's z in frame 1 and B^T z in frame 2. Returns q1, q2, gyro 1, gyro 2 (sensor frames) and the axes."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    A, B = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
    th = np.radians(amp_deg) * np.sin(2 * np.pi * 0.4 * t) + np.radians(10) * np.sin(2 * np.pi * 1.3 * t)
    if parent_turns:
        rv = np.stack([0.8 * np.sin(2 * np.pi * f * t + p) for f, p in ((0.21, 0.3), (0.33, 1.1), (0.17, 2.0))], 1)
    else:
        rv = np.zeros((n, 3))
    R1 = Rotation.from_rotvec(rv)
    R2 = R1 * A * Rotation.from_rotvec(np.outer(th, [0, 0, 1])) * B
    def gyro(R):   # body-frame rate from the orientations by central differences
        d = (R[2:] * R[:-2].inv()).as_rotvec() * RATE / 2   # world frame
        w = R[1:-1].inv().apply(d)
        return np.vstack([w[:1], w, w[-1:]])
    j1 = A.apply([0, 0, 1.0])
    j2 = B.inv().apply([0, 0, 1.0])
    return R1.as_quat(scalar_first=True), R2.as_quat(scalar_first=True), gyro(R1), gyro(R2), j1, j2


def test_hinge_from_orientations_and_gyroscopes_analytic():
    q1, q2, g1, g2, j1, j2 = _hinge()
    fo = functional_axes(q1=q1, q2=q2, joint="knee")
    assert _angle(fo.axis1, j1) < 1e-6 and _angle(fo.axis2, j2) < 1e-6
    assert fo.residual < 1e-6 and fo.range_deg[0] == pytest.approx(140, abs=8)
    # the same axis direction on both sides: j1 = R12 j2 at every sample
    R12 = Rotation.from_quat(q1, scalar_first=True).inv() * Rotation.from_quat(q2, scalar_first=True)
    assert np.allclose(R12.apply(fo.axis2), fo.axis1, atol=1e-6)
    fg = functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=RATE, joint="knee", hint1=j1)
    assert _angle(fg.axis1, j1) < 0.05 and _angle(fg.axis2, j2) < 0.05
    assert fg.axis1 @ j1 > 0 and np.allclose(R12.apply(fg.axis2), fg.axis1, atol=2e-3)   # relative sign right
    assert fg.range_deg[0] == pytest.approx(fo.range_deg[0], abs=2)


def test_two_dof_from_orientations_analytic():
    rng = np.random.default_rng(3)
    n = 3000
    t = np.arange(n) / RATE
    A, B = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
    a = np.radians(50) * np.sin(2 * np.pi * 0.3 * t)
    b = np.radians(30) * np.sin(2 * np.pi * 0.47 * t + 1)
    R1 = Rotation.from_rotvec(np.outer(np.sin(0.2 * t), [0.3, 0.5, 0.1]))
    R2 = R1 * A * Rotation.from_rotvec(np.outer(a, [0, 0, 1])) * Rotation.from_rotvec(np.outer(b, [1, 0, 0])) * B
    fa = functional_axes(q1=R1.as_quat(scalar_first=True), q2=R2.as_quat(scalar_first=True), dof=2, joint="ankle")
    assert _angle(fa.axis1, A.apply([0, 0, 1.0])) < 1e-4
    assert _angle(fa.axis2, B.inv().apply([1.0, 0, 0])) < 1e-4
    assert fa.axes_angle_deg == pytest.approx(90, abs=1e-3) or fa.axes_angle_deg == pytest.approx(90, abs=1e-3)
    assert fa.range_deg == pytest.approx([100, 60], abs=5)


def test_refuses_an_axis_the_movement_does_not_excite():
    q1, q2, g1, g2, *_ = _hinge(amp_deg=0.0)   # only the 10 deg wobble: below a 25 deg threshold
    with pytest.raises(InputError, match=r"joint 'knee_r'.*does not excite") as e:
        functional_axes(q1=q1, q2=q2, joint="knee_r", min_range_deg=25)
    assert "flex and extend" in e.value.hint
    with pytest.raises(InputError, match="knee_r"):
        functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=RATE, joint="knee_r", min_range_deg=25)
    # a 2-DOF joint moved about one axis only
    rng = np.random.default_rng(1)
    t = np.arange(2000) / RATE
    R2 = Rotation.from_rotvec(np.outer(np.radians(40) * np.sin(t), [0, 0, 1])) * Rotation.random(random_state=rng)
    R1 = Rotation.identity(2000)
    with pytest.raises(InputError, match="ankle_r.*axis [12] moved"):
        functional_axes(q1=R1.as_quat(scalar_first=True), q2=R2.as_quat(scalar_first=True), dof=2, joint="ankle_r")
    # still segments: gyroscopes cannot tell
    with pytest.raises(InputError, match="knee_r"):
        functional_axes(gyr1_rad_s=np.zeros((500, 3)), gyr2_rad_s=np.zeros((500, 3)), rate_hz=RATE, joint="knee_r")


def test_gyroscopes_need_the_parent_to_turn():
    *_, g1, g2, j1, j2 = _hinge(parent_turns=False)
    with pytest.raises(InputError, match="do not determine"):
        functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=RATE, joint="elbow")


def test_bad_arguments():
    with pytest.raises(InputError, match="either both gyroscopes"):
        functional_axes(joint="x")
    with pytest.raises(InputError, match="deg/s"):
        functional_axes(gyr1_rad_s=np.full((100, 3), 90.0), gyr2_rad_s=np.zeros((100, 3)), rate_hz=RATE)
    with pytest.raises(InputError, match="2-DOF joint need orientations"):
        functional_axes(gyr1_rad_s=np.zeros((100, 3)), gyr2_rad_s=np.zeros((100, 3)), rate_hz=RATE, dof=2)
    with pytest.raises(InputError, match="dof must be 1 or 2"):
        functional_axes(q1=np.zeros((10, 4)), q2=np.zeros((10, 4)), dof=3)


def test_real_hinge_axis_matches_the_optical_axis():
    """data_1D_01 (Weygers & Kok 2020 via dfjimu): the hinge axis from the raw gyroscopes within 2 deg of the axis
    the Vicon orientations of the two segments show (the issue's target); measured 0.30 / 0.55 deg."""
    from imukin.apps.dual_imu_bench import load_trial
    rate, a1, g1, a2, g2, q1, q2, _ = load_trial(need(SHARED / "dual_imu_joint" / "data_1D_01.mat"))
    opt = functional_axes(q1=q1, q2=q2, joint="hinge")
    assert opt.residual < 1.0   # deg: the rig is a hinge
    fg = functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=rate, joint="hinge", hint1=opt.axis1)
    assert _angle(fg.axis1, opt.axis1) < 2.0 and _angle(fg.axis2, opt.axis2) < 2.0
    assert fg.axis2 @ opt.axis2 > 0   # the relative sign from the data, not from a hint
    assert fg.range_deg[0] == pytest.approx(opt.range_deg[0], rel=0.05)
