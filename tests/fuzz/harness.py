"""Mutation fuzzing of every imukin reader: seeds, mutations and the oracle (shared by the tests and run_fuzz.py).

A *case* is a seed file (a real file from ../shared/data cut to a few rows, or a small file written here) with
1-3 mutations applied: truncation at every position class, corrupted bytes, NUL bytes, other encodings
(UTF-16/32, latin-1, BOM, CR line ends), huge numbers / NaN / inf in numeric cells, ragged rows, duplicate
columns, dropped and repeated lines, empty files, and for XML: deleted/duplicated/renamed elements, garbage
element text, deep nesting, entity expansion and external entities; for TOML: wrong types and values.

The oracle (:func:`run_case`): the reader either returns or raises ``InputError`` (ConfigError and ModelError
are subclasses) that names a file; any other exception, an error without a file, or a case running longer than
``timeout_s`` is a *defect*. Mutations draw their choices from a :class:`Chooser`, so the same operators run
under hypothesis (in the suite), under ``random.Random`` (run_fuzz.py) and under atheris.
"""

from __future__ import annotations

import io
import random
import re
import signal
import tempfile
import time
import traceback
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from imukin.errors import InputError
from tests._paths import shared_dir

REPO = Path(__file__).resolve().parents[2]
SHARED = shared_dir()
EXAMPLE = SHARED / "opensense_example"
REFERENCE = SHARED / "opensense_reference"


# --- choices ------------------------------------------------------------------------------------------------

class Chooser:
    """Source of the mutation choices: ``int(lo, hi)`` inclusive and ``choice(seq)``."""

    def int(self, lo: int, hi: int) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def choice(self, seq):
        return seq[self.int(0, len(seq) - 1)]


class RandomChooser(Chooser):
    def __init__(self, rng: random.Random):
        self.rng = rng

    def int(self, lo, hi):
        return self.rng.randint(lo, hi)


class HypothesisChooser(Chooser):
    def __init__(self, data):
        from hypothesis import strategies as st
        self.data, self.st = data, st

    def int(self, lo, hi):
        return self.data.draw(self.st.integers(lo, hi))


class AtherisChooser(Chooser):
    def __init__(self, fdp):
        self.fdp = fdp

    def int(self, lo, hi):
        return self.fdp.ConsumeIntInRange(lo, hi)


# --- seeds --------------------------------------------------------------------------------------------------

@dataclass
class Seed:
    name: str
    suffix: str  # file name ending given to the mutated file (selects the format in inspect_file)
    data: bytes
    kind: str  # "table", "xml" or "toml"


def _cut_lines(path: Path, keep_rows: int, header_end: Callable[[list[str]], int]) -> bytes:
    lines = path.read_text().splitlines()
    h = header_end(lines)
    return ("\n".join(lines[:h + keep_rows]) + "\n").encode()


def _after_label(prefix: str):
    return lambda lines: next(i for i, ln in enumerate(lines) if not ln.startswith(prefix)) + 1


def _after_endheader(lines):
    return next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader") + 2


def _synthetic_table():
    from imukin.io import ImuTable, SensorData
    from scipy.spatial.transform import Rotation
    n = 12
    q = Rotation.random(n, random_state=3).as_quat(scalar_first=True)
    rng = np.random.default_rng(3)
    s = SensorData(quat=q, acc_m_s2=rng.normal(0, 1, (n, 3)) + [0, 0, 9.81], gyr_rad_s=rng.normal(0, 1, (n, 3)),
                   mag=rng.normal(0, 30, (n, 3)))
    s2 = SensorData(quat=q[::-1].copy())
    return ImuTable(np.arange(n) / 50.0, 50.0, {"pelvis_imu": s, "femur_r_imu": s2}, {"name": "synthetic"})


def _xsens_synthetic(delim: str) -> bytes:
    from scipy.spatial.transform import Rotation
    q = Rotation.random(10, random_state=5).as_quat(scalar_first=True)
    e = Rotation.from_quat(q, scalar_first=True).as_euler("ZYX", degrees=True)[:, ::-1]
    labels = ["PacketCounter", "SampleTimeFine", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z",
              "Mag_X", "Mag_Y", "Mag_Z", "Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3", "Roll", "Pitch", "Yaw"]
    out = ["// Start Time: Unknown", "// Update Rate: 60.0Hz", delim.join(labels)]
    for i in range(10):
        cells = [f"{65530 + i - (65536 if 65530 + i > 65535 else 0):05d}", ""] + \
                [f"{v:.6f}" for v in (0.1, 0.2, 9.8, 0.01, 0.02, -0.03, 0.5, 0.1, -0.8, *q[i], *e[i])]
        out.append(delim.join(cells))
    return ("\n".join(out) + "\n").encode()


