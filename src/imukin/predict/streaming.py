"""Real-time prediction, one frame at a time.

``sp = StreamingPredictor("MODEL_DIR")`` (or a :class:`~imukin.predict.io.Predictor`);
``y = sp.step(frame)`` takes one frame of inputs at the model's rate and returns the (H, J) predicted
angles [deg] (horizons x joints, as ``sp.horizons_ms`` x ``sp.joints``). The LSTM's hidden state (the
ANN's window) is kept between steps, so feeding a recording frame by frame gives the same numbers as
the batch :meth:`Predictor.predict` over it (up to float32 rounding). Before ``window`` frames an ANN
returns NaN and an LSTM an estimate from a partly warmed-up state (``sp.ready`` tells).

Inputs: for ``lstm-msk``/``ann-msk`` the IMU-derived angles [deg] of ``sp.input_joints`` (an array,
or a dict by name via :meth:`step_angles`); for ``lstm-raw`` the (S, 4) orientation quaternions of
``sp.sensors`` (made sign-continuous here as in training). With ``input_rate_hz`` a whole multiple of
the model's rate, only every k-th call updates the model; the others return the last prediction.

``backend``: an LSTM's step runs by default in numpy (``"auto"``: the module's own weights, the same cell
equations as its TorchScript ``step``, one float32 matrix-vector product per layer), which costs a few tens of
microseconds where a call into TorchScript costs several hundred, most of it the call itself (``imukin live``
runs it on every frame). It is checked against the module's ``step`` on 32 frames when made, and the
TorchScript module is used instead if they differ by more than 1e-4 deg (or for an ANN, or ``"torch"``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imukin.errors import InputError
from imukin.predict.io import load_predictor

__all__ = ["StreamingPredictor"]


class _NumpyLSTM:
    """``DeployLSTM.step`` in numpy float32: state (h, c) each (layers, hidden); gate order i, f, g, o."""

    def __init__(self, module):
        def a(t):
            return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)
        self.w = [a(w) for w in module.w_cat]
        self.b = [a(b) for b in module.b_cat]
        self.head_w, self.head_b = a(module.head_w), a(module.head_b)
        self.in_mean, self.in_std = a(module.in_mean), a(module.in_std)
        self.out_mean, self.out_std = a(module.out_mean), a(module.out_std)
        self.base_index = module.base_index.detach().cpu().numpy().astype(np.int64)
        self.residual = bool(module.residual)
        self.shape = (int(module.n_h), int(module.n_j))
        self.layers, self.hidden = int(module.layers), int(module.hidden)

    def init_state(self):
        return (np.zeros((self.layers, self.hidden), np.float32), np.zeros((self.layers, self.hidden), np.float32))

    def step(self, x: np.ndarray, state):
        x = x.astype(np.float32)
        inp = (x - self.in_mean) / self.in_std
        H = self.hidden
        h_all, c_all = np.empty_like(state[0]), np.empty_like(state[1])
        for k in range(self.layers):
            g = self.w[k] @ np.concatenate([inp, state[0][k]]) + self.b[k]
            s = 1.0 / (1.0 + np.exp(-g))   # sigmoid of every gate; the g gate's is not used
            c = s[H:2 * H] * state[1][k] + s[:H] * np.tanh(g[2 * H:3 * H])
            h = s[3 * H:] * np.tanh(c)
            h_all[k], c_all[k] = h, c
            inp = h
        y = (self.head_w @ inp + self.head_b) * self.out_std + self.out_mean
        if self.residual:
            y = y + x[self.base_index]
        return y.reshape(self.shape), (h_all, c_all)


def _numpy_matches(np_step, module, n_in, torch, frames: int = 32) -> bool:
    """Whether the numpy step gives the TorchScript step's predictions on a few frames of plausible inputs."""
    rng = np.random.default_rng(0)
    mean = module.in_mean.detach().cpu().numpy().astype(np.float64)
    std = module.in_std.detach().cpu().numpy().astype(np.float64)
    st_t, st_n = module.init_state(), np_step.init_state()
    for _ in range(frames):
        x = mean + std * rng.standard_normal(n_in)
        with torch.inference_mode():
            yt, st_t = module.step(torch.from_numpy(x.astype(np.float32)), st_t)
        yn, st_n = np_step.step(x, st_n)
        if not np.allclose(yn, yt.numpy(), atol=1e-4, rtol=0):
            return False
    return True


