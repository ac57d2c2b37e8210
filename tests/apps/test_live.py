"""``imukin live`` driven over loopback UDP with a replayed simulated trial, compared frame by frame with the
batch pipeline (fuse_table -> native_ik) on the same data; bad packets, dropouts and mismatches."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from imukin.apps import live
from imukin.errors import ConfigError, InputError, ModelError
from imukin.io import ImuTable, SensorData, read_csv, read_mot, read_sto, write_csv, write_sto
from imukin.io.files import atomic_write_text
from imukin.simulate import GaitParams, SimulationSettings, lower_limb_osim, simulate_imu, trial
from imukin.apps.demo import forward_axis
from imukin.model import load_osim
from imukin.workflow import fuse_table, native_calibrate, native_ik

RATE = 100.0
# the IK stops at a step of 1e-8 rad (IKSettings.tolerance_rad), 5.7e-7 deg: live and batch agree to that
TOL_DEG = 1e-6


def _f32(a):
    return None if a is None else np.asarray(a, np.float32).astype(np.float64)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A short simulated trial (1.5 s still, 1.5 s walking, 8 IMUs), its raw signals as an imukin CSV and
    its VQF orientations as a .sto (both rounded to float32, what the packets carry), and a calibrated model."""
    d = tmp_path_factory.mktemp("live")
    atomic_write_text(d / "true.osim", lower_limb_osim(1.75, 75.0, imus=True))
    atomic_write_text(d / "model.osim", lower_limb_osim(1.75, 75.0, imus=False))
    motion = trial(static_s=1.5, walk_s=1.5, rate_hz=RATE, params=GaitParams(seed=3))
    sim = simulate_imu(d / "true.osim", motion, settings=SimulationSettings(noise="mems-industrial", seed=3,
                                                                           mounting_rotation_sd_deg=0.0))
    m = sim.measured
    raw = ImuTable(m.time_s, m.rate_hz,
                   {n: SensorData(quat=None, acc_m_s2=_f32(s.acc_m_s2), gyr_rad_s=_f32(s.gyr_rad_s), mag=_f32(s.mag),
                                  mag_unit=s.mag_unit) for n, s in m.sensors.items()}, {})
    write_csv(raw, d / "raw.csv")
    fused, _ = fuse_table(read_csv(d / "raw.csv"), "vqf")
    q32 = ImuTable(fused.time_s, fused.rate_hz, {n: SensorData(quat=_f32(s.quat)) for n, s in fused.sensors.items()},
                   {})
    write_sto(q32, d / "orient.sto")
    # calibrated as `imukin calibrate` and `imukin demo` do by default (heading and mountings refined on the
    # walking): live and batch below read this one model
    cal = native_calibrate(d / "model.osim", d / "orient.sto", d / "cal.osim", base_imu="pelvis_imu",
                           base_heading=forward_axis(load_osim(d / "true.osim"), "pelvis_imu"),
                           sensor_to_opensim_deg=(-90.0, 0.0, 0.0), static_window_s=(0.0, 1.2))
    # the refinement ran; on VQF-fused data its bias guard may keep every mounting (then applied is False: no
    # mounting changed, calibration/refine.py)
    assert cal.movement is not None and cal.movement.directions_observed > 0, cal.lines
    native_ik(d / "cal.osim", d / "orient.sto", d / "batch_orient.mot")
    # the batch pipeline on the raw data: fuse_table (VQF batch) -> .sto -> native_ik
    write_sto(fused, d / "fused.sto")
    native_ik(d / "cal.osim", d / "fused.sto", d / "batch_raw.mot")
    return d


def _udp_run(d, packets, out, **kw):
    """live.run_live on a free loopback port while a thread sends ``packets`` at 1x real time."""
    ready = threading.Event()
    addr = {}

    def on_ready(a):
        addr["a"] = a
        ready.set()

    res = {}

    def target():
        try:
            res["r"] = live.run_live("udp://127.0.0.1:0", d / "cal.osim", out=out, on_ready=on_ready,
                                     settings=live.LiveSettings(idle_s=5.0), **kw)
        except Exception as exc:   # handed to the test
            res["e"] = exc
            ready.set()

    th = threading.Thread(target=target)
    th.start()
    assert ready.wait(60)
    if "e" not in res:
        live.send_packets(packets, addr["a"], RATE)
    th.join(120)
    if "e" in res:
        raise res["e"]
    return res["r"]