def _delsys_synthetic() -> bytes:
    n, rate = 15, 148.148
    t = np.arange(n) / rate
    head = ["Application:,Trigno Discover (1.5.2)", "Date/Time:,10/12/2022 10:32:01 AM", ""]
    names, labels, cols = [], [], []
    for s in ("L_Thigh", "L_Shank"):
        first = True
        for lab in [f"{s}: EMG 1 (mV)"] + [f"{s}: ACC {a} (G)" for a in "XYZ"] + \
                   [f"{s}: GYRO {a} (deg/s)" for a in "XYZ"] + [f"{s}: Orientation {a}" for a in "WXYZ"]:
            names += [f"{s} (81736)" if first else "", ""]
            first = False
            labels += ["X [s]", lab]
            v = np.full(n, 0.5) if "Orientation" in lab else np.sin(t * (len(lab) % 7 + 1))
            cols += [t, v]
    rows = [",".join(names), ",".join(labels)]
    rows += [",".join(f"{c[i]:.9g}" for c in cols) for i in range(n)]
    return ("\n".join(head + rows) + "\n").encode()


_TOML_SEED = """\
[trial]
model = "model.osim"
orientations = "orientations.sto"
rate_hz = 100

[calibration]
base_imu = "pelvis_imu"
base_heading = "z"
sensor_to_opensim_deg = [-90, 0, 0]
static_window_s = [0.0, 1.0]
heading = "horizontal"
refine_heading = true

[fusion]
method = "vqf"
cutoff_hz = 20
use_mag = true
params = { tauAcc = 3.0 }

[ik]
time_s = [0.0, 10.0]
method = "exact"

[output]
dir = "results"
"""

_IK_SETUP_SEED = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <IMUInverseKinematicsTool>
    <time_range>0 2.5</time_range>
    <sensor_to_opensim_rotations>-1.5707963267948966 0 0</sensor_to_opensim_rotations>
    <model_file>model_calibrated.osim</model_file>
    <orientations_file>orientations.sto</orientations_file>
    <results_directory>out</results_directory>
    <report_errors>false</report_errors>
    <orientation_weights>
      <OrientationWeight name="pelvis_imu"><weight>1.0</weight></OrientationWeight>
      <OrientationWeight name="calcn_r_imu"><weight>0</weight></OrientationWeight>
    </orientation_weights>
  </IMUInverseKinematicsTool>
