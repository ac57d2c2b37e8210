import numpy as np
import pytest

from imukin.errors import InputError
from imukin.io.storage import read_mot, write_mot
from imukin.simulate import GaitParams, static_pose, trial, walking
from imukin.simulate.builtin import COORDINATES, default_pelvis_height
from imukin.simulate.gait import joint_curve

RATE = 100.0


@pytest.fixture(scope="module")
def walk():
    return walking(30.0, RATE, GaitParams(seed=1))


def test_columns_units_and_ranges(walk):
    assert walk.labels == [c[0] for c in COORDINATES]
    assert walk.in_degrees and walk.values.shape == (3000, len(COORDINATES))
    assert np.allclose(np.diff(walk.time_s), 1 / RATE)
    for name, _, mt, (lo, hi), clamped in COORDINATES:
        v = walk.column(name)
        if mt == "rotational":
            v = np.radians(v)
        assert np.all(np.isfinite(v))
        if clamped:
            assert v.min() >= lo - 1e-12 and v.max() <= hi + 1e-12, name


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_realistic_sagittal_ranges(seed):
    m = walking(6.0, RATE, GaitParams(seed=seed))
    for side in "rl":
        knee, hip, ankle = (m.column(f"{j}_{side}") for j in ("knee_angle", "hip_flexion", "ankle_angle"))
        assert 0.0 <= knee.min() < 10 and 50 < knee.max() <= 75
        assert 22 < hip.max() < 42 and -20 < hip.min() < -2
        assert 4 < ankle.max() < 18 and -25 < ankle.min() < -8
        for j in ("hip_adduction", "hip_rotation"):
            assert np.abs(m.column(f"{j}_{side}")).max() < 10
    for j in ("pelvis_tilt", "pelvis_list", "pelvis_rotation"):
        assert np.abs(m.column(j)).max() < 10


def test_mean_curves_shape():
    ph = np.linspace(0, 1, 201)
    knee = joint_curve("knee_angle", ph)
    first = ph < 0.3
    assert 13 < knee[first].max() < 20 and 0.08 < ph[first][np.argmax(knee[first])] < 0.2  # loading response
    assert 58 < knee.max() < 68 and 0.65 < ph[np.argmax(knee)] < 0.8                       # swing peak
    hip = joint_curve("hip_flexion", ph)
    assert hip.max() == pytest.approx(32, abs=2.5) and hip.min() == pytest.approx(-10, abs=2)
    ankle = joint_curve("ankle_angle", ph)
    assert ankle.max() == pytest.approx(10, abs=2) and ankle.min() == pytest.approx(-15, abs=2)


def test_periodic_at_stride_frequency(walk):
    p = GaitParams(seed=1)
    f = np.fft.rfftfreq(walk.values.shape[0], 1 / RATE)
    for name in ("knee_angle_r", "hip_flexion_l", "ankle_angle_r", "hip_adduction_l", "pelvis_list"):
        x = walk.column(name) - walk.column(name).mean()
        spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
        peak = f[np.argmax(spec)] / p.stride_hz          # the strongest line is a stride harmonic
        assert abs(peak - round(peak)) < 0.05 and round(peak) >= 1, name
        if name in ("knee_angle_r", "hip_flexion_l", "pelvis_list"):
            assert round(peak) == 1, name
        near = np.zeros(f.size, bool)                    # nearly all power at the harmonics
        for k in range(1, 8):
            near |= np.abs(f - k * p.stride_hz) < 0.08
        assert (spec[near] ** 2).sum() > 0.95 * (spec ** 2).sum(), name
    # autocorrelation peaks one stride later
    x = walk.column("knee_angle_r") - walk.column("knee_angle_r").mean()
    T = int(round(RATE / p.stride_hz))
    lags = np.arange(T // 2, 3 * T // 2)
    ac = np.array([x[:-lag] @ x[lag:] / (x.size - lag) for lag in lags])
    assert abs(lags[np.argmax(ac)] - T) <= 3
    assert ac.max() > 0.9 * (x @ x / x.size)


def test_left_right_half_cycle(walk):
    T = RATE / GaitParams(seed=1).stride_hz
    for j in ("knee_angle", "hip_flexion", "ankle_angle"):
        r = walk.column(f"{j}_r") - walk.column(f"{j}_r").mean()
        left = walk.column(f"{j}_l") - walk.column(f"{j}_l").mean()
        lags = np.arange(0, int(T))
        cc = np.array([r[: r.size - lag] @ left[lag:] for lag in lags])  # left lags right by ...
        assert abs(lags[np.argmax(cc)] - T / 2) <= 0.04 * T, j


def test_speed_and_cadence():
    for speed, cadence in ((1.0, 100.0), (1.6, 120.0)):
        p = GaitParams(speed_m_s=speed, cadence_steps_min=cadence, seed=5)
        m = walking(20.0, RATE, p)
        tx = m.column("pelvis_tx")
        assert (tx[-1] - tx[0]) / (m.time_s[-1] - m.time_s[0]) == pytest.approx(speed, rel=0.03)
        assert np.all(np.diff(tx) > 0)


def test_deterministic_for_seed():
    a = walking(5.0, RATE, GaitParams(seed=11))
    b = walking(5.0, RATE, GaitParams(seed=11))
    c = walking(5.0, RATE, GaitParams(seed=12))
    assert np.array_equal(a.values, b.values)
    assert np.abs(a.values - c.values).max() > 1.0
    d = walking(5.0, RATE, GaitParams(seed=11, amplitude_scale=0.5))
    assert np.ptp(d.column("knee_angle_r")) < 0.6 * np.ptp(a.column("knee_angle_r"))


def test_static_pose():
    s = static_pose(1.5, RATE, height_m=1.6)
    assert s.values.shape == (150, len(COORDINATES))
    ty = s.labels.index("pelvis_ty")
    assert np.all(s.values[:, ty] == default_pelvis_height(1.6))
    assert not np.any(np.delete(s.values, ty, axis=1))


def test_trial_static_then_smooth_walk(tmp_path):
    t = trial(2.0, 8.0, RATE, GaitParams(seed=2))
    ns = 200
    assert t.values.shape == (1000, len(COORDINATES)) and np.allclose(np.diff(t.time_s), 1 / RATE)
    assert np.array_equal(t.values[:ns], static_pose(2.0, RATE).values)
    rot = [i for i, c in enumerate(COORDINATES) if c[2] == "rotational"]
    d = np.abs(np.diff(t.values, axis=0))
    assert d[:, rot].max() < 5.0            # < 500 deg/s: no jumps
    assert d[:, t.labels.index("pelvis_tx")].max() < 0.03
    dd = np.abs(np.diff(t.values[:, rot], 2, axis=0))
    assert dd[ns - 5: ns + 20].max() < 0.5  # smooth onset
    assert np.ptp(t.column("knee_angle_r")[-300:]) > 40
    back = read_mot(write_mot(t, tmp_path / "trial.mot"))
    assert back.in_degrees and back.labels == t.labels and np.allclose(back.values, t.values)


def test_bad_params():
    with pytest.raises(InputError):
        GaitParams(speed_m_s=-1.0)
    with pytest.raises(InputError):
        walking(1.0, 0.0)