def _compare(a, b, tol_deg):
    assert a.labels == b.labels
    assert a.values.shape == b.values.shape
    np.testing.assert_array_equal(a.time_s, b.time_s)
    np.testing.assert_allclose(a.values, b.values, atol=tol_deg, rtol=0)


def test_udp_orientations_match_batch_frame_by_frame(data, tmp_path):
    _, packets = live.table_packets(read_sto(data / "orient.sto"))
    stats, lines = _udp_run(data, packets, [str(tmp_path / "live.mot")])
    assert stats.frames == len(packets) - 2 and stats.missing == 0 and stats.malformed == 0
    # same float32 quaternions, same kernel, same warm start: equal to the solver's tolerance
    _compare(read_mot(tmp_path / "live.mot"), read_mot(data / "batch_orient.mot"), TOL_DEG)
    assert any("p99" in s for s in lines)


def test_udp_raw_fused_online_matches_batch(data, tmp_path):
    """raw acc/gyr/mag packets fused online by VQF equal the batch VQF -> IK of the same samples."""
    _, packets = live.table_packets(read_csv(data / "raw.csv"))
    assert live.decode(packets[1]).kind == live.KIND_RAW9
    stats, _ = _udp_run(data, packets, [str(tmp_path / "live.mot")])
    assert stats.frames == len(packets) - 2
    # same float32 samples, VQF sample by sample vs VQF batch, then the same IK
    _compare(read_mot(tmp_path / "live.mot"), read_mot(data / "batch_raw.mot"), TOL_DEG)


def test_replay_matches_batch_and_reports_latency(data, tmp_path):
    stats, lines = live.run_live(f"replay:{data / 'orient.sto'}@max", data / "cal.osim", out=[str(tmp_path / "r.mot")])
    _compare(read_mot(tmp_path / "r.mot"), read_mot(data / "batch_orient.mot"), TOL_DEG)
    assert len(stats.latency_s) == stats.frames and stats.percentile_ms(99) > 0


def test_missing_late_malformed_and_dropouts_are_counted(data, tmp_path):
    _, packets = live.table_packets(read_sto(data / "orient.sto"))
    names = list(read_sto(data / "orient.sto").names)
    bad = list(packets)
    del bad[50:53]                       # 3 packets lost (samples 49-51; bad[0] is the names packet)
    bad.insert(80, bad[70])              # a late duplicate
    bad.insert(90, b"IMKL\x01garbage")   # truncated
    bad.insert(91, b"XXXX" + bad[91][4:])  # bad magic
    p = live.decode(bad[120])             # one sensor dropped in one sample
    bad[120] = live.encode_sample(p.kind, p.seq, p.time_s, p.ids[1:], p.values[1:])
    stats, _ = _udp_run(data, bad, [str(tmp_path / "bad.mot")])
    assert (stats.missing, stats.late, stats.malformed) == (3, 1, 2)
    assert stats.dropouts[names[0]] == 1 and sum(stats.dropouts.values()) == 1
    a, b = read_mot(tmp_path / "bad.mot"), read_mot(data / "batch_orient.mot")
    np.testing.assert_array_equal(a.time_s, np.delete(b.time_s, [49, 50, 51]))
    # frames before the first gap are the batch's
    np.testing.assert_allclose(a.values[:49], b.values[:49], atol=TOL_DEG, rtol=0)
    # the sample without the pelvis IMU cannot observe every coordinate: NaN, as the batch solve makes it
    bad_rows = ~np.all(np.isfinite(a.values), axis=1)
    assert bad_rows.sum() == 1 and stats.unsolved == 1


