"""imukin.simulate.noise: error statistics match their parameters (Allan-variance conventions),
presets, determinism for a seed, timing errors, mounting error and soft-tissue artefact."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.errors import InputError
from imukin.simulate import GaitParams, static_pose, walking
from imukin.simulate.imu import SimulationSettings, simulate_imu
from imukin.simulate.noise import (PRESETS, NoiseModel, SoftTissueArtefact, TriadErrorModel, apply_triad,
                                   jittered_stamps, mounting_error, noise_preset, packets_kept, rng_for)

RATE = 100.0


def allan_deviation(x: np.ndarray, rate_hz: float, m: int) -> float:
    """Overlapping Allan deviation of a rate signal x (N,) at tau = m / rate_hz."""
    theta = np.concatenate([[0.0], np.cumsum(x)]) / rate_hz
    tau = m / rate_hz
    d = theta[2 * m:] - 2 * theta[m:-m] + theta[:-2 * m]
    return float(np.sqrt(np.mean(d ** 2) / (2 * tau ** 2)))


def test_white_noise_sd_and_allan_deviation():
    N = 1.2e-4  # rad/s/sqrt(Hz)
    model = TriadErrorModel(noise_density=N)
    y, c, drift = apply_triad(np.zeros((200_000, 3)), RATE, model, rng_for(1, "g", "gyr"))
    assert np.std(y, axis=0) == pytest.approx([N * np.sqrt(RATE)] * 3, rel=0.02)
    for m in (10, 100, 1000):  # white noise: ADEV(tau) = N / sqrt(tau)
        assert allan_deviation(y[:, 0], RATE, m) == pytest.approx(N / np.sqrt(m / RATE), rel=0.08)
    assert np.all(drift == 0) and np.all(c.bias == 0) and np.allclose(c.matrix, np.eye(3))


def test_bias_random_walk_growth_and_allan_slope():
    K = 2e-4  # U/sqrt(s)
    model = TriadErrorModel(bias_random_walk=K)
    n, T = 1001, 10.0
    ends = []
    for k in range(300):
        y, _, drift = apply_triad(np.zeros((n, 3)), RATE, model, rng_for(k, "s", "gyr"))
        assert np.array_equal(y, drift) and np.all(drift[0] == 0)
        ends.append(drift[-1])
    ends = np.array(ends)
    assert np.var(ends) == pytest.approx(K ** 2 * T, rel=0.12)          # SD after t seconds: K sqrt(t)
    y, _, _ = apply_triad(np.zeros((400_000, 1)).repeat(3, 1), RATE, model, rng_for(3, "s", "gyr"))
    tau = 200.0                                                           # rate random walk: K sqrt(tau / 3)
    assert allan_deviation(y[:, 0], RATE, int(tau * RATE)) == pytest.approx(K * np.sqrt(tau / 3), rel=0.35)


def test_gauss_markov_bias_instability():
    sd, tc = 3e-4, 5.0
    y, _, _ = apply_triad(np.zeros((300_000, 3)), RATE, TriadErrorModel(bias_instability=sd, bias_correlation_s=tc),
                          rng_for(2, "a", "acc"))
    assert np.std(y) == pytest.approx(sd, rel=0.1)
    lag = int(tc * RATE)
    r = np.mean([np.corrcoef(y[:-lag, i], y[lag:, i])[0, 1] for i in range(3)])
    assert r == pytest.approx(np.exp(-1), abs=0.08)


def test_constant_errors_have_their_sd():
    model = TriadErrorModel(bias_sd=0.05, scale_factor_sd=0.01, misalignment_deg=0.5)
    biases, scales, mis = [], [], []
    for k in range(400):
        _, c, _ = apply_triad(np.zeros((2, 3)), RATE, model, rng_for(k, "m", "mag"))
        biases.append(c.bias)
        scales.append(c.scale)
        mis.append(c.misalignment[~np.eye(3, dtype=bool)])
        assert np.all(np.diag(c.misalignment) == 0)
    assert np.std(biases) == pytest.approx(0.05, rel=0.08)
    assert np.std(scales) == pytest.approx(0.01, rel=0.08)
    assert np.std(mis) == pytest.approx(np.radians(0.5), rel=0.08)
    # C = (I + diag(s)) (I + M) applied to the signal
    x = np.tile([1.0, 2.0, 3.0], (4, 1))
    y, c, _ = apply_triad(x, RATE, model, rng_for(9, "m", "mag"))
    assert np.allclose(y, x @ c.matrix.T + c.bias)


def test_presets_and_units():
    assert set(PRESETS) == {"none", "mems-consumer", "mems-industrial"}
    ind, con = noise_preset("mems-industrial"), noise_preset("MEMS-Consumer")
    assert ind.gyr.noise_density == pytest.approx(np.radians(0.007))        # 0.007 deg/s/sqrt(Hz) in rad/s
    assert ind.acc.noise_density == pytest.approx(60e-6 * 9.80665)           # 60 ug/sqrt(Hz) in m/s^2
    for a, b in ((con.gyr, ind.gyr), (con.acc, ind.acc), (con.mag, ind.mag)):
        assert a.noise_density > b.noise_density and a.bias_sd > b.bias_sd
    assert noise_preset("none").gyr.is_zero and noise_preset("none").orientation_noise_deg == 0
    ind.gyr.noise_density = 1.0                                              # a copy: the preset is unchanged
    assert PRESETS["mems-industrial"].gyr.noise_density == pytest.approx(np.radians(0.007))
    with pytest.raises(InputError, match="known presets: none, mems-consumer, mems-industrial"):
        noise_preset("tactical")
    with pytest.raises(InputError):
        TriadErrorModel(noise_density=-1.0)


def test_simulated_static_trial_matches_preset(builtin_model):
    """A still subject: measured - truth is the preset's bias plus white noise of the stated density."""
    mot = static_pose(60.0, RATE)
    st = SimulationSettings(noise="mems-industrial", seed=11)
    tr = simulate_imu(builtin_model, mot, ["pelvis", "tibia_r"], st)
    p = PRESETS["mems-industrial"]
    for name in tr.names:
        for ch, model in (("gyr_rad_s", p.gyr), ("acc_m_s2", p.acc), ("mag", p.mag)):
            e = getattr(tr.measured.sensors[name], ch) - getattr(tr.truth.sensors[name], ch)
            hf = np.diff(e, axis=0) / np.sqrt(2)          # differencing removes bias and slow drift
            assert np.std(hf, axis=0) == pytest.approx([model.noise_density * np.sqrt(RATE)] * 3, rel=0.1)
            c = tr.errors[name][ch[:3]]
            x = getattr(tr.truth.sensors[name], ch)
            slow = e.mean(0) - (x.mean(0) @ c.matrix.T - x.mean(0))   # the constant part of the error
            assert np.allclose(slow, c.bias, atol=6 * model.bias_instability + 5 * model.bias_random_walk * 8
                               + 4 * model.noise_density * np.sqrt(RATE) / np.sqrt(len(e)) + 1e-12)


