"""Compile imukin's numba kernels into numba's cache ahead of first use: ``python -m imukin.apps.precompile``.

numba compiles a kernel the first time it runs and caches it (``__pycache__`` beside the sources, or the user's
cache folder when those are read-only, or ``NUMBA_CACHE_DIR``), so the first ``imukin ik`` or ``imukin fuse``
after an install pays the compilation (docs/benchmarks.md, "First use"). Running this once after
``pip install`` (``make install`` does) moves that cost to install time. It solves two frames on imukin's
built-in model and filters one second of synthetic data with each numba filter: the same kernels, with the same
argument types, as the commands use.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["precompile"]


def precompile(fusion_methods=("imukin", "madgwick", "mahony", "ekf", "complementary", "strapdown"),
               log=None) -> dict[str, float]:
    """Compile (or load from the cache) the IK kernels and the numba fusion filters; seconds per part."""
    from imukin.ik import OrientationIK
    from imukin.model import load_osim
    from imukin.simulate.builtin import write_lower_limb_osim
    times = {}
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        model = load_osim(write_lower_limb_osim(Path(d) / "m.osim"))
    sensors = [f for f in (b + "_imu" for b in model.bodies) if model.has_frame(f)]
    ik = OrientationIK(model, sensors)
    R = np.broadcast_to(np.eye(3), (2, len(sensors), 3, 3)).copy()
    ik.solve(np.array([0.0, 0.01]), R)  # batch kernel
    ik.streaming().update(np.tile([1.0, 0.0, 0.0, 0.0], (len(sensors), 1)))  # streaming kernel
    times["ik"] = time.perf_counter() - t
    if log:
        log(f"IK kernels: {times['ik']:.1f} s")
    t = time.perf_counter()
    _marker_ik(model)
    times["marker_ik"] = time.perf_counter() - t
    if log:
        log(f"marker IK kernels: {times['marker_ik']:.1f} s")
    t = time.perf_counter()
    from imukin.apps.live import LiveRunner   # imukin live's per-frame kernel, run by its warm-up
    with tempfile.TemporaryDirectory() as d:
        LiveRunner(write_lower_limb_osim(Path(d) / "m.osim")).warm_up()
    times["live"] = time.perf_counter() - t
    if log:
        log(f"live kernels: {times['live']:.1f} s")
    from imukin.fusion import fuse
    rng = np.random.default_rng(0)
    gyr = rng.normal(0.0, 0.1, (100, 3))
    acc = rng.normal(0.0, 0.1, (100, 3)) + (0.0, 0.0, 9.81)
    mag = rng.normal(0.0, 0.5, (100, 3)) + (20.0, 0.0, -40.0)
    for m in fusion_methods:
        t = time.perf_counter()
        fuse(gyr, acc, mag, rate_hz=100.0, method=m)
        fuse(gyr, acc, None, rate_hz=100.0, method=m)
        times[m] = time.perf_counter() - t
        if log:
            log(f"fusion {m}: {times[m]:.1f} s")
    return times


def _marker_ik(model) -> None:
    """Two frames of marker IK (batch, both constraint modes, and streaming) on four markers per body."""
    from imukin.ik.markers import MarkerIK, MarkerIKSettings
    from imukin.model import Marker
    offsets = np.array([[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.05], [0.03, -0.04, 0.02]])
    markers = [Marker(f"{b}_{k}", f"/bodyset/{b}", o) for b in model.bodies for k, o in enumerate(offsets)]
    mm = model.with_markers(markers)
    names = mm.marker_names
    pos = mm.marker_positions(np.repeat(mm.default_q[None], 2, axis=0))
    for cw in (np.inf, 10.0):
        ik = MarkerIK(mm, {n: 1.0 for n in names}, settings=MarkerIKSettings(constraint_weight=cw))
        ik.solve(np.array([0.0, 0.01]), pos, names)
    ik.streaming(marker_names=names).update(pos[0])


def main() -> int:
    t = time.perf_counter()
    precompile(log=lambda s: print(s, file=sys.stderr, flush=True))
    print(f"imukin's numba kernels compiled and cached in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