def test_sensor_mismatch_is_one_error_naming_the_sensors(data, tmp_path):
    t = read_sto(data / "orient.sto")
    sensors = dict(t.sensors)
    sensors["femurr_imu"] = sensors.pop("femur_r_imu")
    write_sto(ImuTable(t.time_s, t.rate_hz, sensors, {}), tmp_path / "renamed.sto")
    with pytest.raises(ModelError, match=r"femurr_imu \(closest: femur_r_imu\)"):
        live.run_live(f"replay:{tmp_path / 'renamed.sto'}@max", data / "cal.osim", out=[])


def test_bad_specs():
    with pytest.raises(ConfigError, match="udp://HOST:PORT"):
        live.parse_source("udp://nowhere")
    with pytest.raises(ConfigError, match="replay:FILE"):
        live.parse_source("tcp://x:1")
    with pytest.raises(ConfigError, match="rate must be > 0"):
        live.parse_source("replay:x.sto@0")
    with pytest.raises(ConfigError, match="port 0-65535"):          # was an OverflowError traceback
        live.parse_source("udp://127.0.0.1:99999")
    with pytest.raises(ConfigError, match="'fast' after '@' is not a number"):
        live.parse_source("replay:x.sto@fast")
    with pytest.raises(ConfigError, match="no file after 'replay:'"):
        live.parse_source("replay:")


def test_decode_rejects_wrong_version_and_sizes():
    good = live.encode_sample(live.KIND_QUAT, 5, 0.05, [0, 1], np.tile([1.0, 0, 0, 0], (2, 1)))
    p = live.decode(good)
    assert (p.seq, p.ids.tolist()) == (5, [0, 1]) and np.allclose(p.values[:, 0], 1)
    with pytest.raises(live.PacketError, match="version 2"):
        live.decode(good[:4] + b"\x02" + good[5:])
    with pytest.raises(live.PacketError, match="payload bytes"):
        live.decode(good[:-1])


def test_nothing_arrives_is_a_clear_error(data):
    with pytest.raises(InputError, match="no stream announcement"):
        live.run_live("udp://127.0.0.1:0", data / "cal.osim", out=[], settings=live.LiveSettings(duration_s=0.3))


def test_lsl_stream_matches_batch(data, tmp_path):
    """An LSL outlet of the orientations (as a lab's sender would make it), read by lsl:NAME."""
    from tests.conftest import require
    pylsl = require("pylsl")
    table = read_sto(data / "orient.sto")
    rate, packets = live.table_packets(table)
    outlet = pylsl.StreamOutlet(live.lsl_stream_info("imukin-test-live", table.names, rate, live.KIND_QUAT))
    res = {}

    def target():
        try:
            res["r"] = live.run_live("lsl:imukin-test-live", data / "cal.osim", out=[str(tmp_path / "lsl.mot")],
                                     settings=live.LiveSettings(idle_s=2.0))
        except Exception as exc:
            res["e"] = exc

    th = threading.Thread(target=target)
    th.start()
    assert outlet.wait_for_consumers(30)
    live.send_lsl(outlet, packets, rate)
    th.join(120)
    if "e" in res:
        raise res["e"]
    stats, _ = res["r"]
    a, b = read_mot(tmp_path / "lsl.mot"), read_mot(data / "batch_orient.mot")
    assert stats.frames == b.values.shape[0]
    # LSL timestamps are float64 seconds: the file's times back to 1e-9 s
    np.testing.assert_allclose(a.time_s, b.time_s, atol=1e-9, rtol=0)
    np.testing.assert_allclose(a.values, b.values, atol=TOL_DEG, rtol=0)


