"""imukin's IMU simulator against OpenSim 4.6's own computation of IMU signals.

OpenSim: AnalyzeTool driven by the coordinates (no low-pass filter) with an IMUDataReporter
(``compute_accelerations_without_forces``), on the calibrated Rajagopal model of the OpenSense
example, whose eight IMU components sit on its ``<body>_imu`` frames, and 2 s of a real gait
trial (OpenSense IK of the example's Xsens recording, ik_full.mot, 8-10 s). How OpenSim computes
them (opensim-core, IMU.h / IMUDataReporter.cpp / AnalyzeTool): the coordinates are fitted with
GCVSpline(degree 5, no smoothing); speeds are that spline's derivative; the reporter prescribes
the coordinates with a PositionMotion built from the same kind of spline, so the accelerations
are its second derivative. ``orientation_as_quaternion`` is R_GS; ``gyroscope_signal`` is the
frame's angular velocity (found here in the sensor frame in 4.6); ``accelerometer_signal`` is
R_GS^T (a_G - g), gravity included as an accelerometer measures it. Both conventions are
detected below, not assumed.

imukin fits the same natural quintic spline and differentiates it analytically through the
kinematic tree (imukin.simulate.imu). Residual: the shank and foot accelerations differ from
OpenSim's reporter by ~0.01-0.03 m/s^2 RMS where every other IMU agrees to ~1e-5; there imukin
matches OpenSim's *own poses* differentiated numerically (checked at a few samples with
OpenSim's API), so the difference is in OpenSim's analytic acceleration through the
spline-driven walker knee, not in the motion or the model.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.io.storage import read_mot, read_sto, read_vec3_sto, write_mot
from imukin.io.table import MotionTable
from imukin.model.osim import load_osim
from imukin.simulate.imu import fit_motion_spline, simulate_imu
from tests.conftest import REFERENCE, need, reference_q

MODEL = REFERENCE / "Rajagopal_2015_calibrated.osim"
MOTION = REFERENCE / "ik_full.mot"
T0, T1 = 8.0, 10.0
IMUS = ["pelvis_imu", "femur_r_imu", "tibia_r_imu", "calcn_r_imu", "femur_l_imu", "tibia_l_imu", "calcn_l_imu",
        "torso_imu"]
G = np.array([0.0, -9.80665, 0.0])


def _rms(x):
    return float(np.sqrt(np.mean(np.sum(np.asarray(x) ** 2, axis=-1))))


@pytest.fixture(scope="module")
def parity(tmp_path_factory, opensim):
    need(MODEL)
    need(MOTION)
    osim = opensim
    osim.Logger.setLevelString("Off")  # the reporter's PositionMotion leaves the assembler nothing to move
    tmp = tmp_path_factory.mktemp("imu_parity")
    model = load_osim(MODEL)
    mot = read_mot(MOTION)
    sel = (mot.time_s >= T0 - 1e-9) & (mot.time_s <= T1 + 1e-9)
    q = model.complete(reference_q(model, MotionTable(mot.time_s[sel], mot.labels, mot.values[sel], True,
                                                      mot.header, mot.name)))
    # one .mot for both, every coordinate in degrees (the *_beta columns made consistent with their coupler)
    deg = np.column_stack([np.degrees(q[:, i]) if c.motion_type == "rotational" else q[:, i]
                           for i, c in enumerate(model.coordinates)])
    trial_mot = MotionTable(mot.time_s[sel], model.coordinate_names, deg, True, {}, "gait")
    path = write_mot(trial_mot, tmp / "gait.mot")

    tool = osim.AnalyzeTool()
    tool.setName("osim")
    tool.setModelFilename(str(MODEL))
    tool.setCoordinatesFileName(str(path))
    tool.setLowpassCutoffFrequency(-1)
    tool.setInitialTime(float(trial_mot.time_s[0]))
    tool.setFinalTime(float(trial_mot.time_s[-1]))
    tool.setResultsDir(str(tmp))
    rep = osim.IMUDataReporter()
    rep.setName("IMUDataReporter")
    rep.set_compute_accelerations_without_forces(True)
    rep.setInDegrees(False)
    tool.updAnalysisSet().cloneAndAppend(rep)
    tool.printToXML(str(tmp / "analyze.xml"))
    try:
        osim.AnalyzeTool(str(tmp / "analyze.xml")).run()
    finally:
        osim.Logger.setLevelString("Error")
    ori = read_sto(tmp / "osim_orientations.sto")
    _, gyr, _ = read_vec3_sto(tmp / "osim_angular_velocity.sto")
    _, acc, _ = read_vec3_sto(tmp / "osim_linear_accelerations.sto")
    sim = simulate_imu(model, trial_mot, IMUS)
    return dict(sim=sim, ori=ori, gyr=gyr, acc=acc, time=ori.time_s, model=model, motion=trial_mot, tmp=tmp)


def test_same_samples(parity):
    assert np.allclose(parity["time"], parity["sim"].truth.time_s, atol=1e-9)
    assert set(IMUS) <= set(parity["ori"].names)
    assert all(s.in_model for s in parity["sim"].sensors)


def test_orientations_within_0_01_deg(parity):
    worst = {}
    for n in IMUS:
        ro = Rotation.from_quat(parity["ori"].sensors[n].quat, scalar_first=True)
        ri = Rotation.from_quat(parity["sim"].truth.sensors[n].quat, scalar_first=True)
        worst[n] = float(np.degrees((ro.inv() * ri).magnitude()).max())
    print("orientation max deg:", {k: f"{v:.1e}" for k, v in worst.items()})
    assert max(worst.values()) < 0.01


def test_angular_velocity_within_1e_3_rms_in_sensor_frame(parity):
    res_s, res_g = {}, {}
    for n in IMUS:
        s = parity["sim"].truth.sensors[n]
        R = Rotation.from_quat(s.quat, scalar_first=True).as_matrix()
        res_s[n] = _rms(parity["gyr"][n] - s.gyr_rad_s)
        res_g[n] = _rms(parity["gyr"][n] - np.einsum("nij,nj->ni", R, s.gyr_rad_s))
    print("omega RMS rad/s (sensor frame):", {k: f"{v:.1e}" for k, v in res_s.items()})
    # convention detected: OpenSim 4.6's gyroscope_signal is expressed in the sensor frame
    assert all(res_s[n] < 0.01 * res_g[n] for n in IMUS)
    assert max(res_s.values()) < 1e-3


def test_acceleration_within_0_05_rms_gravity_included(parity):
    with_g, without_g = {}, {}
    for n in IMUS:
        s = parity["sim"].truth.sensors[n]
        R = Rotation.from_quat(s.quat, scalar_first=True).as_matrix()
        with_g[n] = _rms(parity["acc"][n] - s.acc_m_s2)
        without_g[n] = _rms(parity["acc"][n] - (s.acc_m_s2 + np.einsum("nji,j->ni", R, G)))
    print("acc RMS m/s^2 (gravity included):", {k: f"{v:.1e}" for k, v in with_g.items()})
    # convention detected: OpenSim's accelerometer_signal includes gravity as an accelerometer measures it
    assert all(with_g[n] < 0.01 * without_g[n] for n in IMUS)
    assert max(with_g.values()) < 0.05
    for n in ("pelvis_imu", "femur_r_imu", "femur_l_imu", "torso_imu"):   # above the knees: round-off only
        assert with_g[n] < 1e-3


def test_acceleration_is_the_second_derivative_of_opensims_own_poses(parity, opensim):
    """At a few samples: OpenSim's frame positions along the spline, central-differenced, are imukin's."""
    osim = opensim
    model, sim = parity["model"], parity["sim"]
    m = osim.Model(str(MODEL))
    state = m.initSystem()
    coords = m.getCoordinateSet()
    frames = {n: osim.PhysicalFrame.safeDownCast(m.getComponent(f"/bodyset/{n[:-4]}/{n}"))
              for n in ("tibia_r_imu", "calcn_r_imu", "pelvis_imu")}
    sp = fit_motion_spline(parity["motion"].time_s, sim.q_true)
    h = 1e-4

    def positions(t):
        qq = model.complete(sp(np.array([t])))[0]
        for i, c in enumerate(model.coordinates):
            coords.get(c.name).setValue(state, float(qq[i]), False)
        m.realizePosition(state)
        return {n: f.getPositionInGround(state).to_numpy() for n, f in frames.items()}

    for k in (40, 100, 141, 147, 160):
        t = float(sim.truth.time_s[k])
        p0, pp, pm = positions(t), positions(t + h), positions(t - h)
        for n in frames:
            s = sim.truth.sensors[n]
            R = Rotation.from_quat(s.quat[k], scalar_first=True).as_matrix()
            f_fd = R.T @ ((pp[n] - 2 * p0[n] + pm[n]) / h ** 2 - G)
            assert np.abs(f_fd - s.acc_m_s2[k]).max() < 2e-3, (n, t)