</OpenSimDocument>
"""

_cache: dict[str, list[Seed]] = {}


def seeds(group: str) -> list[Seed]:
    """Seeds of one reader group (cached). Real files come from ../shared/data when it is there."""
    if group in _cache:
        return _cache[group]
    out: list[Seed] = []
    real = SHARED.is_dir()
    if group == "xsens":
        if real:
            for sid in ("00B421E6", "00B42279"):
                b = _cut_lines(EXAMPLE / "IMUData" / f"MT_012005D6_009-001_{sid}.txt", 8, _after_label("//"))
                out.append(Seed(f"example {sid}", "_00B421E6.txt", b, "table"))
            out.append(Seed("example, single-space (MT Manager 2022)", "_00B421E6.txt",
                            out[0].data.replace(b"\t", b" "), "table"))
        out += [Seed("synthetic ';' quat+euler+mag, counter wraps", "_00B421E6.txt", _xsens_synthetic(";"), "table"),
                Seed("synthetic tab", "_00B421E6.txt", _xsens_synthetic("\t"), "table")]
    elif group == "mapping":
        if real:
            out.append(Seed("example mapping", ".xml", (EXAMPLE / "myIMUMappings.xml").read_bytes(), "xml"))
        out.append(Seed("small mapping", ".xml", _mapping_xml(["_00B421E6", "_00B42279"], rate=True), "xml"))
    elif group == "apdm":
        if real:
            out.append(Seed("apdm example", ".csv", _cut_lines(SHARED / "apdm" / "imuData01.csv", 8,
                                                               lambda ls: 4), "table"))
        out.append(Seed("apdm small", ".csv", _apdm_small(), "table"))
    elif group == "delsys":
        out.append(Seed("trigno synthetic", ".csv", _delsys_synthetic(), "table"))
    elif group == "sto":
        if real:
            out.append(Seed("opensim orientations", ".sto",
                            _cut_lines(REFERENCE / "MT_012005D6_009-001_orientations.sto", 6, _after_endheader),
                            "table"))
        out.append(Seed("write_sto", ".sto", _written("sto"), "table"))
    elif group == "vec3":
        out.append(Seed("write_vec3_sto", ".sto", _written("vec3"), "table"))
    elif group == "mot":
        if real:
            out.append(Seed("opensim ik .mot", ".mot", _cut_lines(REFERENCE / "ik_full.mot", 6, _after_endheader),
                            "table"))
            out.append(Seed("opensim errors .sto", ".sto",
                            _cut_lines(REFERENCE / "ik_full_orientationErrors.sto", 6, _after_endheader), "table"))
        out.append(Seed("old-style .mot", ".mot", b"ik trial\nnRows=3\nnColumns=3\ninDegrees=no\nendheader\n"
                                                  b"time\tknee_angle_r\tpelvis_tx\n0\t0.1\t1\n0.01\t0.2\t1.1\n"
                                                  b"0.02\t0.3\t1.2\n", "table"))
    elif group == "csv":
        out.append(Seed("write_csv", ".csv", _written("csv"), "table"))
        out.append(Seed("csv with blanks", ".csv", b"# rate_hz: 10\n# mag_unit: a.u.\ntime,s_qw,s_qx,s_qy,s_qz,s_mx,"
                                                   b"s_my,s_mz\n0,1,0,0,0,1,0,0\n0.1,,0,0,0,nan,0,1\n"
                                                   b"0.2,0.7071067811865476,0.7071067811865476,0,0,0,1,0\n", "table"))
    elif group == "placer":
        if real:
            out.append(Seed("example IMUPlacer", ".xml", (EXAMPLE / "myIMUPlacer_Setup.xml").read_bytes(), "xml"))
        out.append(Seed("IMUPlacer minimal", ".xml", b'<?xml version="1.0"?><OpenSimDocument Version="40000">'
                        b'<IMUPlacer><base_heading_axis>-x</base_heading_axis></IMUPlacer></OpenSimDocument>', "xml"))
    elif group == "iksetup":
        if real:
            out.append(Seed("example IMU IK", ".xml", (EXAMPLE / "myIMUIK_Setup.xml").read_bytes(), "xml"))
        out.append(Seed("IMU IK with weights", ".xml", _IK_SETUP_SEED.encode(), "xml"))
    elif group == "osim":
        if real:
            out.append(Seed("Rajagopal_2015", ".osim", (EXAMPLE / "Rajagopal_2015.osim").read_bytes(), "xml"))
        out.append(Seed("imukin lower limb", ".osim", _lower_limb(), "xml"))
    elif group == "toml":
        out.append(Seed("full config", ".toml", _TOML_SEED.encode(), "toml"))
        out.append(Seed("minimal config", ".toml", b'[trial]\nmodel = "m.osim"\norientations = "o.sto"\n', "toml"))
    elif group == "trc":
        if real:
            out.append(Seed("gait2354 walk1", ".trc", _cut_lines(SHARED / "gait2354" / "subject01_walk1.trc", 6,
                                                                 lambda ls: 6), "table"))
        markers_dir = Path(__file__).resolve().parents[1] / "data" / "markers"
        for f in ("exampleFormat.trc", "dataWithNaNsOfDifferentCases.trc"):
            out.append(Seed(f, ".trc", (markers_dir / f).read_bytes(), "table"))
    elif group == "inspect":
        for g in ("xsens", "apdm", "sto", "vec3", "mot", "csv", "mapping"):
            out += seeds(g)
    else:  # pragma: no cover
        raise KeyError(group)
    _cache[group] = out
    return out


def _mapping_xml(sensors, rate=False) -> bytes:
    es = "".join(f'<ExperimentalSensor name="{s}"><name_in_model>s{k}_imu</name_in_model></ExperimentalSensor>'
                 for k, s in enumerate(sensors))
    extra = "<sampling_rate>60</sampling_rate>" if rate else ""
    return (f'<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000">\n<XsensDataReaderSettings>\n'
            f"<trial_prefix>MT_trial</trial_prefix>\n{extra}<ExperimentalSensors>\n{es}\n</ExperimentalSensors>\n"
            f"</XsensDataReaderSettings>\n</OpenSimDocument>\n").encode()


def _apdm_small() -> bytes:
    labels = ["Time"] + [f"Opal/{q}/{a}" for q, axes in (("Acceleration", "XYZ"), ("Angular Velocity", "XYZ"),
                                                          ("Magnetic Field", "XYZ"),
                                                          ("Orientation", ("Scalar", "X", "Y", "Z")))
                         for a in axes] + ["Opal/Temperature/Scalar"]
    units = ["s"] + ["m/s^2"] * 3 + ["deg/s"] * 3 + ["uT"] * 3 + [""] * 4 + ["deg C"]
    rows = []
    for i in range(8):
        rows.append(",".join([f"{i / 128:.9f}", "0.1", "0.2", "9.8", "1", "2", "3", "30", "5", "-40",
                              "0.5", "0.5", "0.5", "0.5", "24.5"]))
    return ("\n".join(["Test Name:,small", "Sample Rate:,128,Hz", ",".join(labels), ",".join(units)] + rows)
            + "\n").encode()


def _written(kind: str) -> bytes:
    from imukin.io import write_csv, write_sto, write_vec3_sto
    tab = _synthetic_table()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f"
        if kind == "sto":
            write_sto(tab, p)
        elif kind == "vec3":
            s = tab.sensors["pelvis_imu"]
            write_vec3_sto(tab.time_s, {"pelvis_imu": s.acc_m_s2, "femur_r_imu": s.gyr_rad_s}, p, rate_hz=50.0)
        else:
            write_csv(tab, p)
        return p.read_bytes()


def _lower_limb() -> bytes:
    try:
        from imukin.simulate.builtin import lower_limb_osim
    except ImportError:  # pragma: no cover - moved by a layout change
        from imukin.apps.builtin import lower_limb_osim  # type: ignore[no-redef]
    return lower_limb_osim().encode()


# --- targets ------------------------------------------------------------------------------------------------

def _quiet_call(fn, *args):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args)


def _run_xsens(path: Path):
    from imukin.io import read_xsens
    return read_xsens(path)


def _ctx_xsens_trial(d: Path, fname: str):
    """Companion files for a mutated Xsens data file: the mapping and one good second file."""
    (d / "mapping.xml").write_bytes(_mapping_xml(["_00B421E6", "_00B42279"]))
    (d / "MT_trial_00B42279.txt").write_bytes(seeds("xsens")[-1].data)


def _run_xsens_trial_data(path: Path):
    from imukin.io import read_xsens_trial
    return read_xsens_trial(path.parent / "mapping.xml", path.parent)


def _ctx_mapping(d: Path, fname: str):
    good = seeds("xsens")[-1].data
    for sid in ("_00B421E6", "_00B42279", "_00B4227C", "_00B421ED", "_00B421EE", "_00B421EF", "_00B42268",
                "_00B4227D"):
        (d / f"MT_trial{sid}.txt").write_bytes(good)
        (d / f"MT_012005D6_009-001{sid}.txt").write_bytes(good)


def _run_mapping(path: Path):
    from imukin.io import read_xsens_mapping, read_xsens_trial
    m = read_xsens_mapping(path)
    return read_xsens_trial(m, path.parent)


def _run_apdm(path):
    from imukin.io import read_apdm
    return read_apdm(path)


def _run_delsys(path):
    from imukin.io import read_delsys
    return read_delsys(path)


def _run_sto(path):
    from imukin.io import read_sto
    return read_sto(path)


def _run_vec3(path):
    from imukin.io import read_vec3_sto
    return read_vec3_sto(path)


def _run_mot(path):
    from imukin.io import read_mot
    return read_mot(path)


def _run_csv(path):
    from imukin.io import read_csv
    return read_csv(path)


def _run_trc(path):
    from imukin.io import read_trc
    return read_trc(path)


def _run_inspect(path):
    from imukin.io import inspect_file
    return inspect_file(path).lines()


def _run_placer(path):
    from imukin.io.setup import read_placer_setup
    return read_placer_setup(path)


def _run_iksetup(path):
    from imukin.io.setup import read_ik_setup
    return read_ik_setup(path)


def _run_osim(path):
    from imukin.model import load_osim, read_calibration_record
    m = load_osim(path)
    read_calibration_record(path)
    return m


def _run_toml(path):
    from imukin.config import load_config
    return load_config(path)


@dataclass
class Target:
    name: str
    group: str  # seed group
    run: Callable[[Path], object]
    stem: str = "MT_trial"  # file name before the seed's suffix
    context: Callable[[Path, str], None] | None = None


TARGETS: dict[str, Target] = {t.name: t for t in [
    Target("xsens", "xsens", _run_xsens),
    Target("xsens_trial", "xsens", _run_xsens_trial_data, context=_ctx_xsens_trial),
    Target("xsens_mapping", "mapping", _run_mapping, stem="mapping", context=_ctx_mapping),
    Target("apdm", "apdm", _run_apdm, stem="trial"),
    Target("delsys", "delsys", _run_delsys, stem="trial"),
    Target("sto", "sto", _run_sto, stem="orientations"),
    Target("vec3_sto", "vec3", _run_vec3, stem="accelerations"),
    Target("mot", "mot", _run_mot, stem="ik"),
    Target("csv", "csv", _run_csv, stem="trial"),
    Target("trc", "trc", _run_trc, stem="trial"),
    Target("inspect", "inspect", _run_inspect, stem="MT_trial"),
    Target("placer_setup", "placer", _run_placer, stem="setup"),
    Target("ik_setup", "iksetup", _run_iksetup, stem="setup"),
    Target("osim", "osim", _run_osim, stem="model"),
    Target("toml", "toml", _run_toml, stem="config"),
]}


# --- mutations ----------------------------------------------------------------------------------------------

SPECIAL_NUMBERS = ["nan", "NaN", "-nan", "nan(ind)", "inf", "-inf", "Infinity", "1e309", "-1e309", "1e308",
                   "-1.7976931348623157e308", "1.7e308", "-1.7e308", "5e-324", "1e-320", "1e-400", "9" * 400, "0" * 300 + "1", "", " ", "-0",
                   "0x1p3", "1_0", "\u0661\u0662", "\u00bd", "+", "-", "1e", ".", "1.2.3", "1,5", "65536",
                   "-1", "4294967296", "1e19", "true", "null", "\x00", "\u00a0", "'1'", "\"1\""]

_NUM_RE = re.compile(rb"(?<![A-Za-z_\[])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_DELIMS = b"\t,; "


def _positions(data: bytes, c: Chooser) -> int:
    """A position by class: anywhere, a line end, inside a line, after a delimiter, in the first 10 %, the end."""
    n = len(data)
    if n == 0:
        return 0
    kind = c.int(0, 5)
    if kind == 1:
        ends = [m.start() for m in re.finditer(rb"\n", data)] or [n]
        return c.choice(ends)
    if kind == 2:
        ends = [m.start() for m in re.finditer(rb"\n", data)]
        if len(ends) > 1:
            k = c.int(0, len(ends) - 2)
            lo, hi = ends[k] + 1, ends[k + 1]
            if hi > lo:
                return c.int(lo, hi - 1)
    if kind == 3:
        ds = [m.end() for m in re.finditer(rb"[\t,; ]", data)]
        if ds:
            return c.choice(ds)
    if kind == 4:
        return c.int(0, max(0, n // 10))
    if kind == 5:
        return c.choice([n - 1, n, max(0, n - 2)])
    return c.int(0, n)


def m_truncate(data: bytes, c: Chooser, kind: str) -> bytes:
    return data[:_positions(data, c)]


def m_flip(data: bytes, c: Chooser, kind: str) -> bytes:
    if not data:
        return bytes([c.int(0, 255)])
    b = bytearray(data)
    for _ in range(c.int(1, 8)):
        b[c.int(0, len(b) - 1)] = c.int(0, 255)
    return bytes(b)


def m_nul(data: bytes, c: Chooser, kind: str) -> bytes:
    p = _positions(data, c)
    if c.int(0, 1) and p < len(data):
        return data[:p] + b"\x00" + data[p + 1:]
    return data[:p] + b"\x00" * c.int(1, 3) + data[p:]


def m_span(data: bytes, c: Chooser, kind: str) -> bytes:
    if len(data) < 2:
        return data * 2
    a = c.int(0, len(data) - 1)
    b = c.int(a, min(len(data), a + c.choice([1, 8, 64, 512, 4096])))
    return data[:a] + data[b:] if c.int(0, 1) else data[:b] + data[a:b] + data[b:]


def m_encoding(data: bytes, c: Chooser, kind: str) -> bytes:
    text = data.decode("utf-8", errors="surrogateescape")
    how = c.int(0, 9)
    try:
        if how == 0:
            return text.encode("utf-16")
        if how == 1:
            return text.encode("utf-16-le")
        if how == 2:
            return text.encode("utf-32")
        if how == 3:
            return b"\xef\xbb\xbf" + data
        if how == 4:  # latin-1 with non-ASCII text in a cell or a comment
            p = _positions(data, c)
            return data[:p] + "µ°é".encode("latin-1") + data[p:]
        if how == 5:
            return data.replace(b"\n", b"\r\n")
        if how == 6:
            return data.replace(b"\n", b"\r")
        if how == 7:
            return text.encode("utf-16-be")
        if how == 8:  # invalid UTF-8 continuation bytes
            p = _positions(data, c)
            return data[:p] + b"\xc3\x28\xa0\xa1\xff" + data[p:]
        return b"\xfe\xff" + data  # a UTF-16 BOM in front of UTF-8 bytes
    except UnicodeEncodeError:
        return data


def m_number(data: bytes, c: Chooser, kind: str) -> bytes:
    ms = list(_NUM_RE.finditer(data))
    if not ms:
        return data
    for _ in range(c.int(1, 3)):
        m = c.choice(ms)
        rep = c.choice(SPECIAL_NUMBERS).encode("utf-8")
        data = data[:m.start()] + rep + data[m.end():]
        ms = list(_NUM_RE.finditer(data))
        if not ms:
            break
    return data


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def m_lines(data: bytes, c: Chooser, kind: str) -> bytes:
    ls = _lines(data)
    if not ls:
        return data
    i = c.int(0, len(ls) - 1)
    op = c.int(0, 7)
    if op == 0:
        del ls[i]
    elif op == 1:
        ls.insert(i, ls[i])
    elif op == 2:
        j = c.int(0, len(ls) - 1)
        ls[i], ls[j] = ls[j], ls[i]
    elif op == 3:
        ls.insert(i, b"")
    elif op == 4:
        ls.insert(i, c.choice([b"// comment", b"# comment", b"endheader", b"time", b"Time,", b"\t\t\t", b"   "]))
    elif op == 5:
        ls.insert(i, c.choice([b"9", b"x", b"1\t"]) * c.int(1, 100000))
    elif op == 6:
        ls = ls[:i] + ls[i:][::-1]
    else:
        ls = ls[:i]
    return b"\n".join(ls)


def m_ragged(data: bytes, c: Chooser, kind: str) -> bytes:
    ls = _lines(data)
    i = c.int(0, len(ls) - 1)
    line = ls[i]
    delim = next((bytes([d]) for d in _DELIMS if bytes([d]) in line), b"\t")
    cells = line.split(delim)
    op = c.int(0, 3)
    if op == 0 and len(cells) > 1:
        del cells[c.int(0, len(cells) - 1)]
    elif op == 1:
        cells.insert(c.int(0, len(cells)), c.choice([b"", b"1", b"nan", b"x"]))
    elif op == 2 and len(cells) > 1:
        k = c.int(0, len(cells) - 2)
        cells[k:k + 2] = [cells[k] + cells[k + 1]]
    else:
        cells = [x.replace(delim, b"") for x in cells]
        delim = c.choice([b"\t", b",", b";", b" ", b"  ", b"\t\t"])
    ls[i] = delim.join(cells)
    return b"\n".join(ls)


def m_columns(data: bytes, c: Chooser, kind: str) -> bytes:
    """Duplicate, blank or swap column labels on the label row (the line with most letters among the first)."""
    ls = _lines(data)
    cand = [i for i, ln in enumerate(ls[:60]) if sum(ch.isalpha() for ch in ln.decode("latin-1")) > 8]
    if not cand:
        return data
    i = c.choice(cand)
    line = ls[i]
    delim = next((bytes([d]) for d in _DELIMS if bytes([d]) in line), b"\t")
    cells = line.split(delim)
    if len(cells) < 2:
        return data
    a, b = c.int(0, len(cells) - 1), c.int(0, len(cells) - 1)
    op = c.int(0, 3)
    if op == 0:
        cells[b] = cells[a]
    elif op == 1:
        cells[a] = b""
    elif op == 2:
        cells[a], cells[b] = cells[b], cells[a]
    else:
        cells[a] = cells[a].upper() if c.int(0, 1) else cells[a] + b"_x"
    ls[i] = delim.join(cells)
    return b"\n".join(ls)


def m_run(data: bytes, c: Chooser, kind: str) -> bytes:
    """A long run of one character or token inside a line: catches regexes with quadratic backtracking."""
    tok = c.choice([b"(", b")", b" ", b"\t", b"1", b"1.", b".", b"e", b"/", b"[", b"<!--", b"{", b":", b"x",
                    b"<!-- imukin-calibration {", b"update rate: ", b"X[s],", b"ACC ", b"Hz"])
    p = _positions(data, c)
    return data[:p] + tok * c.choice([1000, 20000, 60000]) + data[p:]


def m_counter(data: bytes, c: Chooser, kind: str) -> bytes:
    """Rewrite the leading integer of the data rows (Xsens PacketCounter, a time column) with a pattern."""
    ls = _lines(data)
    pat = c.int(0, 4)
    k = 0
    for i, ln in enumerate(ls):
        m = re.match(rb"^\d+(?=[\t,; ])", ln)
        if not m:
            continue
        v = [(k % 2) * 40000, 65535 - k, 7, k * 1000, (k * 32769) % 65536][pat]
        ls[i] = b"%05d" % v + ln[m.end():]
        k += 1
    return b"\n".join(ls)


def m_empty(data: bytes, c: Chooser, kind: str) -> bytes:
    return c.choice([b"", b"\n", b"   \n\n", b"\xef\xbb\xbf", b"\x00", b"\xff\xfe", b"\t"])


# XML-specific ------------------------------------------------------------------------------------------------

BILLION_LAUGHS = (b'<?xml version="1.0"?>\n<!DOCTYPE lolz [\n <!ENTITY lol "lol">\n'
                  + b"".join(b' <!ENTITY lol%d "%s">\n' % (i, (b"&lol%d;" % (i - 1) if i > 1 else b"&lol;") * 10)
                             for i in range(1, 10))
                  + b"]>\n")
EXTERNAL_ENTITY = b'<?xml version="1.0"?>\n<!DOCTYPE r [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>\n'


def _xml_elements(data: bytes):
    from defusedxml.ElementTree import fromstring  # the data may already be mutated (entities, depth)
    root = fromstring(data)
    els = list(root.iter())
    if len(els) > 50000:
        raise ValueError("too many elements to mutate")
    return root, els


def m_xml(data: bytes, c: Chooser, kind: str) -> bytes:
    try:
        root, els = _xml_elements(data)
    except Exception:  # noqa: BLE001 - not XML any more: corrupt bytes instead
        return m_flip(data, c, kind)
    el = c.choice(els)
    op = c.int(0, 9)
    parent = {ch: p for p in els for ch in p}
    if op == 0 and el in parent:
        parent[el].remove(el)
    elif op == 1 and el in parent:
        p = parent[el]
        p.insert(list(p).index(el), ET.fromstring(ET.tostring(el)))
    elif op == 2:
        el.text = c.choice(SPECIAL_NUMBERS + ["x y z", "1 2", "1 2 3 4", "-1.5707963267948966 0", "Unassigned",
                                              "../" * 50, "a" * 5000, "nan nan nan", "1e400 0 0", "yes", "maybe"])
    elif op == 3:
        el.tag = c.choice([el.tag + "x", el.tag.upper(), "Unknown", el.tag[:-1] or "x"])
    elif op == 4:
        if el.attrib:
            k = c.choice(sorted(el.attrib))
            if c.int(0, 1):
                del el.attrib[k]
            else:
                el.attrib[k] = c.choice(["", "x", "/", "..", "ground", el.attrib[k] * 2, "a" * 3000])
        else:
            el.attrib["name"] = c.choice(["", "ground", "pelvis", "x"])
    elif op == 5:  # deep nesting inside a real element
        depth = c.choice([50, 250, 3000, 100000])
        return _insert_into(ET.tostring(root), el, b"<n>" * depth + b"</n>" * depth)
    elif op == 6:
        return BILLION_LAUGHS + re.sub(rb"^<\?xml[^>]*\?>\s*", b"", ET.tostring(root)).replace(
            b">", b">&lol9;", 1)
    elif op == 7:
        return EXTERNAL_ENTITY + re.sub(rb"^<\?xml[^>]*\?>\s*", b"", ET.tostring(root)).replace(b">", b">&xxe;", 1)
    elif op == 8 and el in parent:  # move an element elsewhere
        parent[el].remove(el)
        c.choice([e for e in els if e is not el and e not in list(el.iter())] or [root]).append(el)
    else:
        for _ in range(c.int(1, 40)):
            ET.SubElement(el, c.choice(["x", el.tag, "Body", "Coordinate", "components"]))
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def _insert_into(doc: bytes, el: ET.Element, payload: bytes) -> bytes:
    k = doc.find(b"<" + el.tag.encode() + b">")
    if k < 0:
        k = doc.find(b">") + 1
    else:
        k += len(el.tag) + 2
    return doc[:k] + payload + doc[k:]


# TOML-specific -----------------------------------------------------------------------------------------------

_TOML_VALUES = ["nan", "inf", "-inf", "0", "-1", "1e400", "100000000000000000000000", '""', "[]", "{}", "true",
                '"x"', "[1, 2]", "[1, 2, 3]", "[nan, 0, 0]", '["a", "b", "c"]', "[[1]]", "1979-05-27",
                "{ a = 1 }", "[" * 2000 + "]" * 2000, '"' + "a" * 10000 + '"']


def m_toml(data: bytes, c: Chooser, kind: str) -> bytes:
    ls = data.decode("utf-8", errors="surrogateescape").split("\n")
    kv = [i for i, ln in enumerate(ls) if "=" in ln]
    op = c.int(0, 4)
    if op == 0 and kv:
        i = c.choice(kv)
        ls[i] = ls[i].split("=", 1)[0] + "= " + c.choice(_TOML_VALUES)
    elif op == 1 and kv:
        del ls[c.choice(kv)]
    elif op == 2 and kv:
        ls.insert(c.int(0, len(ls)), ls[c.choice(kv)])
    elif op == 3:
        ls.insert(c.int(0, len(ls)), c.choice(["[trial]", "[nope]", "x = 1", "[[trial]]", "trial = 1",
                                               "[fusion.params]", "= 1", "[ik]\nmethod = 1"]))
    else:
        ls.insert(c.int(0, len(ls)), "params = " + "{ a = " * 600 + "1" + " }" * 600)
    return "\n".join(ls).encode("utf-8", errors="surrogateescape")


COMMON = [m_truncate, m_flip, m_nul, m_span, m_encoding, m_empty, m_run]
BY_KIND = {"table": COMMON + [m_number, m_lines, m_ragged, m_columns, m_number, m_lines, m_ragged, m_counter],
           "xml": COMMON + [m_number, m_lines, m_xml, m_xml, m_xml, m_xml],
           "toml": COMMON + [m_number, m_lines, m_toml, m_toml, m_toml]}


def mutate(seed: Seed, c: Chooser) -> tuple[bytes, list[str]]:
    """Apply 1-3 mutations of the seed's kind -> (bytes, names of the mutations)."""
    ops = BY_KIND[seed.kind]
    data, names = seed.data, []
    for _ in range(c.int(1, 3)):
        op = c.choice(ops)
        try:
            data = op(data, c, seed.kind)
        except RecursionError:  # a nesting bomb made by an earlier mutation cannot be re-serialised
            continue
        names.append(op.__name__[2:])
        if len(data) > 8_000_000:
            break
    return data, names


