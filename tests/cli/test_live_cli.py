"""``imukin live`` from the command line: a replay to a .mot, the refusal to clobber, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from imukin.cli.main import main
from imukin.io import read_mot
from tests.apps.test_live import TOL_DEG, data  # noqa: F401  (the module fixture)


def test_replay_to_mot_json_and_no_clobber(data, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "live.mot"
    argv = ["live", "--source", f"replay:{data / 'orient.sto'}@max", "--model", str(data / "cal.osim"),
            "--out", str(out), "--json"]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 300 and rep["missing"] == 0 and rep["latency_p99_ms"] > 0
    np.testing.assert_allclose(read_mot(out).values, read_mot(data / "batch_orient.mot").values, atol=TOL_DEG, rtol=0)
    assert main(argv) == 2
    err = capsys.readouterr().err
    # live's output option is --out: the message names it, not the -o of the other commands
    assert "exists already" in err and "choose another --out" in err and "(-o)" not in err


def test_errors_are_one_line(data, capsys):  # noqa: F811
    assert main(["live", "--source", "tcp://1.2.3.4:5", "--model", str(data / "cal.osim")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imukin: error: --source 'tcp://1.2.3.4:5'") and "Traceback" not in err
    assert main(["live", "--source", f"replay:{data / 'orient.sto'}", "--model", str(data / "model.osim")]) == 2
    err = capsys.readouterr().err
    assert "stream sensor(s) with no frame in the model: pelvis_imu" in err


def test_json_is_only_json_and_reports_counts_and_stages(data, tmp_path, capsys):  # noqa: F811
    argv = ["live", "--source", f"replay:{data / 'orient.sto'}@max", "--model", str(data / "cal.osim"), "--json"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    rep = json.loads(cap.out)    # the whole of stdout is one JSON document
    for k in ("missing", "late", "malformed", "dropouts", "latency_p50_ms", "latency_p99_ms", "x_real_time"):
        assert k in rep
    assert set(rep["stages_p50_p99_ms"]) == {"decode", "fusion", "ik", "predict", "output"}
    assert rep["latency_p50_ms"] <= rep["latency_p99_ms"]
    # the human summary went to stderr
    assert "latency arrival -> output: p50" in cap.err and "missing packets 0" in cap.err


def _error_line(err: str) -> str:
    """The one error line of stderr (a slow start may add a progress line before it); no traceback."""
    assert "Traceback" not in err
    lines = [s for s in err.splitlines() if s.startswith("imukin: error:")]
    assert len(lines) == 1 and not [s for s in err.splitlines() if s.strip() and s not in lines
                                    and not s.startswith("imukin live: ")], err
    return lines[0]


def test_unresolvable_output_host_is_one_line_before_anything_runs(data, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "x.mot"
    for spec, msg in (("udp://no-such-host.invalid:9001", "cannot resolve host 'no-such-host.invalid'"),
                      ("udp://127.0.0.1:70000", "port 1-65535")):
        argv = ["live", "--source", f"replay:{data / 'orient.sto'}@max", "--model", str(data / "cal.osim"),
                "--out", spec, "--out", str(out)]
        assert main(argv) == 2
        err = _error_line(capsys.readouterr().err)
        assert err.startswith("imukin: error: --out") and msg in err, err
        assert not out.exists()   # nothing ran


def test_lsl_stream_that_never_appears_is_one_line(data, capsys):  # noqa: F811
    from tests.conftest import require
    require("pylsl")
    argv = ["live", "--source", "lsl:imukin-no-such-stream", "--model", str(data / "cal.osim"), "--wait-s", "0.5"]
    assert main(argv) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith("imukin: error: no LSL stream named 'imukin-no-such-stream' appeared within 0.5 s")


def test_udp_port_that_receives_nothing_is_one_line(data, capsys):  # noqa: F811
    argv = ["live", "--source", "udp://127.0.0.1:0", "--model", str(data / "cal.osim"), "--wait-s", "0.4"]
    assert main(argv) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith("imukin: error: no packet arrived from udp://127.0.0.1:0 within 0.4 s"), err
    assert main(argv[:-1] + ["0"]) == 2
    assert "--wait-s 0: must be > 0" in capsys.readouterr().err


# --- Ctrl-C / SIGTERM: a documented way to stop; the summary, the outputs, exit 128 + signal ---------------------

def _live_proc(data, tmp_path, *extra):  # noqa: F811
    """``imukin live`` in its own process on a free UDP port, its frames also sent to a receiver of ours."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    from pathlib import Path
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    src = str(Path(__file__).resolve().parents[2] / "src")
    argv = [sys.executable, "-m", "imukin.cli.main", "live", "--source", f"udp://127.0.0.1:{port}",
            "--model", str(data / "cal.osim"), "--out", str(tmp_path / "live.mot"),
            "--out", f"udp://127.0.0.1:{rx.getsockname()[1]}", "--idle-s", "120", "--wait-s", "120", *extra]
    # a shell's background job inherits SIGINT ignored: the child gets Python's own Ctrl-C handler back
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": src},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, rx, ("127.0.0.1", port)


