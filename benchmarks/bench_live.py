"""``imukin live`` end-to-end latency and sustainable rate: 8 IMUs at 100 Hz over loopback UDP.

Usage: PYTHONPATH=src .venv/bin/python benchmarks/bench_live.py [--walk-s S] [--json]

Simulates a subject (8 IMUs, mems-industrial noise, 2 s still then --walk-s of walking at 100 Hz), fuses and
calibrates it as ``imukin demo`` does, then:

1. sends the raw acc/gyr/mag samples as imukin live packets over loopback UDP at 1x real time from a thread
   to ``run_live("udp://127.0.0.1:0")`` (online VQF 9D per sensor -> data rotation -> streaming IK -> a .mot),
   and reports the latency per frame from the packet's arrival to the output (p50 / p99 / max) and the frames
   dropped (samples sent - frames out);
2. the same with orientation packets (no fusion);
3. the sustainable rate: ``replay:FILE@max`` (no pacing, same decoder and pipeline) - frames per second of
   wall time over the 100 Hz of the data = how many times real time one process keeps up.

Targets (issue 14): p99 <= 5 ms, no frame dropped at 1x.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import threading
from pathlib import Path



def make_data(d: Path, walk_s: float):
    from imukin.io import ImuTable, SensorData, write_csv, write_sto
    from imukin.io.files import atomic_write_text
    from imukin.simulate import GaitParams, SimulationSettings, lower_limb_osim, simulate_imu, trial
    from imukin.workflow import fuse_table, native_calibrate
    atomic_write_text(d / "true.osim", lower_limb_osim(1.75, 75.0, imus=True))
    atomic_write_text(d / "model.osim", lower_limb_osim(1.75, 75.0, imus=False))
    motion = trial(static_s=2.0, walk_s=walk_s, rate_hz=100.0, params=GaitParams(seed=1))
    m = simulate_imu(d / "true.osim", motion, settings=SimulationSettings(noise="mems-industrial", seed=1,
                                                                         mounting_rotation_sd_deg=0.0)).measured
    raw = ImuTable(m.time_s, m.rate_hz, {n: SensorData(quat=None, acc_m_s2=s.acc_m_s2, gyr_rad_s=s.gyr_rad_s,
                                                        mag=s.mag, mag_unit=s.mag_unit) for n, s in m.sensors.items()},
                   {})
    write_csv(raw, d / "raw.csv")
    fused, _ = fuse_table(raw, "vqf")
    write_sto(fused, d / "orient.sto")
    native_calibrate(d / "model.osim", d / "orient.sto", d / "cal.osim", base_imu="pelvis_imu", base_heading="z",
                     sensor_to_opensim_deg=(-90.0, 0.0, 0.0), static_window_s=(0.0, 1.6), refine=False,
                     refine_mountings_mode="none")


def udp_run(d: Path, table, out: Path):
    from imukin.apps import live
    rate, packets = live.table_packets(table)
    ready, box = threading.Event(), {}

    def target():
        box["r"] = live.run_live("udp://127.0.0.1:0", d / "cal.osim", out=[str(out)],
                                 on_ready=lambda a: (box.update(a=a), ready.set()),
                                 settings=live.LiveSettings(idle_s=5.0))

    th = threading.Thread(target=target)
    th.start()
    ready.wait(120)
    live.send_packets(packets, box["a"], rate, speed=1.0)
    th.join()
    stats, _ = box["r"]
    return stats, len(packets) - 2


def summary(stats, sent):
    return {"frames_sent": sent, "frames_out": stats.frames, "dropped": sent - stats.frames,
            "missing": stats.missing, "late": stats.late, "malformed": stats.malformed,
            "p50_ms": round(stats.percentile_ms(50), 3), "p99_ms": round(stats.percentile_ms(99), 3),
            "max_ms": round(stats.percentile_ms(100), 3)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walk-s", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from imukin.apps import live
    from imukin.io import read_csv, read_sto
    res = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}",
           "imus": 8, "rate_hz": 100.0}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        make_data(d, a.walk_s)
        st, sent = udp_run(d, read_csv(d / "raw.csv"), d / "raw_live.mot")
        res["udp_1x_raw_vqf9d"] = summary(st, sent)
        st, sent = udp_run(d, read_sto(d / "orient.sto"), d / "q_live.mot")
        res["udp_1x_orientations"] = summary(st, sent)
        for name, f in (("raw_vqf9d", "raw.csv"), ("orientations", "orient.sto")):
            st, _ = live.run_live(f"replay:{d / f}@max", d / "cal.osim", out=[])
            res[f"sustainable_{name}_x_real_time"] = round(st.frames / st.wall_s / 100.0, 1)
    res["load_after"] = round(os.getloadavg()[0], 1)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main()