# --- the oracle ---------------------------------------------------------------------------------------------

class Hang(Exception):
    pass


@dataclass
class Outcome:
    status: str  # "ok" (returned), "error" (InputError naming a file) or "defect"
    detail: str = ""
    seconds: float = 0.0


@dataclass
class Tally:
    cases: int = 0
    ok: int = 0
    errors: int = 0
    defects: list = field(default_factory=list)

    def add(self, out: Outcome, what: str):
        self.cases += 1
        if out.status == "ok":
            self.ok += 1
        elif out.status == "error":
            self.errors += 1
        else:
            self.defects.append(f"{what}: {out.detail}")


def _arrays(obj, name="result"):
    """(name, float array) pairs inside a reader's result."""
    from imukin.io import ImuTable, MotionTable
    if isinstance(obj, ImuTable):
        yield "time_s", obj.time_s
        for n, sd in obj.sensors.items():
            for ch in sd.channels():
                yield f"{n}.{ch}", getattr(sd, ch)
    elif isinstance(obj, MotionTable):
        yield "time_s", obj.time_s
        yield "values", obj.values
    elif obj.__class__.__name__ == "MarkerTable":
        yield "time_s", obj.time_s
        yield "positions_m", obj.positions_m
    elif isinstance(obj, tuple):
        for k, v in enumerate(obj):
            yield from _arrays(v, f"{name}[{k}]")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(v, np.ndarray):
                yield f"{name}[{k!r}]", v
    elif isinstance(obj, np.ndarray) and obj.dtype.kind == "f":
        yield name, obj


