"""Whole-body 6D vs 9D scenarios with a known truth (shared by tests/calibration/test_heading_drift.py and
benchmarks/bench_calibration.py --sixd).

imukin's lower-limb model with its 7 IMUs (pelvis, thighs, shanks, feet; the pelvis IMU turned as in
tests/calibration/mispose.py), 2 s standing in the default pose then walking or sit-to-stand. Raw gyroscope,
accelerometer and magnetometer signals from :func:`imukin.simulate.simulate_imu` (``mems-industrial`` errors:
gyro bias 0.1 deg/s, noise, scale and misalignment), every sensor mis-posed by ``mispose_deg`` about a random
axis; fused with VQF per sensor, 9D (one earth frame for all) and 6D (no magnetometer: every sensor its own
heading, drifting with its gyroscope bias).
"""

from __future__ import annotations

import numpy as np

from imukin.fusion import fuse
from imukin.io.table import ImuTable, SensorData
from imukin.simulate import SimulationSettings, simulate_imu
from imukin.simulate.noise import noise_preset

SO_DEG = (-90.0, 0.0, 0.0)   # VQF's earth frame is z-up


def raw_trial(truth, motion, *, seed=0, mispose_deg=0.0, noise="mems-industrial", gyro_bias_deg_s=None):
    """A SimulatedTrial of ``motion`` on ``truth`` (mis-posed sensors, sensor errors ``noise``)."""
    nm = noise_preset(noise) if isinstance(noise, str) else noise
    if gyro_bias_deg_s is not None:
        import dataclasses
        nm = dataclasses.replace(nm, gyr=dataclasses.replace(nm.gyr, bias_sd=np.radians(gyro_bias_deg_s)))
    return simulate_imu(truth, motion, settings=SimulationSettings(noise=nm, seed=seed,
                                                                  mounting_rotation_sd_deg=mispose_deg))


def fused(sim, use_mag: bool) -> ImuTable:
    """Orientations fused per sensor with VQF, 9D (use_mag) or 6D."""
    m = sim.measured
    sensors = {}
    for name, s in m.sensors.items():
        q = fuse(s.gyr_rad_s, s.acc_m_s2, s.mag if use_mag else None, rate_hz=m.rate_hz, method="vqf").quat
        sensors[name] = SensorData(quat=q)
    return ImuTable(m.time_s, m.rate_hz, sensors, {"path": f"simulated {'9D' if use_mag else '6D'}"})


def with_raw(table: ImuTable, sim) -> ImuTable:
    """``table`` (orientations) with the gyroscope and accelerometer signals of ``sim`` added (same rows)."""
    for s in table.names:
        table.sensors[s].acc_m_s2 = sim.measured.sensors[s].acc_m_s2
        table.sensors[s].gyr_rad_s = sim.measured.sensors[s].gyr_rad_s
    return table


def pipeline(model, table, *, per_sensor: str | None, refine: bool):
    """Native calibration of ``table``: static pose + base-IMU heading (refined), per-sensor headings
    (None: not; "raw": joint-centre accelerations; "orientations": IK cost only), optionally the movement
    refinement of the mountings. Returns the calibration."""
    import dataclasses
    from imukin.calibration import CalibrationSettings, refine_heading, refine_sensor_headings
    from imukin.calibration.refine import refine_mountings
    st = CalibrationSettings(tuple(np.radians(SO_DEG)), "pelvis_imu", "x", heading="horizontal",
                             static_window_s=(0.0, 1.5))
    if per_sensor:
        ps = refine_sensor_headings(model, table, st, use_raw=(per_sensor == "raw"))
        st = dataclasses.replace(st, sensor_heading_rad=ps.sensor_heading_rad)
    cal = refine_heading(model, table, st).calibration
    if refine:
        cal = refine_mountings(model, table, cal, static_window_s=st.static_window_s).calibration
    return cal


def errors(model, truth, motion, seed, *, mag: bool, per_sensor=None, refine=False, sim=None):
    """RMSE [deg] per tests.calibration.mispose.JOINTS of the native pipeline on one simulated trial."""
    import tests.calibration.mispose as M
    sim = sim or raw_trial(truth, motion, seed=seed)
    tab = with_raw(fused(sim, mag), sim)
    cal = pipeline(model, tab, per_sensor=per_sensor, refine=refine)
    return M.rmse(M.solve(model, tab, cal), motion)
