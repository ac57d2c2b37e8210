"""Baselines on analytic signals and metrics on known cases."""

import numpy as np
import pytest

from imukin.predict.baselines import Baselines, ar_predict, constant_velocity, fit_ar, fit_cv_span, hold, slope
from imukin.predict.metrics import best_lag_ms, r2, rmse, score_sequences


def test_hold_exact_on_constant():
    x = np.full(50, 12.5)
    p = hold(x, 7)
    assert np.array_equal(p[:-7], x[7:])


@pytest.mark.parametrize("span", [2, 3, 6])
def test_constant_velocity_exact_on_ramp(span):
    x = 3.0 + 0.7 * np.arange(60)
    h = 5
    p = constant_velocity(x, h, span)
    np.testing.assert_allclose(p[span - 1:-h], x[span - 1 + h:], atol=1e-9)
    assert np.all(np.isnan(p[: span - 1]))
    np.testing.assert_allclose(slope(x, span)[span - 1:], 0.7)


def test_cv_span_chooses_a_long_span_on_a_noisy_ramp():
    rng = np.random.default_rng(0)
    x = 0.5 * np.arange(400) + rng.standard_normal(400)
    y = np.full(400, np.nan)
    y[:-4] = 0.5 * np.arange(4, 400)
    assert fit_cv_span([x], [y], 4, 10) >= 6


def test_ar_fits_a_sinusoid():
    t = np.arange(600) / 100.0
    x = 10 * np.sin(2 * np.pi * 1.3 * t + 0.4) + 3
    h = 8
    y = np.full_like(x, np.nan)
    y[:-h] = x[h:]
    coef = fit_ar([x[:400]], [y[:400]], 4)
    p = ar_predict(x, coef)
    err = p[400:-h] - x[400 + h:]
    assert np.max(np.abs(err)) < 1e-3          # amplitude 10: 1e-4 relative (the ridge is 1e-6)


def test_baselines_fit_predict_roundtrip():
    t = np.arange(300) / 50.0
    x = np.column_stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * 0.5 * t)]) * 20
    ys = np.full((300, 2, 2), np.nan)
    for k, h in enumerate([1, 3]):
        ys[:-h, k] = x[h:]
    b = Baselines.fit([x], [ys], ["a", "b"], [1, 3], 6)
    b2 = Baselines.from_dict(b.to_dict())
    p, p2 = b.predict(x), b2.predict(x)
    for k in p:
        assert p[k].shape == (300, 2, 2)
        np.testing.assert_array_equal(p[k], p2[k])
        assert np.all(np.isnan(p[k][:5])) and np.all(np.isfinite(p[k][5:-3]))
    assert rmse(p["ar"][5:-3, 1], ys[5:-3, 1]) < 1e-3


def test_rmse_r2_known():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert rmse(y + 2, y) == pytest.approx(2.0)
    assert r2(y, y) == pytest.approx(1.0)
    assert r2(np.full(4, y.mean()), y) == pytest.approx(0.0)
    assert rmse([np.nan, 1.0], [5.0, 2.0]) == pytest.approx(1.0)


@pytest.mark.parametrize("delay_ms", [0.0, 40.0, 100.0, -60.0, 33.0])
def test_lag_of_a_shifted_sine(delay_ms):
    rate = 100.0
    t = np.arange(2000) / rate
    truth = np.sin(2 * np.pi * 0.8 * t)
    pred = np.sin(2 * np.pi * 0.8 * (t - delay_ms / 1000.0))     # late by delay
    assert best_lag_ms(pred, truth, rate) == pytest.approx(delay_ms, abs=1.5)


def test_hold_has_the_horizon_as_lag():
    rate, h = 50.0, 5
    t = np.arange(1000) / rate
    x = np.sin(2 * np.pi * 0.7 * t) + 0.3 * np.sin(2 * np.pi * 1.9 * t)
    preds = {"hold": hold(x, h)[:, None, None]}
    res = score_sequences([(preds, x[:, None], np.ones(1000, bool))], [h], ["x"], rate)
    assert res["hold"]["100"]["x"]["lag_ms"] == pytest.approx(100.0, abs=3.0)
    assert res["hold"]["100"]["x"]["n"] == 1000 - h