def check_result(obj) -> str | None:
    """What is wrong with a reader's answer (None: nothing): the properties every answer must have.

    No +-inf anywhere (NaN marks missing data, inf is never a measurement); time finite and strictly
    increasing; rate finite and positive; quaternion rows of unit norm (or NaN); setup numbers finite.
    """
    from imukin.io import ImuTable, MotionTable
    for n, a in _arrays(obj):
        a = np.asarray(a, dtype=float)
        if np.isinf(a).any():
            return f"{n} holds inf"
        if n.endswith(".quat"):
            ok = np.isfinite(a).all(axis=-1)
            with np.errstate(over="ignore"):
                norm = np.linalg.norm(a, axis=-1)
            if ok.any() and not np.abs(norm[ok] - 1).max() <= 1e-6:
                return f"{n} rows not unit (max |norm-1| {np.abs(norm[ok] - 1).max():.3g})"
    if isinstance(obj, (ImuTable, MotionTable)) or (isinstance(obj, tuple) and isinstance(obj[0], np.ndarray)):
        t = obj[0] if isinstance(obj, tuple) else obj.time_s
        if t.size and (not np.isfinite(t).all() or (np.diff(t) <= 0).any()):
            return "time_s not finite and strictly increasing"
    if obj.__class__.__name__ == "MarkerTable":
        t = obj.time_s
        if t.size and (not np.isfinite(t).all() or (np.diff(t) <= 0).any()):
            return "time_s not finite and strictly increasing"
        miss = np.isnan(obj.positions_m)
        if (miss.any(axis=2) != miss.all(axis=2)).any():
            return "a marker partly missing (some coordinates NaN, others not)"
    if isinstance(obj, ImuTable) or obj.__class__.__name__ == "MarkerTable":
        if not (np.isfinite(obj.rate_hz) and obj.rate_hz > 0):
            return f"rate_hz {obj.rate_hz!r}"
    for attr in ("sensor_to_opensim_rad",):
        v = getattr(obj, attr, None)
        if v is not None and not np.isfinite(np.asarray(v, float)).all():
            return f"{attr} {v!r} not finite"
    w = getattr(obj, "weights", None)
    if isinstance(w, dict) and any(not np.isfinite(x) or x < 0 for x in w.values()):
        return f"weights {w!r}"
    tr = getattr(obj, "time_range", None)
    if tr is not None and (np.isnan(np.asarray(tr, float)).any()):
        return f"time_range {tr!r}"
    if obj.__class__.__name__ == "Model":
        for c in getattr(obj, "coordinates", []):
            if not np.isfinite(c.default) or np.isnan(np.asarray(c.range, float)).any():
                return f"coordinate {c.name}: default {c.default!r} range {c.range!r}"
        for fr in getattr(obj, "nodes", []) or []:
            for op in getattr(fr, "ops", []):
                for arr in (getattr(op, "R", None), getattr(op, "p", None), getattr(op, "axis", None)):
                    if arr is not None and not np.isfinite(np.asarray(arr, float)).all():
                        return f"frame {fr.name}: non-finite transform"
    if isinstance(obj, dict) and "_base" in obj:  # a TOML configuration
        for sec, body in obj.items():
            if isinstance(body, dict):
                for k, v in body.items():
                    vals = v if isinstance(v, list) else [v]
                    for x in vals:
                        if isinstance(x, float) and not np.isfinite(x):
                            return f"[{sec}] {k} = {v!r} not finite"
                    if k in ("rate_hz", "cutoff_hz") and isinstance(v, (int, float)) and v <= 0:
                        return f"[{sec}] {k} = {v!r} not positive"
    return None