def _recv_frames(rx, n_frames: int, timeout_s: float) -> list:
    """(time [s], angles) of the angle frames our receiver gets, until ``n_frames`` (or the timeout)."""
    import time
    from imukin.apps import live
    frames, t_end = [], time.monotonic() + timeout_s
    rx.settimeout(0.2)
    while len(frames) < n_frames and time.monotonic() < t_end:
        try:
            p = live.decode(rx.recv(65536))
        except TimeoutError:
            continue
        if p.kind == live.KIND_ANGLES:
            frames.append((p.time_s, p.values))
    return frames


@pytest.mark.parametrize("sig,as_json", [("SIGINT", True), ("SIGTERM", False)])
def test_ctrl_c_stops_cleanly_with_the_summary_and_the_outputs(data, tmp_path, sig, as_json):  # noqa: F811
    import signal
    import socket
    import time
    from imukin.apps import live
    from imukin.io import read_sto
    rate, packets = live.table_packets(read_sto(data / "orient.sto"))
    n = 60
    proc, rx, addr = _live_proc(data, tmp_path, *(["--json"] if as_json else []))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # the announcement until the stream has started (our receiver gets live's own announcement), then
        # n samples at the stream's rate, and the signal once their n frames are out
        t_end = time.monotonic() + 180
        rx.settimeout(0.2)
        while time.monotonic() < t_end:
            tx.sendto(packets[0], addr)
            try:
                if live.decode(rx.recv(65536)).kind == live.KIND_NAMES:
                    break
            except TimeoutError:
                pass
        else:
            raise AssertionError("imukin live never started streaming: " + proc.communicate(timeout=30)[1])
        for k in range(n):
            tx.sendto(packets[1 + k], addr)
            time.sleep(1.0 / rate)
        frames = _recv_frames(rx, n, 60)
        assert len(frames) == n
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=60)
    finally:
        tx.close()
        rx.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + getattr(signal, sig), err        # 130 / 143, as every other command
    assert "Traceback" not in err
    if as_json:
        rep = json.loads(out)                                          # stdout holds only the JSON summary
        assert rep["interrupted"] == sig and rep["frames"] == n and rep["packets"] >= n
        assert rep["missing"] == 0 and 0 < rep["latency_p50_ms"] <= rep["latency_p99_ms"]
        assert f"stopped by {sig} (Ctrl-C)" in err
    else:
        assert f"stopped by {sig}: the outputs hold every frame up to then" in out
        assert f"{n} frames from" in out and "latency arrival -> output: p50" in out
    # the .mot is complete: the frames sent out, and the batch pipeline's angles on the same samples
    mot = read_mot(tmp_path / "live.mot")
    batch = read_mot(data / "batch_orient.mot")
    assert mot.values.shape[0] == n
    np.testing.assert_allclose(mot.time_s, [t for t, _ in frames], atol=1e-9, rtol=0)
    np.testing.assert_allclose(mot.values, batch.values[:n], atol=TOL_DEG, rtol=0)
    np.testing.assert_allclose(np.array([v for _, v in frames]), batch.values[:n], atol=1e-3, rtol=0)  # float32


def test_ctrl_c_before_the_stream_starts_writes_nothing(data, tmp_path):  # noqa: F811
    import signal
    import time
    proc, rx, _ = _live_proc(data, tmp_path, "--json")
    try:
        time.sleep(2.0)     # loading, warming up or waiting: no stream has started
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        rx.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and out == "" and "Traceback" not in err, err
    assert "interrupted (SIGINT)" in err and not (tmp_path / "live.mot").exists()
