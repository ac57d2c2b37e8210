"""``imukin live`` from the command line: a replay to a .mot, the refusal to clobber, one-line errors."""

from __future__ import annotations

import json

import numpy as np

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
    assert "exists" in capsys.readouterr().err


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