def _alarm(signum, frame):
    raise Hang()


def run_case(target: Target, seed: Seed, data: bytes, *, timeout_s: float = 10.0,
             workdir: Path | None = None) -> Outcome:
    """Write ``data`` as the target's input file in a fresh folder and judge what the reader does."""
    with tempfile.TemporaryDirectory(dir=workdir) as d:
        d = Path(d)
        fname = target.stem + seed.suffix
        path = d / fname
        path.write_bytes(data)
        if target.context is not None:
            target.context(d, fname)
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        t0 = time.perf_counter()
        try:
            result = _quiet_call(target.run, path)
            dt = time.perf_counter() - t0
            bad = check_result(result)
            if bad:
                return Outcome("defect", f"silent wrong answer: {bad}", dt)
            return Outcome("ok", seconds=dt)
        except Hang:
            return Outcome("defect", f"no answer within {timeout_s:g} s", time.perf_counter() - t0)
        except InputError as exc:
            dt = time.perf_counter() - t0
            if exc.path is None or not str(exc.path).startswith(str(d)):
                return Outcome("defect", f"{type(exc).__name__} names no input file: {exc}", dt)
            return Outcome("error", str(exc), dt)
        except Exception as exc:  # noqa: BLE001 - any other type is what the fuzzing looks for
            tb = traceback.extract_tb(exc.__traceback__)
            where = next((f"{Path(f.filename).name}:{f.lineno}" for f in reversed(tb) if "imukin" in f.filename),
                         "?")
            return Outcome("defect", f"{type(exc).__name__} at {where}: {str(exc)[:200]}",
                           time.perf_counter() - t0)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)


def describe(data: bytes, limit: int = 300) -> str:
    buf = io.StringIO()
    buf.write(repr(data[:limit]))
    if len(data) > limit:
        buf.write(f"... ({len(data)} bytes)")
    return buf.getvalue()
