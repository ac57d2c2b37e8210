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
