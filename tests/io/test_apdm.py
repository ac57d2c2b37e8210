"""APDM CSV exports: the OpenSim test file and corrupted variants."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from imukin.errors import InputError
from imukin.io import read_apdm

REPO = Path(__file__).resolve().parents[2]
from tests.conftest import SHARED, need  # noqa: E402

APDM = SHARED / "apdm" / "imuData01.csv"


def write_apdm(path: Path, n: int = 20, *, rate_line: str | None = "Sample Rate:,128,Hz",
               gyr_unit: str = "rad/s", acc_unit: str = "m/s^2", cell=None) -> Path:
    """Two sensors 'A', 'B' at rest: acc (0,0,9.81), gyr 0.1 rad/s about x, mag (20,0,-40) uT, quat identity-ish."""
    chans = [("Acceleration", "X"), ("Acceleration", "Y"), ("Acceleration", "Z"),
             ("Angular Velocity", "X"), ("Angular Velocity", "Y"), ("Angular Velocity", "Z"),
             ("Magnetic Field", "X"), ("Magnetic Field", "Y"), ("Magnetic Field", "Z"),
             ("Orientation", "Scalar"), ("Orientation", "X"), ("Orientation", "Y"), ("Orientation", "Z"),
             ("Temperature", "Scalar")]
    units = {"Acceleration": acc_unit, "Angular Velocity": gyr_unit, "Magnetic Field": "uT", "Orientation": "",
             "Temperature": "deg C"}
    header = ["Time"] + [f"{s}/{q}/{a}" for s in "AB" for q, a in chans]
    unit_row = ["s"] + [units[q] for s in "AB" for q, a in chans]
    gyr = 0.1 if gyr_unit == "rad/s" else np.degrees(0.1)
    az = 9.81 if acc_unit == "m/s^2" else 1.0
    q = [np.cos(0.1), np.sin(0.1), 0.0, 0.0]
    vals = [0.0, 0.0, az, gyr, 0.0, 0.0, 20.0, 0.0, -40.0, *q, 25.0]
    lines = ["Test Name:,Synthetic,,"]
    if rate_line:
        lines.append(rate_line)
    lines += [",".join(header), ",".join(unit_row)]
    for i in range(n):
        row = [repr(10.0 + i / 128)] + [repr(float(v)) for v in vals] * 2
        if cell is not None and i == cell[0]:
            row[cell[1]] = cell[2]
        lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_real_file():
    f = need(APDM)
    tab = read_apdm(f)
    # the file holds 4 sensors (Static, Upper, Middle, Lower), 1024 rows at 128 Hz
    assert tab.names == ["Static", "Upper", "Middle", "Lower"]
    assert tab.rate_hz == 128.0 and tab.n_frames == 1024
    assert tab.time_s[0] == 0.0
    assert tab.source["time_start_s"] == pytest.approx(0.007457625)
    np.testing.assert_allclose(np.diff(tab.time_s), 1 / 128, atol=1e-6)
    with open(f, newline="") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[2], np.array(rows[4:], dtype=float)
    for name, s in tab.sensors.items():
        assert s.channels() == ["quat", "acc_m_s2", "gyr_rad_s", "mag"]
        cols = [header.index(f"{name}/Orientation/{a}") for a in ("Scalar", "X", "Y", "Z")]
        np.testing.assert_array_equal(s.quat, data[:, cols])  # the file's numbers, unchanged
        np.testing.assert_allclose(np.linalg.norm(s.quat, axis=1), 1.0, atol=1e-6)
        gcol = header.index(f"{name}/Angular Velocity/X")
        np.testing.assert_array_equal(s.gyr_rad_s[:, 0], data[:, gcol])
        assert s.mag_unit == "uT"
    # the 'Static' sensor rests: |acc| = g, small rotation rate
    acc = np.linalg.norm(tab.sensors["Static"].acc_m_s2, axis=1)
    assert abs(np.median(acc) - 9.81) < 0.05
    assert np.median(np.linalg.norm(tab.sensors["Static"].gyr_rad_s, axis=1)) < 0.05
    # all sensors still at the start
    for s in tab.sensors.values():
        assert abs(np.linalg.norm(s.acc_m_s2[:10], axis=1).mean() - 9.81) < 0.15


def test_synthetic_units_si(tmp_path):
    tab = read_apdm(write_apdm(tmp_path / "a.csv"))
    s = tab.sensors["A"]
    np.testing.assert_allclose(s.gyr_rad_s[:, 0], 0.1)
    np.testing.assert_allclose(s.acc_m_s2[:, 2], 9.81)
    np.testing.assert_allclose(s.mag[0], [20, 0, -40])
    np.testing.assert_allclose(s.quat[0], [np.cos(0.1), np.sin(0.1), 0, 0])
    assert tab.source["time_start_s"] == 10.0 and tab.time_s[0] == 0.0


def test_deg_per_s_and_g_converted(tmp_path):
    f = write_apdm(tmp_path / "a.csv", gyr_unit="deg/s", acc_unit="g")
    with pytest.warns(UserWarning, match="converted units"):
        tab = read_apdm(f)
    np.testing.assert_allclose(tab.sensors["B"].gyr_rad_s[:, 0], 0.1, rtol=1e-12)
    np.testing.assert_allclose(tab.sensors["B"].acc_m_s2[:, 2], 9.80665, rtol=1e-12)


def test_unknown_unit_refused(tmp_path):
    f = write_apdm(tmp_path / "a.csv", gyr_unit="furlong/fortnight")
    with pytest.raises(InputError) as e:
        read_apdm(f)
    assert f"{f}:4:" in str(e.value) and "furlong" in str(e.value) and "sensor 'A'" in str(e.value)


def test_rate(tmp_path):
    f = write_apdm(tmp_path / "a.csv", rate_line=None)
    with pytest.raises(InputError) as e:
        read_apdm(f)
    assert str(f) in str(e.value) and "rate_hz" in str(e.value)
    assert read_apdm(f, rate_hz=128).rate_hz == 128.0
    g = write_apdm(tmp_path / "b.csv")
    with pytest.warns(UserWarning) as rec:
        assert read_apdm(g, rate_hz=100).rate_hz == 100.0
    msgs = [str(w.message) for w in rec]
    assert any("using the given rate 100" in m for m in msgs)
    assert any("Time column steps 0.0078125 s" in m for m in msgs)  # and the Time column disagrees


def test_text_in_cell(tmp_path):
    f = write_apdm(tmp_path / "a.csv", cell=(3, 5, "oops"))
    with pytest.raises(InputError) as e:
        read_apdm(f)
    assert f"{f}:8:" in str(e.value) and "A/Angular Velocity/Y" in str(e.value)


def test_nan_cells(tmp_path):
    f = write_apdm(tmp_path / "a.csv", cell=(2, 1, ""))
    with pytest.warns(UserWarning, match="1 blank or NaN"):
        tab = read_apdm(f)
    assert np.isnan(tab.sensors["A"].acc_m_s2[2, 0]) and np.isfinite(tab.sensors["A"].acc_m_s2[3, 0])


def test_truncated_row(tmp_path):
    f = write_apdm(tmp_path / "a.csv", n=5)
    text = f.read_text().rstrip("\n")
    f.write_text(text[: text.rfind(",")] + "\n")
    with pytest.raises(InputError) as e:
        read_apdm(f)
    assert f"{f}:9:" in str(e.value)


def test_far_quaternion_refused(tmp_path):
    f = write_apdm(tmp_path / "a.csv", cell=(1, 10, "3.0"))
    with pytest.raises(InputError, match="far from unit") as e:
        read_apdm(f)
    assert str(f) in str(e.value)


def test_not_apdm(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not an APDM") as e:
        read_apdm(f)
    assert str(f) in str(e.value)


# ---------------------------------------------------------------- OpenSense's APDMDataReaderSettings mapping
def _apdm_settings(path: Path, pairs) -> Path:
    """An APDMDataReaderSettings XML in the layout OpenSim 4.6 prints (see the OpenSim test below)."""
    items = "".join(f'<ExperimentalSensor name="{e}"><name_in_model>{m}</name_in_model></ExperimentalSensor>'
                    for e, m in pairs)
    path.write_text(f'<?xml version="1.0" encoding="UTF-8" ?><OpenSimDocument Version="40600"><APDMDataReaderSettings>'
                    f'<ExperimentalSensors>{items}</ExperimentalSensors></APDMDataReaderSettings></OpenSimDocument>')
    return path


def test_convert_apdm_mapping_as_opensim(tmp_path, opensim):
    """`imukin opensense convert SETTINGS.xml --data-file X.csv` gives OpenSim 4.6's APDMDataReader orientations
    (settings written by OpenSim itself; sensors renamed and ordered as in the settings, one left out)."""
    from imukin.cli.main import main
    from imukin.io import read_sto
    f = need(APDM)
    s = opensim.APDMDataReaderSettings()
    for exp, nim in [("Lower", "tibia_r_imu"), ("Static", "torso_imu"), ("Upper", "pelvis_imu")]:
        s.append_ExperimentalSensors(opensim.ExperimentalSensor(exp, nim))
    s.printToXML(str(tmp_path / "apdm.xml"))
    reader = opensim.APDMDataReader(opensim.APDMDataReaderSettings(str(tmp_path / "apdm.xml")))
    tables = reader.read(str(f))  # kept alive: the orientations table is a view into it
    opensim.STOFileAdapterQuaternion.write(reader.getOrientationsTable(tables), str(tmp_path / "os.sto"))
    assert main(["opensense", "convert", str(tmp_path / "apdm.xml"), "--data-file", str(f),
                 "-o", str(tmp_path / "ik.sto")]) == 0
    ref, got = read_sto(tmp_path / "os.sto"), read_sto(tmp_path / "ik.sto")
    assert got.names == ref.names == ["tibia_r_imu", "torso_imu", "pelvis_imu"]
    assert got.rate_hz == ref.rate_hz == 128.0 and got.n_frames == ref.n_frames == 1024
    np.testing.assert_allclose(got.time_s, ref.time_s, rtol=0, atol=1e-12)
    # OpenSim normalises each quaternion (SimTK::Quaternion); the file's are unit to ~1e-9
    np.testing.assert_allclose(got.orientations(), ref.orientations(), rtol=0, atol=2e-9)


def test_apdm_mapping_names_what_is_wrong(tmp_path):
    from imukin.io import read_apdm_mapping, read_apdm_trial
    f = need(APDM)
    with pytest.raises(InputError, match=r"Knee.*not in the file \(it has: Static, Upper, Middle, Lower\)"):
        read_apdm_trial(_apdm_settings(tmp_path / "a.xml", [("Upper", "pelvis_imu"), ("Knee", "femur_r_imu")]), f)
    with pytest.raises(InputError, match="given to two sensors"):
        read_apdm_mapping(_apdm_settings(tmp_path / "b.xml", [("Upper", "pelvis_imu"), ("Lower", "pelvis_imu")]))
    with pytest.raises(InputError, match="no <ExperimentalSensor> entries"):
        read_apdm_mapping(_apdm_settings(tmp_path / "c.xml", []))
    tab = read_apdm_trial(_apdm_settings(tmp_path / "d.xml", [("Upper", "pelvis_imu")]), f)
    assert tab.names == ["pelvis_imu"] and tab.source["unmapped"] == ["Static", "Middle", "Lower"]


def test_convert_apdm_mapping_cli_errors(tmp_path, capsys):
    from imukin.cli.main import main
    x = _apdm_settings(tmp_path / "a.xml", [("Upper", "pelvis_imu")])
    assert main(["opensense", "convert", str(x), "-o", str(tmp_path / "o.sto")]) == 2
    assert "names no data file" in capsys.readouterr().err
    assert main(["opensense", "convert", str(x), "--data-dir", str(tmp_path), "-o", str(tmp_path / "o.sto")]) == 2
    assert "--data-file" in capsys.readouterr().err
    (tmp_path / "n.xml").write_text("<OpenSimDocument><IMUPlacer/></OpenSimDocument>")
    assert main(["opensense", "convert", str(tmp_path / "n.xml"), "-o", str(tmp_path / "o.sto")]) == 2
    assert "APDMDataReaderSettings" in capsys.readouterr().err


def test_run_fuses_a_mapped_raw_trial(tmp_path):
    """`imukin run` with [trial] mapping and [fusion]: the read stage fuses the raw signals (regression: the
    stage once read [fusion] after it had been cleared, so the trial went on with the vendor's orientations)."""
    from imukin.config import run_config
    from imukin.io import read_sto
    from imukin.workflow import fuse_table, read_mapped_trial
    from tests.conftest import EXAMPLE
    f = need(APDM)
    model = need(EXAMPLE / "Rajagopal_2015.osim")
    mp = _apdm_settings(tmp_path / "a.xml", [("Upper", "pelvis_imu"), ("Lower", "tibia_r_imu")])
    (tmp_path / "c.toml").write_text(
        f'[trial]\nmodel = "{model}"\nmapping = "a.xml"\norientations = "{f}"\n'
        '[fusion]\nmethod = "madgwick"\n[calibration]\nrefine = "none"\n[ik]\ntime_s = [0.0, 0.5]\n'
        '[output]\ndir = "out"\n')
    run_config(tmp_path / "c.toml")
    got = read_sto(tmp_path / "out" / f"{f.stem}_orientations.sto").orientations()
    raw = read_mapped_trial(mp, f, None)
    want = fuse_table(raw, "madgwick", None)[0].orientations()
    vendor = raw.orientations()
    assert np.abs(np.abs(np.sum(got * want, axis=-1)) - 1).max() < 1e-9  # the fused trial, q ~ -q
    assert np.abs(np.abs(np.sum(got * vendor, axis=-1)) - 1).max() > 1e-3  # not the vendor's orientations
