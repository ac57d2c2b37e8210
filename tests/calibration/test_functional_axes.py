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


def _gyro(R):
    d = (R[2:] * R[:-2].inv()).as_rotvec() * RATE / 2
    w = R[1:-1].inv().apply(d)
    return np.vstack([w[:1], w, w[-1:]])


def _universal(n=3000, b_deg=30.0, c_deg=0.0, seed=3):
    """Segment 2 = segment 1 * A * Rz(a) * Rx(b) * Ry(c) * B: a 2-DOF joint (c = 0) or a 3-DOF one."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    A, B = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
    a = np.radians(50) * np.sin(2 * np.pi * 0.3 * t)
    b = np.radians(b_deg) * np.sin(2 * np.pi * 0.47 * t + 1)
    c = np.radians(c_deg) * np.sin(2 * np.pi * 0.61 * t + 2)
    R1 = Rotation.from_rotvec(np.stack([0.8 * np.sin(2 * np.pi * f * t + p) for f, p in
                                        ((0.21, 0.3), (0.33, 1.1), (0.17, 2.0))], 1))
    R2 = (R1 * A * Rotation.from_rotvec(np.outer(a, [0, 0, 1])) * Rotation.from_rotvec(np.outer(b, [1, 0, 0]))
          * Rotation.from_rotvec(np.outer(c, [0, 1, 0])) * B)
    return R1, R2


def test_motion_that_does_not_fit_the_joint_model_is_refused_analytic():
    """A 2-DOF joint given as a hinge (30 deg about its second axis) and a 3-DOF joint (30 deg about its third)
    given as 2-DOF: refused, with the figure; the same joints with the right model pass with residual ~0."""
    R1, R2 = _universal()
    q1, q2 = R1.as_quat(scalar_first=True), R2.as_quat(scalar_first=True)
    with pytest.raises(InputError, match=r"joint 'ankle'.*does not fit a hinge: gyroscope residual .* rad/s .*"
                                         r"relative motion.*2- or 3-DOF"):
        functional_axes(gyr1_rad_s=_gyro(R1), gyr2_rad_s=_gyro(R2), rate_hz=RATE, joint="ankle")
    with pytest.raises(InputError, match=r"joint 'ankle'.*does not fit a hinge.*deg RMS"):
        functional_axes(q1=q1, q2=q2, joint="ankle")
    assert functional_axes(q1=q1, q2=q2, dof=2, joint="ankle").residual < 1e-3
    R1, R2 = _universal(c_deg=30.0)
    with pytest.raises(InputError, match=r"joint 'hip'.*does not fit a 2-DOF joint.*3-DOF"):
        functional_axes(q1=R1.as_quat(scalar_first=True), q2=R2.as_quat(scalar_first=True), dof=2, joint="hip")
    # a small second DOF (2 deg, soft-tissue size) still passes as a hinge, from both sources
    R1, R2 = _universal(b_deg=2.0)
    fg = functional_axes(gyr1_rad_s=_gyro(R1), gyr2_rad_s=_gyro(R2), rate_hz=RATE, joint="knee")
    assert fg.residual < 0.3 * fg.motion_rms
    functional_axes(q1=R1.as_quat(scalar_first=True), q2=R2.as_quat(scalar_first=True), joint="knee")


def test_accelerometer_columns_as_gyroscopes_refused():
    rng = np.random.default_rng(0)
    acc = np.array([0.0, 0.0, 9.81]) + 0.5 * rng.standard_normal((2000, 3))
    with pytest.raises(InputError, match=r"gyroscope 1 reads 9\.\d+ .*accelerometer"):
        functional_axes(gyr1_rad_s=acc, gyr2_rad_s=acc[::-1].copy(), rate_hz=RATE, joint="knee")


@pytest.mark.parametrize("name, dof", [("data_1D_01", 1), ("data_2D_01", 2), ("data_3D_01", 3)])
def test_real_joints_given_the_wrong_model_are_refused(name, dof):
    """The real dual-IMU rigs: the 1-DOF one passes as a hinge (gyroscopes: ratio 0.013; orientations 0.42 deg),
    the 2-DOF one as a 2-DOF joint (0.30 deg); 2D/3D given as hinges (gyroscope ratios 0.43 / 0.57, orientation
    residuals 29 / 18 deg) and 3D given as 2-DOF (7.2 deg) are refused. Ranges are angles (< 360 deg)."""
    from imukin.apps.dual_imu_bench import load_trial
    rate, a1, g1, a2, g2, q1, q2, d = load_trial(need(SHARED / "dual_imu_joint" / f"{name}.mat"))
    assert d == dof
    hinge = [lambda: functional_axes(gyr1_rad_s=g1, gyr2_rad_s=g2, rate_hz=rate, joint=name),
             lambda: functional_axes(q1=q1, q2=q2, joint=name)]
    if dof == 1:
        for f in hinge:
            f()
    else:
        for f in hinge:
            with pytest.raises(InputError, match=rf"joint '{name}': the motion does not fit a hinge"):
                f()
    if dof <= 2:
        assert functional_axes(q1=q1, q2=q2, dof=2, joint=name).residual < 1.0
    else:
        with pytest.raises(InputError, match="does not fit a 2-DOF joint"):
            functional_axes(q1=q1, q2=q2, dof=2, joint=name)
    r = functional_axes(q1=q1, q2=q2, dof=2, joint=name, max_residual_deg=np.inf)
    assert np.all(r.range_deg < 360), r.range_deg
    with pytest.raises(InputError, match="accelerometer"):
        functional_axes(gyr1_rad_s=a1, gyr2_rad_s=a2, rate_hz=rate, joint=name)
