import numpy as np
import pytest
from scipy import signal as sps

from imukin.errors import InputError
from imukin.signal import frequency_response, lowpass, min_samples, smooth_quaternions

RATE = 100.0


@pytest.mark.parametrize("order", [2, 3, 4])
@pytest.mark.parametrize("cutoff", [2.0, 6.0, 20.0])
def test_response_is_scipy_design_squared(order, cutoff):
    f = np.linspace(0, RATE / 2 * 0.999, 400)
    got = frequency_response(RATE, cutoff, order, f)
    _, h = sps.sosfreqz(sps.butter(order, cutoff, output="sos", fs=RATE), worN=f, fs=RATE)
    np.testing.assert_allclose(got, np.abs(h) ** 2, rtol=0, atol=1e-9)
    # bilinear-transform Butterworth in closed form: 1 / (1 + (tan(pi f/fs) / tan(pi fc/fs))^(2n)), squared
    ratio = np.tan(np.pi * f / RATE) / np.tan(np.pi * cutoff / RATE)
    np.testing.assert_allclose(got, (1.0 / (1.0 + ratio ** (2 * order))), rtol=0, atol=1e-9)
    assert got[0] == pytest.approx(1.0, abs=1e-12)
    assert frequency_response(RATE, cutoff, order, cutoff) == pytest.approx(0.5, abs=1e-9)


@pytest.mark.parametrize("order", [2, 4])
def test_lowpass_applies_that_response(order):
    # impulse response of the zero-phase filter -> its DFT magnitude equals |H|^2
    n = 4096
    x = np.zeros(n)
    x[n // 2] = 1.0
    y = lowpass(x, RATE, 8.0, order)
    mag = np.abs(np.fft.rfft(y))
    f = np.fft.rfftfreq(n, 1 / RATE)
    np.testing.assert_allclose(mag, frequency_response(RATE, 8.0, order, f), atol=1e-9)
    assert np.abs(np.fft.rfft(y)).max() <= 1 + 1e-9


def test_lowpass_keeps_low_kills_high():
    t = np.arange(2000) / RATE
    low = np.sin(2 * np.pi * 1.0 * t)
    x = np.column_stack([low + 0.5 * np.sin(2 * np.pi * 30 * t), 2 * low])
    y = lowpass(x, RATE, 6.0, 4)
    mid = slice(200, -200)
    np.testing.assert_allclose(y[mid, 0], low[mid], atol=2e-4)
    np.testing.assert_allclose(y[mid, 1], 2 * low[mid], atol=4e-4)
    assert y.shape == x.shape


def test_order_and_cutoff_errors():
    x = np.zeros(100)
    for bad in (1, 5, 2.5, True):
        with pytest.raises(InputError, match="order"):
            lowpass(x, RATE, 5.0, bad)
    with pytest.raises(InputError, match=r"cutoff_hz=60 .*Nyquist frequency 50 Hz.*rate_hz=100"):
        lowpass(x, RATE, 60.0)
    with pytest.raises(InputError, match="cutoff_hz"):
        lowpass(x, RATE, -1.0)
    with pytest.raises(InputError, match="rate_hz"):
        lowpass(x, 0, 5.0)


def test_short_signal_names_minimum():
    need = min_samples(4)
    lowpass(np.zeros(need), RATE, 5.0)
    with pytest.raises(InputError, match=f"at least {need}"):
        lowpass(np.zeros(need - 1), RATE, 5.0)


def test_nan_gaps_restored():
    t = np.arange(1000) / RATE
    x = np.column_stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.5 * t)])
    x[300:320, 0] = np.nan
    x[:5, 1] = np.nan
    x[-7:, 1] = np.nan
    y = lowpass(x, RATE, 5.0, 4)
    np.testing.assert_array_equal(np.isnan(y), np.isnan(x))
    ref = lowpass(np.column_stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.5 * t)]), RATE, 5.0)
    # away from the gap and the edges (the bridge and the trimmed padding act only locally)
    far = np.zeros(len(t), bool)
    far[60:240] = far[380:-60] = True
    np.testing.assert_allclose(y[far], ref[far], atol=1e-4)
    assert np.isnan(lowpass(np.full(50, np.nan), RATE, 5.0)).all()


def _rotation_series(n, rng):
    t = np.arange(n) / RATE
    angle = 0.8 * np.sin(2 * np.pi * 0.7 * t) + 0.3 * t
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    q = np.column_stack([np.cos(angle / 2), np.sin(angle / 2)[:, None] * axis])
    return q


def test_smooth_quaternions_unit_and_continuous():
    rng = np.random.default_rng(1)
    q = _rotation_series(800, rng)
    noisy = q + rng.normal(0, 0.01, q.shape)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    flips = rng.random(len(q)) < 0.3
    noisy[flips] *= -1
    noisy[400:410] = np.nan
    s = smooth_quaternions(noisy, RATE, 4.0)
    ok = np.all(np.isfinite(s), axis=1)
    np.testing.assert_array_equal(~ok, np.isnan(noisy).any(axis=1))
    np.testing.assert_allclose(np.linalg.norm(s[ok], axis=1), 1.0, atol=1e-12)
    so = s[ok]
    assert np.all(np.einsum("ij,ij->i", so[1:], so[:-1]) > 0)
    # close to the clean rotation (sign-independent)
    err = 2 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", s[ok], q[ok])), 0, 1))
    assert np.median(err) < 0.01


def test_smooth_constant_rate_rotation_is_exact():
    t = np.arange(500) / RATE
    ang = 2.0 * t
    q = np.column_stack([np.cos(ang / 2), np.zeros_like(t), np.sin(ang / 2), np.zeros_like(t)])
    s = smooth_quaternions(q, RATE, 5.0)
    mid = slice(100, -100)
    np.testing.assert_allclose(s[mid], q[mid], atol=1e-6)


def test_smooth_quaternions_shape_error():
    with pytest.raises(InputError, match=r"\(N, 4\)"):
        smooth_quaternions(np.zeros((50, 3)), RATE, 5.0)
