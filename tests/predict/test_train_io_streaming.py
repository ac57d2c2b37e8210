"""Training, save / load in a fresh process, streaming = batch, and determinism."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import require  # noqa: E402

torch = require("torch")

from imukin.predict.io import load_predictor  # noqa: E402
from imukin.predict.streaming import StreamingPredictor  # noqa: E402
from imukin.predict.train import TrainConfig, train  # noqa: E402

from .conftest import synth_trial  # noqa: E402


def _cfg(model, **kw):
    base = dict(model=model, joints=("knee_angle_r", "hip_flexion_r"), horizons_ms=(20.0, 100.0), window_ms=200.0,
                hidden=8, max_epochs=6, patience=3, chunk_s=2.0)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("model", ["lstm-msk", "ann-msk", "lstm-raw"])
def test_train_metadata_and_streaming_equals_batch(trials, model):
    r = train(trials[:2], _cfg(model))
    p = r.predictor
    m = p.metadata
    for key in ("joints", "rate_hz", "horizons_ms", "horizons_samples", "window_samples", "normalisation",
                "imukin_version", "baselines", "model_type"):
        assert key in m
    assert m["horizons_samples"] == [1, 5] and m["window_samples"] == 10 and m["rate_hz"] == 50.0
    assert 1 <= r.epochs <= 6 and np.isfinite(r.best_val_rmse_deg)
    test = trials[2]
    batch = p.predict(test)
    assert batch.shape == (test.n_frames, 2, 2)
    sp = StreamingPredictor(p)
    feats = p.features(test) if model != "lstm-raw" else test.orientations(m["sensors"])
    stream = np.stack([sp.step(f) for f in feats])
    w = p.window
    assert sp.ready
    np.testing.assert_allclose(stream[w - 1:], batch[w - 1:], atol=1e-4)
    if model == "ann-msk":
        assert np.isnan(stream[: w - 1]).all()


def test_raw_streaming_follows_quaternion_sign(trials):
    """A quaternion given with the opposite sign (same rotation) gives the same prediction."""
    p = train(trials[:1], _cfg("lstm-raw", max_epochs=2)).predictor
    q = trials[2].orientations(p.metadata["sensors"])
    a, b = StreamingPredictor(p), StreamingPredictor(p)
    flip = np.where(np.arange(q.shape[0]) % 7 == 3, -1.0, 1.0)[:, None, None]
    ya = np.stack([a.step(x) for x in q])
    yb = np.stack([b.step(x) for x in q * flip])
    np.testing.assert_array_equal(ya, yb)


def test_saved_model_identical_in_a_fresh_process(tmp_path, trials):
    r = train(trials[:2], _cfg("lstm-msk"))
    d = r.predictor.save(tmp_path / "model")
    x = r.predictor.features(trials[2])
    np.save(tmp_path / "x.npy", x)
    expected = r.predictor.predict_features(x)
    code = f"""
import sys, json, numpy as np, torch
torch.set_num_threads(1)
from imukin.predict.io import load_predictor
p = load_predictor({str(d)!r})
y = p.predict_features(np.load({str(tmp_path / 'x.npy')!r}))
np.save({str(tmp_path / 'y.npy')!r}, y)
from imukin.predict.streaming import StreamingPredictor
s = StreamingPredictor({str(d)!r})
ys = np.stack([s.step(f) for f in np.load({str(tmp_path / 'x.npy')!r})])
np.save({str(tmp_path / 'ys.npy')!r}, ys)
print(json.dumps(sorted(m for m in sys.modules if m.startswith('imukin.predict'))))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    mods = json.loads(out.stdout.strip().splitlines()[-1])
    assert "imukin.predict.train" not in mods and "imukin.predict.models" not in mods
    got = np.load(tmp_path / "y.npy")
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_allclose(np.load(tmp_path / "ys.npy"), expected, atol=1e-4)
    meta = json.loads((d / "metadata.json").read_text())
    assert meta["format"] == "imukin-predictor" and meta["joints"] == ["knee_angle_r", "hip_flexion_r"]
    # the TorchScript file alone is enough (metadata embedded)
    (d / "metadata.json").unlink()
    assert load_predictor(d / "model.pt").joints == ["knee_angle_r", "hip_flexion_r"]