def test_deterministic_for_a_seed(builtin_model):
    mot = walking(2.0, RATE, GaitParams(seed=3))
    st = dict(noise="mems-consumer", jitter_s=0.001, drop_probability=0.05, mounting_rotation_sd_deg=2.0,
              soft_tissue=SoftTissueArtefact(2.0, 0.005), measured_orientation=True)
    a = simulate_imu(builtin_model, mot, ["pelvis", "femur_r"], SimulationSettings(seed=4, **st))
    b = simulate_imu(builtin_model, mot, ["pelvis", "femur_r"], SimulationSettings(seed=4, **st))
    c = simulate_imu(builtin_model, mot, ["pelvis", "femur_r"], SimulationSettings(seed=5, **st))
    d = simulate_imu(builtin_model, mot, ["femur_r", "tibia_l", "pelvis"], SimulationSettings(seed=4, **st))
    assert np.array_equal(a.measured.time_s, b.measured.time_s) and np.array_equal(a.kept, b.kept)
    for name in a.names:
        for ch in ("quat", "acc_m_s2", "gyr_rad_s", "mag"):
            x, y = getattr(a.measured.sensors[name], ch), getattr(b.measured.sensors[name], ch)
            assert np.array_equal(x, y)
            assert not np.allclose(x[:5], getattr(c.measured.sensors[name], ch)[:5])
            # another sensor set: this sensor's errors are its own (keyed by seed and name)
            assert np.array_equal(x, getattr(d.measured.sensors[name], ch))


