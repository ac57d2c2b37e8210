"""The thesis's prediction networks (PyTorch, CPU) and their deployable TorchScript wrappers.

* ``lstm-msk`` (LSTM+MSK): an LSTM fed with IMU-derived joint angles from the musculoskeletal model
  (imukin's calibration + IK); one output per (horizon, joint): the angle ``h`` ahead.
* ``ann-msk`` (ANN+MSK): a feed-forward network on a window of the same joint angles.
* ``lstm-raw`` (pure LSTM): an LSTM fed with the raw IMU outputs of the two segments beside each joint
  (their orientation quaternions: 8 features for one joint, as in the thesis).

Defaults follow thesis Table 4.1 (:data:`THESIS_TABLE_4_1`): 200 hidden units, learning rate 0.005,
up to 1000 epochs (imukin adds early stopping on a validation split, see :mod:`imukin.predict.train`).

The LSTMs are sequence models: they run over a recording keeping their hidden state, one prediction
per frame (training uses chunks of a few seconds whose first ``window`` frames only warm the state
up). The MSK models predict the change from the latest IMU-derived angle (``residual``), the pure
LSTM the angle itself.

:class:`DeployLSTM` / :class:`DeployANN` carry the normalisation (fitted on training data) and map
raw inputs (degrees, quaternions) to predictions in degrees; ``torch.jit.script`` of them is what a
model directory stores, so loading needs neither this module nor the training code.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

__all__ = ["THESIS_TABLE_4_1", "MODEL_TYPES", "MODEL_LABELS", "LSTMNet", "ANNNet", "DeployLSTM", "DeployANN",
           "build_net", "deploy"]

#: Thesis Table 4.1: the networks' training settings.
THESIS_TABLE_4_1 = {"hidden_units": 200, "learning_rate": 0.005, "max_epochs": 1000}
MODEL_TYPES = ("lstm-msk", "ann-msk", "lstm-raw")
#: Names as in the thesis's tables.
MODEL_LABELS = {"lstm-msk": "LSTM+MSK", "ann-msk": "ANN+MSK", "lstm-raw": "pure LSTM (raw IMU)"}


class LSTMNet(nn.Module):
    """LSTM (``layers`` x ``hidden``) and a linear read-out: (B, T, n_in) -> (B, T, n_out), normalised units."""

    def __init__(self, n_in: int, n_out: int, hidden: int = 200, layers: int = 1):
        super().__init__()
        self.lstm = nn.LSTM(n_in, hidden, layers, batch_first=True)
        self.head = nn.Linear(hidden, n_out)

    def forward(self, x: Tensor, state: Optional[Tuple[Tensor, Tensor]] = None) -> Tensor:
        o, _ = self.lstm(x, state)
        return self.head(o)


class ANNNet(nn.Module):
    """Feed-forward network on a flattened window: (B, window, n_in) -> (B, n_out), normalised units.

    ``layers`` hidden layers of ``hidden`` units, tanh (MATLAB ``fitnet``'s transfer function)."""

    def __init__(self, n_in: int, window: int, n_out: int, hidden: int = 200, layers: int = 1):
        super().__init__()
        mods: list[nn.Module] = []
        width = n_in * window
        for _ in range(max(1, layers)):
            mods += [nn.Linear(width, hidden), nn.Tanh()]
            width = hidden
        mods.append(nn.Linear(width, n_out))
        self.body = nn.Sequential(*mods)
        self.window = window

    def forward(self, xw: Tensor) -> Tensor:
        return self.body(xw.reshape(xw.shape[0], -1))


def build_net(model_type: str, n_in: int, n_out: int, window: int, hidden: int, layers: int) -> nn.Module:
    if model_type in ("lstm-msk", "lstm-raw"):
        return LSTMNet(n_in, n_out, hidden, layers)
    if model_type == "ann-msk":
        return ANNNet(n_in, window, n_out, hidden, layers)
    raise ValueError(model_type)



def _export_common(mod, in_mean, in_std, out_mean, out_std, base_index, residual, n_h, n_j, window):
    """Normalisation buffers and shape attributes every exported predictor carries (set before scripting)."""
    mod.register_buffer("in_mean", in_mean.float())
    mod.register_buffer("in_std", in_std.float())
    mod.register_buffer("out_mean", out_mean.float())
    mod.register_buffer("out_std", out_std.float())
    mod.register_buffer("base_index", base_index.long())
    mod.residual = bool(residual)
    mod.n_h = int(n_h)
    mod.n_j = int(n_j)
    mod.window = int(window)

class DeployLSTM(nn.Module):
    """Raw inputs (B, T, F) -> predictions (B, T, H, J) [deg]; ``step`` one frame with a carried state.

    ``forward`` runs ``nn.LSTM`` over the sequence; ``step`` evaluates the same cell equations
    (PyTorch's gate order i, f, g, o) with one matrix-vector product per layer, which is several
    times faster per frame than calling ``nn.LSTM`` on a sequence of one (same numbers to ~1e-6)."""

    def __init__(self, net: LSTMNet, in_mean: Tensor, in_std: Tensor, out_mean: Tensor, out_std: Tensor,
                 base_index: Tensor, residual: bool, n_h: int, n_j: int, window: int):
        super().__init__()
        self.lstm = net.lstm
        self.head = net.head
        L = net.lstm.num_layers
        self.w_cat = torch.jit.Attribute(
            [torch.cat([getattr(net.lstm, f"weight_ih_l{k}"), getattr(net.lstm, f"weight_hh_l{k}")], 1)
             .detach().clone().contiguous() for k in range(L)], List[torch.Tensor])
        self.b_cat = torch.jit.Attribute(
            [(getattr(net.lstm, f"bias_ih_l{k}") + getattr(net.lstm, f"bias_hh_l{k}")).detach().clone()
             for k in range(L)], List[torch.Tensor])
        self.head_w = net.head.weight.detach().clone().contiguous()
        self.head_b = net.head.bias.detach().clone()
        _export_common(self, in_mean, in_std, out_mean, out_std, base_index, residual, n_h, n_j, window)
        self.hidden = int(net.lstm.hidden_size)
        self.layers = int(net.lstm.num_layers)

    def forward(self, x: Tensor) -> Tensor:
        z = (x - self.in_mean) / self.in_std
        o, _ = self.lstm(z)
        y = self.head(o) * self.out_std + self.out_mean
        if self.residual:
            y = y + x.index_select(2, self.base_index)
        return y.reshape(x.shape[0], x.shape[1], self.n_h, self.n_j)

    @torch.jit.export
    def init_state(self) -> List[Tensor]:
        return [torch.zeros(self.layers, 1, self.hidden), torch.zeros(self.layers, 1, self.hidden)]

    @torch.jit.export
    def step(self, x: Tensor, state: List[Tensor]) -> Tuple[Tensor, List[Tensor]]:
        inp = (x - self.in_mean) / self.in_std
        hs: List[Tensor] = []
        cs: List[Tensor] = []
        for k in range(self.layers):
            h = state[0][k, 0]
            c = state[1][k, 0]
            g = torch.mv(self.w_cat[k], torch.cat([inp, h])) + self.b_cat[k]
            gi, gf, gg, go = g.chunk(4)
            c = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
            h = torch.sigmoid(go) * torch.tanh(c)
            hs.append(h)
            cs.append(c)
            inp = h
        y = (torch.mv(self.head_w, inp) + self.head_b) * self.out_std + self.out_mean
        if self.residual:
            y = y + x.index_select(0, self.base_index)
        return y.reshape(self.n_h, self.n_j), [torch.stack(hs).unsqueeze(1), torch.stack(cs).unsqueeze(1)]


class DeployANN(nn.Module):
    """Raw inputs (B, T, F) -> (B, T, H, J) [deg], NaN for the first window - 1 frames; ``step`` keeps
    the last ``window`` frames as its state."""

    def __init__(self, net: ANNNet, in_mean: Tensor, in_std: Tensor, out_mean: Tensor, out_std: Tensor,
                 base_index: Tensor, residual: bool, n_h: int, n_j: int, window: int):
        super().__init__()
        self.body = net.body
        _export_common(self, in_mean, in_std, out_mean, out_std, base_index, residual, n_h, n_j, window)
        self.n_in = int(in_mean.shape[0])

    def forward(self, x: Tensor) -> Tensor:
        b, t = x.shape[0], x.shape[1]
        w = self.window
        out = torch.full((b, t, self.n_h * self.n_j), float("nan"), dtype=x.dtype)
        if t >= w:
            z = (x - self.in_mean) / self.in_std
            win = z.unfold(1, w, 1).transpose(2, 3).reshape(b, t - w + 1, w * self.n_in)
            y = self.body(win) * self.out_std + self.out_mean
            if self.residual:
                y = y + x[:, w - 1:, :].index_select(2, self.base_index)
            out[:, w - 1:, :] = y
        return out.reshape(b, t, self.n_h, self.n_j)

    @torch.jit.export
    def init_state(self) -> List[Tensor]:
        return [torch.zeros(self.window, self.n_in), torch.zeros(1)]

    @torch.jit.export
    def step(self, x: Tensor, state: List[Tensor]) -> Tuple[Tensor, List[Tensor]]:
        z = (x - self.in_mean) / self.in_std
        buf = torch.cat([state[0][1:], z.reshape(1, -1)], 0)
        count = state[1] + 1.0
        if float(count[0]) < float(self.window):
            return torch.full((self.n_h, self.n_j), float("nan")), [buf, count]
        y = self.body(buf.reshape(1, -1)).reshape(-1) * self.out_std + self.out_mean
        if self.residual:
            y = y + x.index_select(0, self.base_index)
        return y.reshape(self.n_h, self.n_j), [buf, count]


def deploy(model_type: str, net: nn.Module, in_norm, out_norm, base_index, residual: bool, n_h: int, n_j: int,
           window: int) -> torch.jit.ScriptModule:
    """The scripted deployable module of a trained ``net`` (normalisers: objects with .mean/.std arrays)."""
    args = (torch.as_tensor(in_norm.mean, dtype=torch.float32), torch.as_tensor(in_norm.std, dtype=torch.float32),
            torch.as_tensor(out_norm.mean, dtype=torch.float32), torch.as_tensor(out_norm.std, dtype=torch.float32),
            torch.as_tensor(base_index, dtype=torch.long), residual, n_h, n_j, window)
    cls = DeployANN if model_type == "ann-msk" else DeployLSTM
    mod = cls(net, *args)
    mod.eval()
    import warnings
    with warnings.catch_warnings():   # torch >= 2.10 marks TorchScript deprecated; it still is the portable format
        warnings.filterwarnings("ignore", message=r".*torch\.jit.*deprecated", category=DeprecationWarning)
        return torch.jit.script(mod)
