"""Scaling speed: OpenSim 4.6's ScaleTool and imukin's ``run_scale_setup`` side by side, in one run.

Usage: .venv/bin/python benchmarks/bench_scale.py [--repeats N]
Runs ../shared/data/gait2354/subject01_Setup_Scale.xml (model, marker set and static trial linked into a
temporary folder, outputs written there) with both tools, after one warm-up run each (imports, SciPy,
OpenSim's libraries), and prints the median wall time of each and the largest difference in the scale
factors and in the body masses.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

GAIT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "gait2354"
INPUTS = ("gait2354_simbody.osim", "gait2354_Scale_MarkerSet.xml", "subject01_static.trc")


def folder(root: Path, name: str) -> Path:
    d = root / name
    d.mkdir()
    for n in INPUTS:
        (d / n).symlink_to(GAIT / n)
    (d / "setup.xml").write_text((GAIT / "subject01_Setup_Scale.xml").read_text())
    return d


def masses(path: Path) -> dict[str, float]:
    return {b.get("name"): float(b.findtext("mass")) for b in ET.parse(path).getroot().iter("Body")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    import opensim as osim
    from imukin.calibration.scale import run_scale_setup
    osim.Logger.setLevelString("Error")
    warnings.simplefilter("ignore")
    t_os, t_ik = [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for k in range(a.repeats + 1):
            d = folder(root, f"opensim{k}")
            t = time.perf_counter()
            osim.ScaleTool(str(d / "setup.xml")).run()
            t_os.append(time.perf_counter() - t)
            e = folder(root, f"imukin{k}")
            t = time.perf_counter()
            res = run_scale_setup(e / "setup.xml")
            t_ik.append(time.perf_counter() - t)
        ma, mb = masses(e / "subject01_simbody.osim"), masses(d / "subject01_simbody.osim")
        ref = {s.findtext("segment"): [float(v) for v in s.findtext("scales").split()]
               for s in ET.parse(d / "subject01_scaleSet_applied.xml").getroot().iter("Scale")}
    mo, mi = statistics.median(t_os[1:]), statistics.median(t_ik[1:])
    print(f"OpenSim 4.6 ScaleTool: {mo:.3f} s   imukin run_scale_setup: {mi:.3f} s   ratio {mo / mi:.1f}x "
          f"(median of {a.repeats} after a warm-up)")
    print(f"scale factors vs OpenSim's applied file (6 digits): max {max(abs(float(f'{v:g}') - w) for b, s in ref.items() if b in res.scales for v, w in zip(res.scales[b], s)):.1e}")
    print(f"body masses: max difference {max(abs(ma[b] - mb[b]) for b in mb):.1e} kg")


if __name__ == "__main__":
    main()