def test_same_seed_same_numbers(trials):
    a = train(trials[:2], _cfg("lstm-msk", seed=3))
    b = train(trials[:2], _cfg("lstm-msk", seed=3))
    c = train(trials[:2], _cfg("lstm-msk", seed=4))
    ya, yb, yc = (r.predictor.predict(trials[2]) for r in (a, b, c))
    np.testing.assert_array_equal(ya, yb)
    assert [h["val_rmse_deg"] for h in a.history] == [h["val_rmse_deg"] for h in b.history]
    assert not np.array_equal(ya, yc)


def test_normalisation_from_training_frames_only():
    tr = synth_trial(n=200)
    r = train([tr], _cfg("lstm-msk", val_fraction=0.25, max_epochs=1))
    n_train = 200 - 50
    x = tr.angles(["knee_angle_r", "hip_flexion_r"])[:n_train]
    np.testing.assert_allclose(r.predictor.metadata["normalisation"]["input"]["mean"], x.mean(axis=0))
    assert r.predictor.metadata["training"]["train_frames"] == n_train


def test_network_beats_hold_on_learnable_signal(trials):
    """Sanity: on a periodic signal a small LSTM learns more than holding the last value."""
    r = train(trials[:2], _cfg("ann-msk", max_epochs=80, patience=15, hidden=16))
    s = r.predictor.evaluate([trials[2]])
    assert s["ann-msk"]["100"]["knee_angle_r"]["rmse"] < s["hold"]["100"]["knee_angle_r"]["rmse"]


def test_streaming_bad_frames_and_input_rate(trials):
    from imukin.errors import InputError
    p = train(trials[:1], _cfg("lstm-msk", max_epochs=1)).predictor
    sp = StreamingPredictor(p)
    with pytest.raises(InputError, match="missing values"):
        sp.step([np.nan, 1.0])
    with pytest.raises(InputError, match="takes 2 angles"):
        sp.step([1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="no angle for joint 'hip_flexion_r'"):
        sp.step_angles({"knee_angle_r": 3.0})
    # 100 Hz input to a 50 Hz model: every other call updates, the others repeat the last prediction
    x = p.features(trials[2])
    fast = np.repeat(x, 2, axis=0)
    a, b = StreamingPredictor(p), StreamingPredictor(p, input_rate_hz=100.0)
    ya = np.stack([a.step(f) for f in x])
    yb = np.stack([b.step(f) for f in fast])
    np.testing.assert_array_equal(yb[::2], ya)
    np.testing.assert_array_equal(yb[1::2], ya)
    with pytest.raises(InputError, match="whole multiple"):
        StreamingPredictor(p, input_rate_hz=75.0)


@pytest.mark.parametrize("model", ["lstm-msk", "lstm-raw", "ann-msk"])
def test_numpy_step_equals_the_torchscript_step(trials, model):
    """An LSTM steps in numpy by default; its predictions are the TorchScript step's (float32 rounding)."""
    from imukin.errors import InputError
    p = train(trials[:1], _cfg(model, max_epochs=1)).predictor
    a, b = StreamingPredictor(p), StreamingPredictor(p, backend="torch")
    assert (a.backend, b.backend) == ("torch" if model == "ann-msk" else "numpy", "torch")
    x = p.features(trials[2]) if model != "lstm-raw" else trials[2].orientations(p.metadata["sensors"])
    ya = np.stack([a.step(f) for f in x])
    yb = np.stack([b.step(f) for f in x])
    np.testing.assert_allclose(ya, yb, atol=1e-4, rtol=0, equal_nan=True)
    a.reset()
    np.testing.assert_array_equal(np.stack([a.step(f) for f in x]), ya)   # reset restarts the state
    with pytest.raises(InputError, match="backend 'cuda'"):
        StreamingPredictor(p, backend="cuda")