class StreamingPredictor:
    def __init__(self, predictor, *, input_rate_hz: float | None = None, threads: int | None = 1,
                 backend: str = "auto"):
        import torch
        if isinstance(predictor, (str, Path)):
            predictor = load_predictor(predictor)
        if threads is not None:
            torch.set_num_threads(int(threads))
        self.predictor = predictor
        self.module = predictor.module
        self._torch = torch
        meta = predictor.metadata
        self.joints = list(meta["joints"])
        self.horizons_ms = [float(h) for h in meta["horizons_ms"]]
        self.window = int(meta["window_samples"])
        self.model_type = meta["model_type"]
        self.input_joints = list(meta.get("input_joints") or [])
        self.sensors = list(meta.get("sensors") or [])
        self.n_features = len(meta["input_features"])
        if backend not in ("auto", "torch"):
            raise InputError(f"backend {backend!r} is not one of 'auto', 'torch'")
        self._np = None
        if backend == "auto" and hasattr(self.module, "w_cat"):   # a DeployLSTM
            cand = _NumpyLSTM(self.module)
            if _numpy_matches(cand, self.module, self.n_features, torch):
                self._np = cand
        self.backend = "numpy" if self._np is not None else "torch"
        self.every = 1
        if input_rate_hz is not None:
            k = float(input_rate_hz) / predictor.rate_hz
            if k < 1 - 1e-9 or abs(k - round(k)) > 1e-6:
                raise InputError(f"input rate {input_rate_hz:g} Hz is not a whole multiple of the model's "
                                 f"{predictor.rate_hz:g} Hz")
            self.every = int(round(k))
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new recording)."""
        self.state = self._np.init_state() if self._np is not None else self.module.init_state()
        self.frames = 0
        self._calls = 0
        self._last_q = None
        self.last = np.full((len(self.horizons_ms), len(self.joints)), np.nan)

    @property
    def ready(self) -> bool:
        """Whether a full window of frames has been seen."""
        return self.frames >= self.window

    def _frame(self, frame) -> np.ndarray:
        x = np.asarray(frame, dtype=np.float64)
        if self.model_type == "lstm-raw":
            q = x.reshape(-1, 4) if x.size == 4 * len(self.sensors) else None
            if q is None:
                raise InputError(f"step() takes ({len(self.sensors)}, 4) quaternions of {', '.join(self.sensors)}, "
                                 f"got shape {x.shape}")
            q = q.copy()
            if self._last_q is None:
                q[q[:, 0] < 0] *= -1.0
            else:
                q[np.sum(q * self._last_q, axis=1) < 0] *= -1.0
            self._last_q = q
            x = q.reshape(-1)
        elif x.shape != (self.n_features,):
            raise InputError(f"step() takes {self.n_features} angles [deg] ({', '.join(self.input_joints)}), "
                             f"got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InputError("input frame has missing values (NaN)",
                             hint="fill the gap before streaming it, or reset() and restart after the gap")
        return x

    def step(self, frame) -> np.ndarray:
        """Predictions (H, J) [deg] after this frame."""
        self._calls += 1
        if (self._calls - 1) % self.every:
            return self.last
        x = self._frame(frame)
        if self._np is not None:
            y, self.state = self._np.step(x, self.state)
            self.frames += 1
            self.last = y.astype(float)
            return self.last
        torch = self._torch
        with torch.inference_mode():
            y, self.state = self.module.step(torch.from_numpy(x.astype(np.float32)), self.state)
        self.frames += 1
        self.last = y.numpy().astype(float)
        return self.last

    def step_angles(self, angles: dict) -> np.ndarray:
        """:meth:`step` with the input angles by joint name."""
        try:
            return self.step([angles[j] for j in self.input_joints])
        except KeyError as exc:
            raise InputError(f"frame has no angle for joint {exc.args[0]!r} (needs: {', '.join(self.input_joints)})") \
                from None