def test_predicted_angles_match_the_batch_predictor(data, tmp_path):
    """--predict: the predicted columns equal Predictor.predict (batch) over the batch IK angles."""
    from tests.conftest import require
    require("torch")
    from imukin.predict.train import TrainConfig, train
    from imukin.predict.trial import Trial
    b = read_mot(data / "batch_orient.mot")
    joints = ["hip_flexion_r", "knee_angle_r"]
    ang = np.column_stack([b.column(j) for j in joints])
    tr = Trial(b.time_s, RATE, joints, ang, None, name="t")
    r = train([tr], TrainConfig(model="lstm-msk", joints=tuple(joints), horizons_ms=(50,), hidden=8, max_epochs=1))
    pdir = r.predictor.save(tmp_path / "pred")
    stats, _ = live.run_live(f"replay:{data / 'orient.sto'}@max", data / "cal.osim", out=[str(tmp_path / "p.mot")],
                             predict=pdir)
    a = read_mot(tmp_path / "p.mot")
    want = r.predictor.predict(tr)[:, 0, :]     # (N, J) at 50 ms
    got = np.column_stack([a.column(f"{j}_pred_50ms") for j in joints])
    # float32 network; inputs agree to TOL_DEG
    np.testing.assert_allclose(got, want, atol=1e-3, rtol=0)


def test_bad_ids_wrong_kind_and_corrupt_quaternions_are_counted(data, tmp_path):
    t = read_sto(data / "orient.sto")
    _, packets = live.table_packets(t)
    bad = list(packets)
    p = live.decode(bad[10])
    bad[10] = live.encode_sample(p.kind, p.seq, p.time_s, [0, 99], p.values[:2])          # id out of range
    p = live.decode(bad[11])
    bad[11] = live.encode_sample(p.kind, p.seq, p.time_s, [3, 3], p.values[:2])           # id repeated
    p = live.decode(bad[12])
    bad[12] = live.encode_sample(live.KIND_RAW6, p.seq, p.time_s, [0], np.zeros((1, 6)))  # not the announced kind
    p = live.decode(bad[20])
    v = p.values.copy()
    v[2] *= 3.0                                                                           # |q| = 3: corrupt
    bad[20] = live.encode_sample(p.kind, p.seq, p.time_s, p.ids, v)
    bad.insert(5, bytes(range(7)))                                                        # noise
    stats, _ = _udp_run(data, bad, [str(tmp_path / "x.mot")])
    assert stats.malformed == 4 and stats.missing == 0 and stats.late == 0
    assert stats.dropouts[t.names[2]] == 1 and sum(stats.dropouts.values()) == 1
    assert stats.frames == len(packets) - 2 - 3


def test_udp_output_packets_carry_the_mot_columns(data, tmp_path):
    """--out udp://: a names packet with the .mot's labels, then one float32 angles packet per frame."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    port = rx.getsockname()[1]
    got = []

    def listen():
        while True:
            try:
                p = live.decode(rx.recv(65536))
            except socket.timeout:
                return
            got.append(p)
            if p.kind == live.KIND_END:
                return

    th = threading.Thread(target=listen)
    th.start()
    live.run_live(f"replay:{data / 'orient.sto'}@4", data / "cal.osim",
                  out=[f"udp://127.0.0.1:{port}", str(tmp_path / "o.mot")])
    th.join(30)
    rx.close()
    mot = read_mot(tmp_path / "o.mot")
    assert got[0].kind == live.KIND_NAMES and got[0].names == mot.labels and got[-1].kind == live.KIND_END
    ang = [p for p in got if p.kind == live.KIND_ANGLES]
    assert [p.seq for p in ang] == list(range(mot.values.shape[0]))
    np.testing.assert_array_equal([p.time_s for p in ang], mot.time_s)
    np.testing.assert_array_equal(np.array([p.values for p in ang]), mot.values.astype(np.float32))


def test_a_failing_sample_is_counted_and_the_loop_goes_on(data, tmp_path, monkeypatch):
    orig = live.LiveRunner.sample
    calls = {"n": 0}

    def flaky(self, p):
        calls["n"] += 1
        if calls["n"] == 7:
            raise RuntimeError("boom")
        return orig(self, p)

    monkeypatch.setattr(live.LiveRunner, "sample", flaky)
    stats, lines = live.run_live(f"replay:{data / 'orient.sto'}@max", data / "cal.osim", out=[])
    assert stats.errors == 1 and stats.frames == 299
    assert any("1 samples failed" in s and "RuntimeError: boom" in s for s in lines)


def test_lsl_output_stream(data, tmp_path):
    """--out lsl:NAME: an outlet with the .mot's channel labels and one sample per frame."""
    from tests.conftest import require
    pylsl = require("pylsl")
    res = {}
    go = threading.Event()

    def target():
        go.wait(30)
        res["r"] = live.run_live(f"replay:{data / 'orient.sto'}@1", data / "cal.osim",
                                 out=["lsl:imukin-test-out", str(tmp_path / "o.mot")])

    th = threading.Thread(target=target)
    th.start()
    go.set()
    found = pylsl.resolve_byprop("name", "imukin-test-out", timeout=30)
    assert found
    inlet = pylsl.StreamInlet(found[0], max_buflen=60)
    info = inlet.info(timeout=10)
    rows = []
    while True:
        s, _ = inlet.pull_sample(timeout=3.0)
        if s is None:
            break
        rows.append(s)
    th.join(60)
    mot = read_mot(tmp_path / "o.mot")
    ch = info.desc().child("channels").child("channel")
    labels = []
    for _ in range(info.channel_count()):
        labels.append(ch.child_value("label"))
        ch = ch.next_sibling()
    assert labels == mot.labels
    # the inlet connects after the outlet appears: the frames it saw are the last ones of the .mot, in order
    rows = np.array(rows)
    assert 100 <= len(rows) <= mot.values.shape[0]
    np.testing.assert_array_equal(rows, mot.values[-len(rows):].astype(np.float32))


