import numpy as np
import pytest

from imukin.errors import InputError
from imukin.io.table import ImuTable, SensorData
from imukin.signal import resample_quaternions, resample_table, resample_vectors


def _sig(t):
    return np.column_stack([np.sin(2 * np.pi * 1.5 * t), 0.5 * np.cos(2 * np.pi * 0.4 * t), 2.0 + 0 * t])


@pytest.mark.parametrize("method", ["linear", "cubic", "polyphase"])
def test_2000_to_100_hz(method):
    t = np.arange(4000) / 2000.0
    x = _sig(t) + 0.2 * np.sin(2 * np.pi * 300 * t)[:, None]  # far above the new Nyquist: must go
    r = resample_vectors(t, x, 100.0, method)
    assert r.rate_hz == 100.0
    np.testing.assert_allclose(np.diff(r.time_s), 0.01, atol=1e-12)
    assert r.time_s[0] == 0.0 and r.time_s[-1] <= t[-1]
    mid = slice(20, -20)
    np.testing.assert_allclose(r.values[mid], _sig(r.time_s)[mid], atol=2e-3)


@pytest.mark.parametrize("method", ["linear", "cubic"])
def test_100_to_10_hz(method):
    t = np.arange(1000) / 100.0
    x = _sig(t)[:, :2] * 0.1 + np.column_stack([np.sin(2 * np.pi * 0.3 * t)] * 2)
    x_alias = x + 0.3 * np.cos(2 * np.pi * 30 * t)[:, None]
    r = resample_vectors(t, x_alias, 10.0, method)
    ref = np.column_stack([np.sin(2 * np.pi * 0.3 * r.time_s)] * 2) + 0.1 * _sig(r.time_s)[:, :2]
    # 1.5 Hz is attenuated by the 4 Hz anti-aliasing filter by |H|^2 = 1/(1+(tan/tan)^8)
    mid = slice(10, -10)
    np.testing.assert_allclose(r.values[mid], ref[mid], atol=2e-3)
    # without anti-aliasing, the 30 Hz component aliases onto 0 Hz
    raw = resample_vectors(t, x_alias, 10.0, method, antialias=False)
    assert np.max(np.abs(raw.values[mid] - ref[mid])) > 0.1


def test_upsampling_linear_exact_for_lines():
    t = np.arange(50) / 10.0
    x = 3 * t - 1
    r = resample_vectors(t, x, 100.0)
    np.testing.assert_allclose(r.values, 3 * r.time_s - 1, atol=1e-12)
    assert r.values.shape == r.time_s.shape


@pytest.mark.parametrize("t0", [0.0, 0.123, 1234.567])
def test_nan_never_bridged(t0):
    t = t0 + np.arange(200) / 100.0  # an offset start: grid and sample times differ by rounding only
    x = np.column_stack([t, -t])
    x[50:53] = np.nan
    r = resample_vectors(t, x, 50.0, antialias=False)
    bad = np.isnan(r.values).any(axis=1)
    # the new samples at 0.50 s and 0.52 s need rows 50..52; 0.48 and 0.54 are original finite samples
    np.testing.assert_allclose(r.time_s[bad] - t0, [0.5, 0.52], atol=1e-9)
    q = np.tile([1.0, 0, 0, 0], (200, 1))
    q[50:53] = np.nan
    rq = resample_quaternions(t, q, r.time_s)
    np.testing.assert_array_equal(np.isnan(rq[:, 0]), bad)
    rc = resample_vectors(t, x, 30.0, "cubic", antialias=False)
    gap = (rc.time_s > t[49]) & (rc.time_s < t[53])
    assert np.isnan(rc.values[gap]).all() and np.isfinite(rc.values[~gap]).all()
    with pytest.raises(InputError, match="polyphase"):
        resample_vectors(t, x, 50.0, "polyphase")


def test_polyphase_needs_rational_ratio_and_errors():
    t = np.arange(100) / 100.0
    with pytest.raises(InputError, match="ratio"):
        resample_vectors(t, t, 100 * np.sqrt(2), "polyphase")
    with pytest.raises(InputError, match="method"):
        resample_vectors(t, t, 10.0, "nearest")
    with pytest.raises(InputError, match="strictly increasing"):
        resample_vectors(t[::-1], t, 10.0)


def _constant_rate(t, w=1.7, axis=(0.3, -0.5, 0.8)):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    return np.column_stack([np.cos(w * t / 2), np.sin(w * t / 2)[:, None] * axis])


def test_quaternion_slerp_constant_rate_is_exact():
    t = np.arange(200) / 20.0  # 1.7 rad/s: more than pi over the record, so q crosses w < 0
    q = _constant_rate(t)
    rng = np.random.default_rng(3)
    q_in = q * np.where(rng.random(len(t)) < 0.5, -1, 1)[:, None]  # random signs
    tn = np.sort(rng.uniform(t[0], t[-1], 500))
    out = resample_quaternions(t, q_in, tn)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", out[1:], out[:-1]) > 0)
    ref = _constant_rate(tn)
    err = 2 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", out, ref)), 0, 1))
    assert err.max() < 1e-7  # arccos near 1 loses half the digits; compare components too
    sign = np.sign(np.einsum("ij,ij->i", out, ref))[:, None]
    np.testing.assert_allclose(out * sign, ref, atol=1e-9)


def test_quaternion_nan_neighbours_and_outside():
    t = np.arange(10) / 10.0
    q = _constant_rate(t)
    q[4] = np.nan
    tn = np.array([0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55])
    out = resample_quaternions(t, q, tn)
    np.testing.assert_array_equal(np.isnan(out[:, 0]), [False, False, True, True, True, False, False])
    with pytest.warns(UserWarning, match="outside"):
        out = resample_quaternions(t, q, np.array([-0.1, 0.0, 0.95]))
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all() and np.isnan(out[2]).all()


def test_resample_table():
    rate = 200.0
    t = np.arange(400) / rate
    sd = SensorData(quat=_constant_rate(t), acc_m_s2=_sig(t), gyr_rad_s=np.tile([0.0, 0.0, 1.7], (400, 1)))
    table = ImuTable(t, rate, {"pelvis": sd, "femur": SensorData(quat=_constant_rate(t, 0.5))})
    out = resample_table(table, 50.0)
    assert out.rate_hz == 50.0 and out.n_frames == 100
    np.testing.assert_allclose(out.time_s, np.arange(100) / 50.0, atol=1e-12)
    p = out.sensors["pelvis"]
    np.testing.assert_allclose(np.linalg.norm(p.quat, axis=1), 1.0, atol=1e-12)
    ref = _constant_rate(out.time_s)
    s = np.sign(np.einsum("ij,ij->i", p.quat, ref))[:, None]
    np.testing.assert_allclose((p.quat * s)[5:-5], ref[5:-5], atol=1e-6)
    np.testing.assert_allclose(p.acc_m_s2[5:-5], _sig(out.time_s)[5:-5], atol=1e-3)
    assert out.sensors["femur"].acc_m_s2 is None
    assert out.source["resampled_from_hz"] == rate
