"""Every reader, fed corrupted, truncated, re-encoded and adversarial files, gives a clear error or a sane answer.

Bounded and reproducible for CI: hypothesis with ``derandomize=True``, no example database, a fixed
``max_examples`` per reader (CASES below, 1,510 cases in all, ~30-60 s). The mutations and the oracle are in
harness.py; the long run is ``tests/fuzz/run_fuzz.py`` (docs/robustness.md).
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import SHARED, need
from tests.fuzz import harness as H

#: examples per reader in the suite (the long run does many more)
CASES = {"xsens": 150, "xsens_trial": 80, "xsens_mapping": 80, "apdm": 100, "delsys": 100, "sto": 120,
         "vec3_sto": 80, "mot": 120, "csv": 120, "trc": 100, "inspect": 150, "placer_setup": 80, "ik_setup": 80,
         "osim": 50, "toml": 100}
assert set(CASES) == set(H.TARGETS)


def _settings(n):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None, print_blob=True,
                    suppress_health_check=list(HealthCheck))


def test_real_seeds_present():
    """The corpora start from the real files in ../shared/data (without them only the written seeds run)."""
    need(SHARED)
    for group in ("xsens", "apdm", "sto", "mot", "mapping", "placer", "iksetup", "osim"):
        assert any(not s.name.startswith(("synthetic", "write", "small", "old", "IMU", "imukin", "csv"))
                   for s in H.seeds(group)), group


def _fuzz(name: str, data):
    target = H.TARGETS[name]
    c = H.HypothesisChooser(data)
    seed = c.choice(H.seeds(target.group))
    mutated, ops = H.mutate(seed, c)
    out = H.run_case(target, seed, mutated, timeout_s=20.0)
    assert out.status != "defect", f"{name} [{seed.name}; {'+'.join(ops)}]: {out.detail}\n{H.describe(mutated)}"


@pytest.mark.parametrize("name", sorted(CASES))
def test_reader_survives_mutations(name):
    @_settings(CASES[name])
    @given(st.data())
    def run(data):
        _fuzz(name, data)

    run()


@pytest.mark.parametrize("name", ["xsens", "apdm", "delsys", "sto", "vec3_sto", "mot", "csv", "trc"])
@pytest.mark.parametrize("encoding", ["utf-8-sig", "utf-16", "utf-32", "crlf"])
def test_encoding_variants_read_the_same(name, encoding):
    """A byte-order-marked UTF-8/16/32 copy (or CRLF line ends) of every seed reads as the original."""
    import numpy as np

    target = H.TARGETS[name]
    for seed in H.seeds(target.group):
        text = seed.data.decode("utf-8")
        data = text.replace("\n", "\r\n").encode() if encoding == "crlf" else text.encode(encoding)
        variant = H.Seed(seed.name, seed.suffix, data, seed.kind)
        a = _read(target, seed)
        b = _read(target, variant)
        assert len(a) == len(b)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def _read(target, seed):
    import tempfile
    from pathlib import Path

    from tests.fuzz.harness import _arrays, _quiet_call
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / (target.stem + seed.suffix)
        p.write_bytes(seed.data)
        if target.context:
            target.context(Path(d), p.name)
        return [a for _, a in _arrays(_quiet_call(target.run, p))]