def test_stream_without_some_model_sensors_matches_batch_and_warns(data, tmp_path):
    """A stream lacking two of the model's IMUs: solved with the others, as imukin ik on the same file, named."""
    t = read_sto(data / "orient.sto")
    keep = {n: s for n, s in t.sensors.items() if n not in ("calcn_l_imu", "calcn_r_imu")}
    write_sto(ImuTable(t.time_s, t.rate_hz, keep, {}), tmp_path / "six.sto")
    native_ik(data / "cal.osim", tmp_path / "six.sto", tmp_path / "batch_six.mot")
    stats, lines = live.run_live(f"replay:{tmp_path / 'six.sto'}@max", data / "cal.osim",
                                 out=[str(tmp_path / "live_six.mot")])
    warn = [s for s in lines if "get no data from the stream" in s]
    assert len(warn) == 1 and "calcn_r_imu, calcn_l_imu" in warn[0] and "ankle_angle_r" in warn[0], lines
    _compare(read_mot(tmp_path / "live_six.mot"), read_mot(tmp_path / "batch_six.mot"), TOL_DEG)


def test_summary_lines_name_every_count(data, tmp_path):
    _, packets = live.table_packets(read_sto(data / "orient.sto"))
    bad = list(packets)
    del bad[30:32]                       # 2 missing
    bad.insert(60, b"IMKL")              # 1 malformed
    stats, lines = _udp_run(data, bad, [])
    text = "\n".join(lines)
    assert "missing packets 2, late/duplicate 0, malformed 1" in text
    assert f"p50 {stats.percentile_ms(50):.3f} ms, p99 {stats.percentile_ms(99):.3f} ms" in text
    assert "sensor dropouts (samples): none" in text and "per stage p50/p99 [ms]: decode" in text


def test_a_failing_output_is_counted_and_the_loop_goes_on(data, tmp_path, monkeypatch):
    def refuse(self, seq, t, row):
        raise ConnectionRefusedError(111, "Connection refused")

    monkeypatch.setattr(live._UdpSink, "emit", refuse)
    stats, lines = live.run_live(f"replay:{data / 'orient.sto'}@max", data / "cal.osim",
                                 out=["udp://127.0.0.1:9", str(tmp_path / "o.mot")])
    assert stats.output_errors == stats.frames == 300
    assert any("300 frame sends to an output failed (first: udp://127.0.0.1:9:" in s for s in lines)
    _compare(read_mot(tmp_path / "o.mot"), read_mot(data / "batch_orient.mot"), TOL_DEG)
