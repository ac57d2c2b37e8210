"""Gait cycles from the joint angles: heel strikes, and curves normalised to 0-100 % of the cycle.

Heel strike from the angles (no foot IMU signal needed): the hip reaches its largest flexion in terminal
swing and the knee then extends fully just before initial contact (Perry & Burnfield, *Gait Analysis*,
2010), so each heel strike is taken as the first knee-extension minimum after a hip-flexion peak, within
a quarter of a cycle. Without a knee angle the hip peak itself is used (which comes ~10 % of a cycle early).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["GaitCycles", "heel_strikes", "gait_cycles", "normalise_cycles"]

#: cycles shorter or longer than this [s] are not walking strides
STRIDE_RANGE_S = (0.6, 2.5)


@dataclass
class GaitCycles:
    """Heel strikes per side ('r', 'l') [s] and the strides kept (start, end) [s]; ``notes`` say why not."""

    strikes_s: dict[str, np.ndarray] = field(default_factory=dict)
    cycles_s: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    method: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def side_of(self, coordinate: str) -> str | None:
        """The side whose cycles a coordinate is normalised to (``_r``/``_l`` suffix, else the right)."""
        for s in ("r", "l"):
            if coordinate.endswith("_" + s) and self.cycles_s.get(s):
                return s
        for s in ("r", "l"):
            if self.cycles_s.get(s):
                return s
        return None


def heel_strikes(time_s: np.ndarray, hip_flexion_rad: np.ndarray, knee_angle_rad: np.ndarray | None = None,
                 *, prominence_rad: float = np.radians(15.0)) -> np.ndarray:
    """Heel-strike times [s] (K,) of one side, from its hip flexion (N,) and knee angle (N,) [rad]."""
    from scipy.signal import find_peaks   # scipy imported when used (start-up time)
    t = np.asarray(time_s, float)
    hip = np.asarray(hip_flexion_rad, float)
    ok = np.isfinite(hip)
    if t.size < 3 or ok.sum() < 3:
        return np.empty(0)
    hip = np.interp(t, t[ok], hip[ok])
    rate = 1.0 / float(np.median(np.diff(t)))
    peaks, _ = find_peaks(hip, prominence=prominence_rad, distance=max(1, int(STRIDE_RANGE_S[0] * rate)))
    if knee_angle_rad is None or peaks.size < 2:
        return t[peaks]
    knee = np.asarray(knee_angle_rad, float)
    kok = np.isfinite(knee)
    if kok.sum() < 3:
        return t[peaks]
    knee = np.interp(t, t[kok], knee[kok])
    stride = float(np.median(np.diff(peaks)))
    out = []
    for p in peaks:
        w = knee[p:min(knee.size, p + int(round(0.25 * stride)) + 1)]
        if w.size < 3:
            continue
        mins = np.flatnonzero((w[1:-1] <= w[:-2]) & (w[1:-1] < w[2:])) + 1
        out.append(t[p + (mins[0] if mins.size else int(np.argmin(w)))])
    return np.asarray(out)


def gait_cycles(time_s: np.ndarray, columns: dict[str, np.ndarray]) -> GaitCycles:
    """Heel strikes and strides of both sides from ``columns`` {coordinate: (N,) rad}; a side without
    ``hip_flexion_<side>`` or without at least two regular strides gets a note instead of cycles."""
    g = GaitCycles()
    for s in ("r", "l"):
        hip = columns.get(f"hip_flexion_{s}")
        if hip is None:
            g.notes.append(f"no hip_flexion_{s} column: no {s} gait cycles")
            continue
        knee = columns.get(f"knee_angle_{s}")
        hs = heel_strikes(time_s, hip, knee)
        g.strikes_s[s] = hs
        g.method[s] = "knee extension after peak hip flexion" if knee is not None else "peak hip flexion"
        d = np.diff(hs)
        keep = (d >= STRIDE_RANGE_S[0]) & (d <= STRIDE_RANGE_S[1])
        if keep.any():
            med = float(np.median(d[keep]))
            keep &= np.abs(d - med) <= 0.2 * med   # a pause, a turn or the first step is not a stride
        cyc = [(float(hs[i]), float(hs[i + 1])) for i in np.flatnonzero(keep)]
        if len(cyc) >= 2:
            g.cycles_s[s] = cyc
        else:
            g.notes.append(f"{s}: {len(cyc)} regular stride(s) from {hs.size} heel strike(s); "
                           "at least 2 are needed for mean ± SD")
    return g


def normalise_cycles(time_s: np.ndarray, x: np.ndarray, cycles: list[tuple[float, float]],
                     n: int = 101) -> np.ndarray:
    """``x`` (N,) resampled on each stride to ``n`` points, 0-100 % of the cycle: (len(cycles), n)."""
    t = np.asarray(time_s, float)
    out = np.empty((len(cycles), n))
    for k, (a, b) in enumerate(cycles):
        out[k] = np.interp(np.linspace(a, b, n), t, x)
    return out
