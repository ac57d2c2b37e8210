"""Delsys Trigno CSV reader on files written in the documented layout (inertial and orientation modes)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.errors import InputError
from imukin.io.delsys import read_delsys


def _write(path, sensors, n=300, rate=148.148, quat=False, mag_rate=None, emg=True):
    rng = np.random.default_rng(0)
    t = np.arange(n) / rate
    head = ["Application:,Trigno Discover (1.5.2)", "Date/Time:,10/12/2022 10:32:01 AM",
            f"Collection Length (seconds):,{n / rate:.3f}", ""]
    names, labels, columns = [], [], []
    truth = {}
    for s in sensors:
        first = True
        acc = rng.normal(0, 0.1, (n, 3)) + [0, 0, 1.0]     # g
        gyr = rng.normal(0, 20, (n, 3))                   # deg/s
        q = Rotation.random(n, random_state=1).as_quat(scalar_first=True)
        truth[s] = dict(acc=acc * 9.80665, gyr=np.radians(gyr), q=q)
        chans = []
        if emg:
            chans.append((f"{s}: EMG 1 (mV)", t, rng.normal(size=n)))
        if quat:
            for k, ax in enumerate("WXYZ"):
                chans.append((f"{s}: Orientation {ax}", t, q[:, k]))
        else:
            for k, ax in enumerate("XYZ"):
                chans.append((f"{s}: ACC {ax} (G)", t, acc[:, k]))
            for k, ax in enumerate("XYZ"):
                chans.append((f"{s}: GYRO {ax} (deg/s)", t, gyr[:, k]))
            if mag_rate:
                tm = np.arange(int(n * mag_rate / rate)) / mag_rate
                mag = np.column_stack([np.sin(tm), np.cos(tm), tm * 0 + 0.3]) * 50
                truth[s]["mag_t"], truth[s]["mag"] = tm, mag
                for k, ax in enumerate("XYZ"):
                    chans.append((f"{s}: MAG {ax} (uT)", tm, mag[:, k]))
        for lab, tt, v in chans:
            names += [f"{s} (81736)" if first else "", ""]
            first = False
            labels += ["X [s]", lab]
            columns += [tt, v]
    m = max(len(c) for c in columns)
    rows = [",".join(names), ",".join(labels)]
    for i in range(m):
        rows.append(",".join(f"{c[i]:.9g}" if i < len(c) else "" for c in columns))
    path.write_text("\n".join(head + rows) + "\n")
    return truth


def test_inertial_mode_units_and_channels(tmp_path):
    p = tmp_path / "trigno.csv"
    truth = _write(p, ["L_Thigh", "L_Shank"], mag_rate=74.074)
    with pytest.warns(UserWarning, match="interpolated"):
        tab = read_delsys(p)
    assert set(tab.names) == {"L_Thigh", "L_Shank"}
    assert tab.rate_hz == pytest.approx(148.148, rel=1e-4)
    s = tab.sensors["L_Thigh"]
    np.testing.assert_allclose(s.acc_m_s2, truth["L_Thigh"]["acc"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(s.gyr_rad_s, truth["L_Thigh"]["gyr"], rtol=1e-6, atol=1e-7)
    # magnetometer at half rate interpolated onto the inertial time base
    ok = np.isfinite(s.mag[:, 0])
    ref = np.interp(tab.time_s[ok], truth["L_Thigh"]["mag_t"], truth["L_Thigh"]["mag"][:, 0])
    np.testing.assert_allclose(s.mag[ok, 0], ref, atol=1e-5)
    assert any("EMG" in n for n in tab.source["notes"])


def test_orientation_mode(tmp_path):
    p = tmp_path / "quat.csv"
    truth = _write(p, ["Foot"], quat=True, emg=False)
    tab = read_delsys(p)
    np.testing.assert_allclose(tab.sensors["Foot"].quat, truth["Foot"]["q"], atol=1e-8)


def test_bad_files(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("time,acc\n0,1\n")
    with pytest.raises(InputError, match="X\\[s\\]") as e:
        read_delsys(p)
    assert str(p) in str(e.value)
    _write(p, ["A"], emg=False)
    text = p.read_text().replace("(deg/s)", "(rpm)")
    p.write_text(text)
    with pytest.raises(InputError, match="unit 'rpm'"):
        read_delsys(p)
    _write(p, ["A"], emg=False)
    lines = p.read_text().splitlines()
    lines[8] = lines[8].replace(lines[8].split(",")[1], "abc", 1)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="'abc' is not a number") as e:
        read_delsys(p)
    assert ":9:" in str(e.value)