def test_timing_helpers():
    rng = rng_for(0, "", "timing")
    t = np.arange(20_000) / RATE
    s = jittered_stamps(t, 0.001, RATE, rng)
    assert np.std(s - t) == pytest.approx(0.001, rel=0.05) and np.all(np.diff(s) > 0)
    assert np.abs(s - t).max() <= 0.45 / RATE
    for p, burst in ((0.05, 1.0), (0.1, 4.0)):
        keep = packets_kept(50_000, p, burst, rng_for(1, "", "timing"))
        assert keep[0] and keep[-1]
        assert 1 - keep.mean() == pytest.approx(p, rel=0.1)
        lost = np.diff(np.concatenate([[0], (~keep).astype(int), [0]]))
        lengths = np.flatnonzero(lost == -1) - np.flatnonzero(lost == 1)
        assert lengths.mean() == pytest.approx(burst, rel=0.1)
    assert packets_kept(100, 0.0, 1.0, rng).all()
    with pytest.raises(InputError):
        packets_kept(10, 1.0, 1.0, rng)
    with pytest.raises(InputError, match="seed"):
        rng_for(-1, "x", "gyr")


def test_mounting_error_sd():
    n = np.array([Rotation.from_matrix(mounting_error(rng_for(k, "s", "mounting"), 2.0, 0.01)[0]).as_rotvec()
                  for k in range(500)])
    assert np.std(n) == pytest.approx(np.radians(2.0), rel=0.08)
    dp = np.array([mounting_error(rng_for(k, "s", "mounting"), 2.0, 0.01)[1] for k in range(500)])
    assert np.std(dp) == pytest.approx(0.01, rel=0.08)
    R, dp0 = mounting_error(rng_for(0, "s", "mounting"))
    assert np.allclose(R, np.eye(3)) and np.all(dp0 == 0)


def test_soft_tissue_artefact_is_band_limited_with_exact_derivatives():
    sta = SoftTissueArtefact(rotation_deg=2.0, translation_m=0.01, max_frequency_hz=3.0, n_components=40)
    t = np.arange(0, 200.0, 0.01)
    ang, ang_d, ang_dd, d, d_d, d_dd = sta.sample(t, rng_for(0, "s", "soft_tissue"))
    assert np.sqrt(np.mean(ang ** 2, axis=0)) == pytest.approx([np.radians(2.0)] * 3, rel=0.2)
    assert np.sqrt(np.mean(d ** 2, axis=0)) == pytest.approx([0.01] * 3, rel=0.2)
    spec = np.abs(np.fft.rfft(ang * np.hanning(len(t))[:, None], axis=0)) ** 2
    f = np.fft.rfftfreq(len(t), 0.01)
    assert spec[f > 3.2].sum() < 1e-6 * spec.sum()
    h = 1e-5
    a1 = sta.sample(t[:100] + h, rng_for(0, "s", "soft_tissue"))
    a0 = sta.sample(t[:100] - h, rng_for(0, "s", "soft_tissue"))
    assert np.allclose((a1[0] - a0[0]) / (2 * h), ang_d[:100], atol=1e-7)
    assert np.allclose((a1[1] - a0[1]) / (2 * h), ang_dd[:100], atol=1e-6)
    assert np.allclose((a1[3] - a0[3]) / (2 * h), d_d[:100], atol=1e-8)
    assert np.allclose((a1[4] - a0[4]) / (2 * h), d_dd[:100], atol=1e-7)
    assert SoftTissueArtefact().is_zero
    with pytest.raises(InputError):
        SoftTissueArtefact(min_frequency_hz=5.0, max_frequency_hz=3.0)


def test_custom_noise_model_in_settings(builtin_model):
    mot = static_pose(2.0, RATE)
    nm = NoiseModel("gyro-only", gyr=TriadErrorModel(bias_sd=0.01), orientation_noise_deg=0.5)
    tr = simulate_imu(builtin_model, mot, ["pelvis"], SimulationSettings(noise=nm, measured_orientation=True, seed=1))
    e = tr.measured.sensors["pelvis_imu"].gyr_rad_s - tr.truth.sensors["pelvis_imu"].gyr_rad_s
    assert np.allclose(e, tr.errors["pelvis_imu"]["gyr"].bias)
    assert np.array_equal(tr.measured.sensors["pelvis_imu"].acc_m_s2, tr.truth.sensors["pelvis_imu"].acc_m_s2)
    rel = (Rotation.from_quat(tr.truth.sensors["pelvis_imu"].quat, scalar_first=True).inv()
           * Rotation.from_quat(tr.measured.sensors["pelvis_imu"].quat, scalar_first=True)).as_rotvec()
    assert np.degrees(np.std(rel)) == pytest.approx(0.5, rel=0.15)
