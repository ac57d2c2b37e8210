"""The examples in README.md and docs/*.md run as written, so they cannot rot.

Every fenced block states its kind: ```python blocks are executed (in a fresh process, in a temporary folder
holding a copy of the OpenSense example: IMUData/, myIMUMappings.xml, Rajagopal_2015.osim, the setup files and
OpenSim's orientations table); ```toml blocks go through imukin's config checker; ```sh blocks are not run (they
need a shell and the user's files), but every `imukin ...` command and --option in them must exist in the CLI;
```text blocks are layouts and output, checked by nothing. A block without a kind fails the test.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import EXAMPLE, ORIENT, need

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
KINDS = {"python", "sh", "text", "toml"}
FENCE = re.compile(r"^```(\S*)[^\n]*\n(.*?)^```\s*$", re.S | re.M)


def blocks(kind: str | None = None):
    """[(file, line, kind, code)] of every fenced block in the docs."""
    out = []
    for f in DOCS:
        text = f.read_text()
        for m in FENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            if kind is None or m.group(1) == kind:
                out.append((f, line, m.group(1), m.group(2)))
    return out


def _id(b):
    return f"{b[0].relative_to(ROOT)}:{b[1]}"


def test_every_block_says_what_it_is():
    bad = [f"{_id(b)}: ```{b[2]}" for b in blocks() if b[2] not in KINDS]
    assert blocks("python"), "no python examples found: the fence pattern is broken"
    assert not bad, f"fenced blocks must be one of {sorted(KINDS)} (```text for layouts and output):\n" + "\n".join(bad)


@pytest.fixture
def example_folder(tmp_path):
    """A writable copy of the OpenSense example, as a user would run the examples from."""
    need(EXAMPLE)
    for f in need(EXAMPLE).iterdir():
        (shutil.copytree if f.is_dir() else shutil.copy)(f, tmp_path / f.name)
    shutil.copy(need(ORIENT), tmp_path / ORIENT.name)
    for f in tmp_path.rglob("*"):
        f.chmod(0o755 if f.is_dir() else 0o644)
    return tmp_path


@pytest.mark.parametrize("block", blocks("python"), ids=_id)
def test_python_block_runs(block, example_folder):
    path, line, _, code = block
    script = example_folder / "example.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
           "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", str(script)], cwd=example_folder,
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{_id(block)} fails as written:\n{r.stderr[-3000:]}"


def test_readme_example_writes_the_motion_and_names_sensors_by_model_frame(example_folder):
    """The README example's output is the OpenSense example's IK: a .mot over the whole trial."""
    (readme,) = [b for b in blocks("python") if b[0].name == "README.md"][:1]
    (example_folder / "example.py").write_text(readme[3] + "\nprint('SENSORS', ' '.join(table.names))\n"
                                               "print('FRAMES', result.q.shape[0])\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "example.py"], cwd=example_folder, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    names = re.search(r"^SENSORS (.*)$", r.stdout, re.M).group(1).split()
    assert sorted(names) == sorted(["pelvis_imu", "torso_imu", "femur_r_imu", "tibia_r_imu", "calcn_r_imu",
                                    "femur_l_imu", "tibia_l_imu", "calcn_l_imu"])
    assert int(re.search(r"^FRAMES (\d+)$", r.stdout, re.M).group(1)) == 2432
    from imukin.io import read_mot
    mot = read_mot(example_folder / "ik.mot")
    assert mot.values.shape[0] == 2432 and "knee_angle_r" in mot.labels


@pytest.mark.parametrize("block", blocks("toml"), ids=_id)
def test_toml_block_is_a_valid_config(block, tmp_path):
    from imukin.config import load_config
    from imukin.errors import ConfigError
    cfg = tmp_path / "run.toml"
    cfg.write_text(block[3])
    if "[study]" not in block[3]:
        load_config(cfg)   # unknown sections/keys or bad values raise ConfigError
        return
    # an `imukin batch` study (docs/batch.md): its files are not here, so the only problems may be missing files
    from imukin.apps.batch import load_study
    with pytest.raises(ConfigError) as ei:
        load_study(cfg)
    problems = str(ei.value).split("\n  - ")[1:]
    assert problems and all("not found" in p or "neither one of its trials" in p for p in problems), problems


def _cli_lines():
    out = []
    for b in blocks("sh"):
        for k, ln in enumerate(b[3].splitlines()):
            code = ln.split("#", 1)[0].strip()
            if code.startswith("imukin "):
                out.append((f"{_id(b)}+{k}", code))
    return out


@pytest.mark.parametrize("where,line", _cli_lines(), ids=[w for w, _ in _cli_lines()])
def test_sh_block_commands_exist(where, line):
    """Shell lines are not run, but `imukin CMD [SUB]` and every --option in them must exist."""
    import argparse
    from imukin.cli.main import build_parser
    parser = build_parser()
    words = line.split()[1:]
    i = 0
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or i >= len(words) or words[i] == "...":
            break
        assert words[i] in subs[0].choices, f"{where}: no command '{words[i]}' in `{line}`"
        parser = subs[0].choices[words[i]]
        i += 1
    known = set(parser._option_string_actions)
    for w in words:
        for opt in re.findall(r"(?<![\w-])(--?[a-zA-Z][\w-]*)", w):
            assert opt in known, f"{where}: `{line}` uses {opt}, which `imukin {' '.join(words[:i])}` does not take"
