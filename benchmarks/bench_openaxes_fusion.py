"""Which 6D fusion method for ``imukin bench openaxes``: RMSE [deg] of the hinge angle per usable scenario and
fusion method (everything else at the defaults), and the sensitivity to the relative-heading window.

    PYTHONPATH=src python benchmarks/bench_openaxes_fusion.py [DIR]   (DIR default ../shared/data/openaxes)

Evidence for docs/validation.md ("OpenAXES robot arm"); not a timed benchmark.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from imukin.apps.openaxes import OpenAxesSettings, find_scenarios, load_scenario, run_scenario, sync_quality

METHODS = ("imukin-offline", "vqf-offline", "imukin", "vqf", "madgwick", "mahony", "ekf", "complementary")
WINDOWS_S = (0.0, 1.0, 4.0, 16.0)


def main(root: Path) -> None:
    base = OpenAxesSettings()
    scen = []
    for n in find_scenarios(root):
        sc = load_scenario(root, n)
        sy = sync_quality(sc, base)
        if sy.usable:
            scen.append((sc, sy))
    names = [sc.name for sc, _ in scen]
    print("fusion method    " + " ".join(f"{n:>11s}" for n in names) + "        mean")
    for m in METHODS:
        st = replace(base, fusion=m)
        r = [run_scenario(sc, st, sy).stats["rmse_deg"] for sc, sy in scen]
        print(f"{m:<16s} " + " ".join(f"{x:11.3f}" for x in r) + f" {np.mean(r):11.3f}")
    print("\nheading window [s] (fusion " + base.fusion + ")")
    for w in WINDOWS_S:
        st = replace(base, heading_window_s=w)
        r = [run_scenario(sc, st, sy).stats["rmse_deg"] for sc, sy in scen]
        print(f"{w:<16g} " + " ".join(f"{x:11.3f}" for x in r) + f" {np.mean(r):11.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1].parent / "shared" / "data"
         / "openaxes")
