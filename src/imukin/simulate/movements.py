"""More movements for the built-in lower-limb model: sit-to-stand-to-sit and a 20 s static pose.

``sit_to_stand`` goes seated -> trunk lean (seat-off posture) -> standing -> trunk lean -> seated, each
transition a minimum-jerk (quintic, rest-to-rest) change of every coordinate at once, with holds in
between. Both legs move alike; frontal and transverse coordinates stay 0.

Seated posture (defaults): knee 90 deg flexion, ankle 12 deg dorsiflexion, hip 90 deg flexion; the feet
stay flat on the floor, which fixes the pelvis tilt at knee - ankle - hip (here -12 deg, a forward pelvis
tilt), and the lumbar extension keeps the trunk upright (+12 deg). At seat-off the thigh is still on the
seat (its angle to the vertical, tilt + hip = knee - ankle, unchanged) while the pelvis and trunk lean
forward (hip ``lean_hip_deg``, trunk ``lean_trunk_deg`` from the vertical).

Pelvis translation. The feet do not move: the ankle joint centres stay where they are when standing, and
pelvis_tx / pelvis_ty follow from the leg geometry of the built-in model
(:func:`imukin.simulate.builtin.anthropometry`) in the sagittal plane; since every keyframe has the feet
flat and all coordinates share one time scaling, the feet stay flat throughout. With the defaults and
1.75 m stature the hip joint centres sit 0.58 m above the floor when seated (a seat about 0.5 m high).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from imukin.errors import InputError
from imukin.io.table import MotionTable
from imukin.simulate.builtin import anthropometry
from imukin.simulate.gait import _n_samples, _static_rad, _table, static_pose

__all__ = ["SitToStandParams", "sit_to_stand", "static_pose_20s", "minimum_jerk"]


def minimum_jerk(x: np.ndarray) -> np.ndarray:
    """The rest-to-rest minimum-jerk profile 10x^3 - 15x^4 + 6x^5 on [0, 1] (0 before, 1 after)."""
    x = np.clip(np.asarray(x, float), 0.0, 1.0)
    return x * x * x * (x * (6 * x - 15) + 10)


@dataclass
class SitToStandParams:
    """Angles [deg] and durations [s] of :func:`sit_to_stand`.

    seated_knee_deg, seated_ankle_deg (dorsiflexion), seated_hip_deg: the seated posture; lean_hip_deg:
    hip flexion at seat-off; lean_trunk_deg: trunk inclination forward of vertical at seat-off;
    seated_s, stand_s: holds; lean_s: seated upright <-> seat-off; rise_s: seat-off <-> standing.
    """

    seated_knee_deg: float = 90.0
    seated_ankle_deg: float = 12.0
    seated_hip_deg: float = 90.0
    lean_hip_deg: float = 105.0
    lean_trunk_deg: float = 35.0
    seated_s: float = 2.0
    lean_s: float = 1.0
    rise_s: float = 1.5
    stand_s: float = 2.0

    def __post_init__(self):
        checks = [("seated_knee_deg", 45, 120), ("seated_ankle_deg", -20, 30), ("seated_hip_deg", 45, 120),
                  ("lean_hip_deg", 45, 120), ("lean_trunk_deg", -10, 70), ("seated_s", 0, 60),
                  ("lean_s", 0.1, 10), ("rise_s", 0.1, 10), ("stand_s", 0, 60)]
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (np.isfinite(v) and lo <= v <= hi):
                raise InputError(f"SitToStandParams.{name} = {v!r} is outside {lo:g}..{hi:g}")


def _keyframes(p: SitToStandParams) -> dict[str, dict[str, float]]:
    """Sagittal coordinates [deg] of the three postures (feet flat: tilt + hip - knee + ankle = 0)."""
    thigh = p.seated_knee_deg - p.seated_ankle_deg          # thigh angle from vertical, on the seat
    seated_tilt = thigh - p.seated_hip_deg
    lean_tilt = thigh - p.lean_hip_deg
    seated = dict(pelvis_tilt=seated_tilt, hip=p.seated_hip_deg, knee=p.seated_knee_deg, ankle=p.seated_ankle_deg,
                  lumbar=-seated_tilt)
    lean = dict(pelvis_tilt=lean_tilt, hip=p.lean_hip_deg, knee=p.seated_knee_deg, ankle=p.seated_ankle_deg,
                lumbar=-lean_tilt - p.lean_trunk_deg)
    stand = dict(pelvis_tilt=0.0, hip=0.0, knee=0.0, ankle=0.0, lumbar=0.0)
    return {"seated": seated, "lean": lean, "stand": stand}


def _pelvis_xy(a, tilt, hip, knee):
    """pelvis_tx, pelvis_ty [m] that keep the ankle joint centre where it is when standing (angles rad)."""
    h = a.hip_center
    th_t = tilt + hip
    th_s = th_t - knee

    def rot(th, v):
        return np.stack([np.cos(th) * v[0] - np.sin(th) * v[1], np.sin(th) * v[0] + np.cos(th) * v[1]])

    ankle0 = np.array([h[0], a.pelvis_height + h[1] - a.thigh - a.shank])
    rel = rot(tilt, h[:2]) + rot(th_t, np.array([0.0, -a.thigh])) + rot(th_s, np.array([0.0, -a.shank]))
    return ankle0[0] - rel[0], ankle0[1] - rel[1]


def sit_to_stand(rate_hz: float = 100.0, params: SitToStandParams | None = None, *, height_m: float = 1.75,
                 repetitions: int = 1) -> MotionTable:
    """Sit-to-stand-to-sit for the built-in model of stature ``height_m`` (see the module docstring).

    One repetition: seated hold, lean, rise, standing hold, lower to seat-off, sit back, and a final seated
    hold; ``repetitions`` repeat it. Columns: every coordinate of the built-in model, rotations in degrees.
    The header names the section times.
    """
    p = params or SitToStandParams()
    if int(repetitions) != repetitions or repetitions < 1:
        raise InputError(f"repetitions {repetitions!r} must be a positive whole number")
    a = anthropometry(height_m)
    k = _keyframes(p)
    one = [("seated", p.seated_s), ("lean", p.lean_s), ("stand", p.rise_s), ("stand", p.stand_s),
           ("lean", p.rise_s), ("seated", p.lean_s)]
    plan = [("seated", 0.0)] + one * int(repetitions) + [("seated", p.seated_s)]
    times = np.cumsum([d for _, d in plan])
    n = _n_samples(float(times[-1]), rate_hz, "sit-to-stand") + 1
    t = np.arange(n) / rate_hz
    names = ("pelvis_tilt", "hip", "knee", "ankle", "lumbar")
    val = {c: np.full(n, float(k["seated"][c])) for c in names}
    for i in range(1, len(plan)):
        t0, t1 = times[i - 1], times[i]
        if t1 <= t0:
            continue
        s = minimum_jerk((t - t0) / (t1 - t0))
        src, dst = k[plan[i - 1][0]], k[plan[i][0]]
        sel = t >= t0
        for c in names:
            val[c][sel] = src[c] + s[sel] * (dst[c] - src[c])
    rad = {c: np.radians(v) for c, v in val.items()}
    q = _static_rad(n, height_m)
    q["pelvis_tilt"] = rad["pelvis_tilt"]
    q["lumbar_extension"] = rad["lumbar"]
    for side in ("r", "l"):
        q[f"hip_flexion_{side}"] = rad["hip"]
        q[f"knee_angle_{side}"] = rad["knee"]
        q[f"ankle_angle_{side}"] = rad["ankle"]
    q["pelvis_tx"], q["pelvis_ty"] = _pelvis_xy(a, rad["pelvis_tilt"], rad["hip"], rad["knee"])
    sections = ";".join(f"{name}@{tt:g}" for (name, _), tt in zip(plan, times))
    return _table(t, q, "sit_to_stand", {"generator": "imukin.simulate.movements.sit_to_stand",
                                         "keyframes": sections, "repetitions": str(repetitions),
                                         **{kk: str(v) for kk, v in asdict(p).items()}})


def static_pose_20s(rate_hz: float = 100.0, *, height_m: float = 1.75, duration_s: float = 20.0) -> MotionTable:
    """The static calibration pose (the built-in model's default pose, standing) held for 20 s."""
    m = static_pose(duration_s, rate_hz, height_m=height_m)
    m.name = "static_20s"
    m.header["generator"] = "imukin.simulate.movements.static_pose_20s"
    return m
