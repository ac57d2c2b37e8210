"""Outputs: the umask's file mode, every output checked before the first is written, interrupted commands
(SIGINT, SIGTERM) leave no partial or temporary file and say what they finished, and `imukin run` resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import require

from imukin.errors import InputError
from imukin.io.files import atomic_write, atomic_write_text, check_outputs, output_group, track_outputs

ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}


def cli(*args, cwd=None):
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", *map(str, args)], capture_output=True, text=True,
                       cwd=cwd, env=ENV)
    return p.returncode, p.stdout, p.stderr


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden and temporary ones included) -> its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def no_temporaries(folder: Path) -> list[str]:
    return [str(p) for p in folder.rglob("*") if p.name.startswith(".") or p.name.endswith(".tmp")
            or ".tmp." in p.name]


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    """A small simulated trial: built-in model (with and without IMU frames), orientations .sto, Xsens export."""
    from imukin.simulate import lower_limb_osim
    from imukin.simulate.cli_simulate import run_simulate
    from imukin.simulate.gait import trial as gait_trial
    d = tmp_path_factory.mktemp("trial")
    (d / "truth.osim").write_text(lower_limb_osim(imus=True))
    (d / "model.osim").write_text(lower_limb_osim(imus=False))
    run_simulate("builtin", gait_trial(1.0, 2.0, 100.0), None, d / "sim", formats=("sto", "xsens", "apdm"))
    return d


# --- file mode: the user's umask, not the temporary file's 0600 ---------------------------------------------

@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_outputs_get_the_umask_mode(tmp_path, mask):
    old = os.umask(mask)
    try:
        p = atomic_write_text(tmp_path / "new" / "a.txt", "x\n")
        b = atomic_write(tmp_path / "b.npz", lambda t: np.savez(t, a=np.arange(3)))
        with output_group():
            g = atomic_write_text(tmp_path / "g.txt", "g\n")
    finally:
        os.umask(old)
    for f in (p, b, g):
        assert f.stat().st_mode & 0o777 == 0o666 & ~mask, (f, oct(f.stat().st_mode))
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o777 & ~mask


def test_cli_outputs_readable_by_the_group_under_umask_002(trial, tmp_path):
    code = subprocess.run(["sh", "-c", f'umask 002 && exec "{sys.executable}" -m imukin.cli.main ik --model '
                           f'"{trial / "truth.osim"}" --orientations "{trial / "sim" / "orientations.sto"}" '
                           f'-o "{tmp_path / "out" / "ik.mot"}"'], env=ENV, capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    for f in (tmp_path / "out").iterdir():
        assert f.stat().st_mode & 0o777 == 0o664, f
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o775


# --- refusal before anything is written ----------------------------------------------------------------------

def test_check_outputs_names_every_clash(tmp_path):
    for n in ("a", "c"):
        (tmp_path / n).write_text(n)
    with pytest.raises(InputError, match="exists already") as e:
        check_outputs([tmp_path / "a", tmp_path / "b", tmp_path / "c"])
    assert str(tmp_path / "a") in str(e.value) and str(tmp_path / "c") in str(e.value)
    assert str(tmp_path / "b") not in str(e.value) and "--overwrite" in str(e.value)


def test_group_writes_all_or_none(tmp_path):
    with pytest.raises(RuntimeError):
        with output_group():
            atomic_write_text(tmp_path / "a.txt", "a")
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []
    with track_outputs() as log, output_group():
        atomic_write_text(tmp_path / "a.txt", "a")
        assert not (tmp_path / "a.txt").exists()  # staged until the group ends
        atomic_write_text(tmp_path / "b.txt", "b")
    assert snapshot(tmp_path) == {"a.txt": b"a", "b.txt": b"b"} and len(log.written) == 2


def test_group_does_not_stage_another_threads_writes(tmp_path):
    import threading
    with output_group():
        t = threading.Thread(target=atomic_write_text, args=(tmp_path / "other.txt", "o"))
        t.start()
        t.join()
        assert (tmp_path / "other.txt").read_text() == "o"


def test_ik_refuses_when_only_the_errors_file_exists(trial, tmp_path):
    out = tmp_path / "ik.mot"
    err = tmp_path / "ik_orientationErrors.sto"
    err.write_text("mine\n")
    code, _, e = cli("ik", "--model", trial / "truth.osim", "--orientations", trial / "sim" / "orientations.sto",
                     "-o", out)
    assert code == 2 and str(err) in e and "--overwrite" in e and "Traceback" not in e
    assert not out.exists() and err.read_text() == "mine\n" and no_temporaries(tmp_path) == []


def test_opensense_ik_refuses_when_only_the_errors_file_exists(example_dir):
    from imukin.cli.main import main
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml")]) == 0
    res = example_dir / "IKResults"
    res.mkdir()
    err = res / "ik_MT_012005D6_009-001_orientations_orientationErrors.sto"
    err.write_text("mine\n")
    code, _, e = cli("opensense", "ik", example_dir / "myIMUIK_Setup.xml", "--solver", "exact")
    assert code == 2 and err.name in e and "--results-dir" in e
    assert sorted(p.name for p in res.iterdir()) == [err.name] and err.read_text() == "mine\n"


def test_opensense_ik_interrupted_keeps_the_previous_outputs(example_dir):
    from imukin.cli.main import main
    assert main(["opensense", "calibrate", str(example_dir / "myIMUPlacer_Setup.xml")]) == 0
    args = ("opensense", "ik", example_dir / "myIMUIK_Setup.xml", "--solver", "exact")
    assert cli(*args)[0] == 0
    res = example_dir / "IKResults"
    before = snapshot(res)
    code, _, e = interrupt_mid_write("SIGTERM", 2, *args, "--overwrite")
    assert code == 143 and "Traceback" not in e and "not written" in e and "_orientationErrors.sto" in e
    assert snapshot(res) == before


def test_simulate_refuses_when_one_of_its_files_exists(trial, tmp_path):
    (tmp_path / "magnetic_field.sto").write_text("mine\n")
    code, _, e = cli("simulate", "--model", "builtin", "--motion", "walking", "-o",
                     tmp_path, "--formats", "sto,apdm")
    assert code == 2 and "magnetic_field.sto" in e
    assert snapshot(tmp_path) == {"magnetic_field.sto": b"mine\n"}


def test_fuse_and_calibrate_refuse_before_working(trial, tmp_path):
    (tmp_path / "o.sto").write_text("mine\n")
    (tmp_path / "c.osim").write_text("mine\n")
    code, _, e = cli("fuse", trial / "sim", "-o", tmp_path / "o.sto")
    assert code == 2 and "o.sto" in e
    code, _, e = cli("calibrate", "--model", trial / "model.osim", "--orientations",
                     trial / "sim" / "orientations.sto", "-o", tmp_path / "c.osim")
    assert code == 2 and "c.osim" in e
    assert snapshot(tmp_path) == {"o.sto": b"mine\n", "c.osim": b"mine\n"}


# --- interruption: a real SIGINT / SIGTERM in the middle of writing an output ---------------------------------

# Runs the real CLI; while the k-th output is being written (half of it on disk) the process signals itself,
# the worst moment for a partial file.
_SIGNAL_MID_WRITE = textwrap.dedent("""
    import os, signal, sys, tempfile
    import imukin.io.files as f
    sig, k, argv = getattr(signal, sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
    signal.signal(signal.SIGINT, signal.default_int_handler)  # a shell's background job inherits SIGINT ignored
    made, count = [], [0]
    real_mkstemp, real_umask = tempfile.mkstemp, f.current_umask
    def mkstemp(*a, **kw):
        fd, p = real_mkstemp(*a, **kw)
        made.append(p)
        return fd, p
    def current_umask():  # atomic_write calls it once the temporary file is written, before the rename
        count[0] += 1
        if count[0] == k:
            data = open(made[-1], 'rb').read()
            open(made[-1], 'wb').write(data[: len(data) // 2])
            os.kill(os.getpid(), sig)
            for _ in range(10 ** 6):  # the handler runs between bytecodes
                pass
            raise SystemExit('signal not delivered')
        return real_umask()
    tempfile.mkstemp, f.current_umask = mkstemp, current_umask
    from imukin.cli.main import main
    sys.exit(main(argv))
""")


def interrupt_mid_write(sig: str, k: int, *args):
    p = subprocess.run([sys.executable, "-c", _SIGNAL_MID_WRITE, sig, str(k), *map(str, args)],
                       capture_output=True, text=True, env=ENV)
    return p.returncode, p.stdout, p.stderr


@pytest.mark.parametrize("sig,status", [("SIGINT", 130), ("SIGTERM", 143)])
@pytest.mark.parametrize("k", [1, 2])
def test_ik_interrupted_keeps_the_previous_outputs(trial, tmp_path, sig, status, k):
    out = tmp_path / "ik.mot"
    args = ("ik", "--model", trial / "truth.osim", "--orientations", trial / "sim" / "orientations.sto", "-o", out)
    assert cli(*args)[0] == 0
    before = snapshot(tmp_path)
    code, so, e = interrupt_mid_write(sig, k, *args, "--time", 0.5, 2.5, "--overwrite")
    assert code == status, e
    assert "Traceback" not in e and f"interrupted ({sig})" in e
    assert "not written" in e and "ik.mot" in e and "ik_orientationErrors.sto" in e
    assert snapshot(tmp_path) == before  # both previous files byte-identical, no temporary file left


def test_ik_interrupted_first_run_leaves_nothing(trial, tmp_path):
    out = tmp_path / "r" / "ik.mot"
    code, _, e = interrupt_mid_write("SIGTERM", 1, "ik", "--model", trial / "truth.osim", "--orientations",
                                     trial / "sim" / "orientations.sto", "-o", out)
    assert code == 143 and "no output was written" in e and "Traceback" not in e
    assert snapshot(tmp_path) == {}


@pytest.mark.parametrize("sig,status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_simulate_interrupted_writes_all_or_none(trial, tmp_path, sig, status):
    code, _, e = interrupt_mid_write(sig, 3, "simulate", "--model", "builtin", "--motion",
                                     "walking", "-o", tmp_path, "--formats", "sto,xsens")
    assert code == status and "Traceback" not in e and "orientations.sto" in e
    assert snapshot(tmp_path) == {}


def test_fuse_and_calibrate_interrupted(trial, tmp_path):
    (tmp_path / "o.sto").write_text("previous\n")
    code, _, e = interrupt_mid_write("SIGTERM", 1, "fuse", trial / "sim", "-o", tmp_path / "o.sto", "--overwrite")
    assert code == 143 and "o.sto" in e and "Traceback" not in e
    code, _, e = interrupt_mid_write("SIGINT", 1, "calibrate", "--model", trial / "model.osim", "--orientations",
                                     trial / "sim" / "orientations.sto", "-o", tmp_path / "c.osim")
    assert code == 130 and "c.osim" in e
    assert snapshot(tmp_path) == {"o.sto": b"previous\n"}


def test_demo_interrupted_keeps_only_complete_files(tmp_path):
    out = tmp_path / "demo"
    code, _, e = interrupt_mid_write("SIGINT", 3, "demo", "-o", out)  # while writing the first truth .mot
    assert code == 130 and "Traceback" not in e and "interrupted (SIGINT)" in e
    assert "written (complete)" in e and "model.osim" in e
    assert sorted(snapshot(out)) == ["model.osim", "model_with_true_imus.osim"]


@pytest.fixture(scope="module")
def angles(trial, tmp_path_factory):
    """Joint angles (.mot) of the small trial, for the predict commands."""
    d = tmp_path_factory.mktemp("angles")
    code, _, e = cli("ik", "--model", trial / "truth.osim", "--orientations", trial / "sim" / "orientations.sto",
                     "-o", d / "a.mot")
    assert code == 0, e
    return d / "a.mot"


def test_predict_train_checks_both_outputs_and_survives_interruption(angles, tmp_path):
    require("torch")
    out = tmp_path / "m"
    out.mkdir()
    (out / "metadata.json").write_text("mine\n")
    args = ("predict", "train", "--angles", angles, "--max-epochs", 2, "--hidden", 4, "--window-ms", 100, "-o", out)
    code, _, e = cli(*args)
    assert code == 2 and "metadata.json" in e and snapshot(out) == {"metadata.json": b"mine\n"}
    for sig, status in (("SIGTERM", 143), ("SIGINT", 130)):
        code, _, e = interrupt_mid_write(sig, 1, *args, "--overwrite")
        assert code == status and "Traceback" not in e and "model.pt" in e and "not written" in e
        assert snapshot(out) == {"metadata.json": b"mine\n"}


def test_predict_protocol_checks_every_output_first(tmp_path):
    (tmp_path / "fig_4_8.png").write_bytes(b"mine")
    code, _, e = cli("predict", "protocol", "thesis", "--quick", "-o", tmp_path)
    assert code == 2 and "fig_4_8.png" in e and "--overwrite" in e
    assert snapshot(tmp_path) == {"fig_4_8.png": b"mine"}


# --- imukin run: resumable ----------------------------------------------------------------------------------

def _config(trial: Path, tmp_path: Path, method: str = "exact") -> Path:
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[trial]\nmodel = "{trial / "model.osim"}"\norientations = "{trial / "sim" / "orientations.sto"}"'
                   f'\n[calibration]\nstatic_window_s = [0.0, 0.8]\n[ik]\nmethod = "{method}"\n'
                   f'[output]\ndir = "res"\n')
    return cfg


def _stages(out: str) -> dict[str, str]:
    return {ln.split("]")[0][1:]: ln.split("] ", 1)[1] for ln in out.splitlines() if ln.startswith("[")}


def test_run_resumes_after_sigterm(trial, tmp_path):
    cfg = _config(trial, tmp_path)
    res = tmp_path / "res"
    for attempt in range(3):  # the signal must land while IK runs; retried if IK was quicker than the poll
        if attempt:
            (res / "ik_orientations.mot").unlink(missing_ok=True)
        p = subprocess.Popen([sys.executable, "-m", "imukin.cli.main", "run", str(cfg), *(["--overwrite"] * attempt)],
                             env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        t0 = time.time()
        while time.time() - t0 < 300:  # wait until calibration is done and IK has started
            man = res / "imukin-run.json"
            try:
                if json.loads(man.read_text())["stages"].get("ik", {}).get("status") == "started":
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.005)
        else:
            p.kill()
            pytest.fail("run did not reach the IK stage")
        p.send_signal(signal.SIGTERM)
        _, e = p.communicate(timeout=120)
        if p.returncode != 0:
            break
    assert p.returncode == 143 and "Traceback" not in e and "interrupted (SIGTERM)" in e
    assert f"rerun `imukin run {cfg}` to resume" in e and "model_calibrated.osim" in e
    assert no_temporaries(res) == [] and not (res / "ik_orientations.mot").exists()
    cal = (res / "model_calibrated.osim").read_bytes()
    code, so, e = cli("run", cfg)
    assert code == 0, e
    st = _stages(so)
    assert st["calibration"].startswith("skipped") and st["ik"].startswith("interrupted before, redone")
    assert (res / "model_calibrated.osim").read_bytes() == cal and (res / "ik_orientations.mot").exists()


def test_run_skips_and_redoes_what_changed(trial, tmp_path):
    cfg = _config(trial, tmp_path)
    res = tmp_path / "res"
    code, so, e = cli("run", cfg)
    assert code == 0, e
    assert set(_stages(so).values()) == {"not run before"}
    first = snapshot(res)
    code, so, _ = cli("run", cfg)  # nothing changed: everything skipped, nothing rewritten
    assert code == 0 and all(v.startswith("skipped") for v in _stages(so).values())
    assert snapshot(res) == first
    cfg.write_text(cfg.read_text().replace('"exact"', '"euler"'))  # an IK setting changed: only IK is redone
    code, so, _ = cli("run", cfg)
    st = _stages(so)
    assert code == 0 and st["calibration"].startswith("skipped") and st["ik"] == "settings changed, redone"
    assert snapshot(res)["model_calibrated.osim"] == first["model_calibrated.osim"]
    assert snapshot(res)["ik_orientations.mot"] != first["ik_orientations.mot"]
    (res / "ik_orientations_orientationErrors.sto").unlink()  # a deleted output is made again
    code, so, _ = cli("run", cfg)
    assert code == 0 and _stages(so)["ik"].startswith("output missing")
    (res / "ik_orientations.mot").write_text("edited by hand\n")  # an edited output is never replaced silently
    code, _, e = cli("run", cfg)
    assert code == 2 and "ik_orientations.mot" in e and "--overwrite" in e
    assert (res / "ik_orientations.mot").read_text() == "edited by hand\n"
    code, so, _ = cli("run", cfg, "--overwrite")
    assert code == 0 and all(v.startswith("--overwrite") for v in _stages(so).values())


def test_run_refuses_files_it_did_not_write(trial, tmp_path):
    cfg = _config(trial, tmp_path)
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "notes.txt").write_text("unrelated\n")
    (tmp_path / "res" / "ik_orientations_orientationErrors.sto").write_text("mine\n")
    code, _, e = cli("run", cfg)
    assert code == 2 and "ik_orientations_orientationErrors.sto" in e and "--overwrite" in e
    assert snapshot(tmp_path / "res") == {"notes.txt": b"unrelated\n",
                                          "ik_orientations_orientationErrors.sto": b"mine\n"}


def test_run_with_fusion_redoes_every_stage_after_a_changed_input(trial, tmp_path):
    import shutil
    raw = tmp_path / "imu_data.csv"
    shutil.copy(trial / "sim" / "imu_data.csv", raw)
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[trial]\nmodel = "{trial / "model.osim"}"\norientations = "imu_data.csv"\n'
                   '[calibration]\nsensor_to_opensim_deg = [-90, 0, 0]\nstatic_window_s = [0.0, 0.8]\n'
                   '[fusion]\nmethod = "vqf"\n[output]\ndir = "res"\n')
    code, so, e = cli("run", cfg)
    assert code == 0, e
    assert list(_stages(so)) == ["fusion", "calibration", "ik", "report"]
    code, so, _ = cli("run", cfg)
    assert code == 0 and all(v.startswith("skipped") for v in _stages(so).values())
    lines = raw.read_text().splitlines()  # one sample of one channel changed: the whole chain is redone
    cells = lines[100].split(",")
    cells[1] = f"{float(cells[1]) + 0.01:.6f}"
    lines[100] = ",".join(cells)
    raw.write_text("\n".join(lines) + "\n")
    code, so, e = cli("run", cfg)
    st = _stages(so)
    assert code == 0, e
    assert st["fusion"] == "input changed (imu_data.csv), redone"
    assert st["calibration"].startswith("input changed") and st["ik"].startswith("input changed")
