"""``imukin live``: the command-line side of :mod:`imukin.apps.live` (docs/live.md).

:func:`add_parser` registers the command on the main parser; :func:`run` runs it and returns the summary lines
(or the JSON with ``--json``).
"""

from __future__ import annotations

import json

__all__ = ["add_parser", "run"]


def add_parser(sub, overwrite_help: str, json_help: str) -> None:
    c = sub.add_parser("live", help="real time: streamed IMU samples -> fusion -> IK (-> prediction) -> joint "
                                    "angles per frame (UDP, LSL or a .mot)")
    c.add_argument("--source", required=True, metavar="SRC",
                   help="udp://HOST:PORT (imukin's packet format, docs/live.md), lsl:STREAM (Lab Streaming Layer) "
                        "or replay:FILE[@RATE] (any IMU file imukin reads, at RATE times real time; @max: unpaced)")
    c.add_argument("--model", required=True, metavar="CAL.osim",
                   help="model calibrated by imukin calibrate (its <body>_imu frames and data rotation)")
    c.add_argument("--predict", metavar="MODEL_DIR", help="a predictor saved by imukin predict train: predicted "
                                                          "angles are appended to every frame (default: none)")
    c.add_argument("--out", action="append", default=[], metavar="DEST",
                   help="udp://HOST:PORT, lsl:NAME or FILE.mot (written atomically at the end); repeatable "
                        "(default: none, the summary only)")
    c.add_argument("--input", default="auto", choices=["auto", "raw", "orientation"],
                   help="replay: send the file's orientations, or its raw acc/gyr(/mag) to fuse online "
                        "(auto: orientations when every sensor has them; default: %(default)s)")
    c.add_argument("--fusion", default="vqf", metavar="METHOD",
                   help="online fusion method for raw input (imukin fuse --method; default: %(default)s)")
    c.add_argument("--duration", type=float, metavar="S", help="stop after this long [s] (default: at the end packet, "
                                                                  "after --idle-s without data, or Ctrl-C)")
    c.add_argument("--idle-s", type=float, default=2.0, metavar="S",
                   help="stop when no packet arrived for this long [s] once data flowed (default: %(default)s)")
    c.add_argument("--wait-s", type=float, default=10.0, metavar="S",
                   help="give up (error, exit 2) when the source shows nothing for this long [s]: an lsl: stream "
                        "that does not appear, a udp:// port that receives no packet; 'inf': wait for ever "
                        "(default: %(default)s)")
    c.add_argument("--json", action="store_true", help=json_help)
    c.add_argument("--overwrite", action="store_true", help=overwrite_help)
    c.set_defaults(func=run)


def _num(v: float):
    """JSON has no NaN: None (no frame to measure)."""
    return None if v != v else v


def run(a) -> list[str]:
    import sys
    from imukin.apps.live import LiveSettings, run_live
    from imukin.errors import ConfigError
    if a.duration is not None and not a.duration > 0:
        raise ConfigError(f"--duration {a.duration:g}: must be > 0 seconds")
    if not a.idle_s > 0:
        raise ConfigError(f"--idle-s {a.idle_s:g}: must be > 0 seconds")
    if not a.wait_s > 0:
        raise ConfigError(f"--wait-s {a.wait_s:g}: must be > 0 seconds (or inf)")
    settings = LiveSettings(fusion_method=a.fusion, idle_s=a.idle_s, duration_s=a.duration, wait_s=a.wait_s)
    stats, lines = run_live(a.source, a.model, out=a.out, predict=a.predict, settings=settings,
                            overwrite=a.overwrite, input_kind=a.input, progress=getattr(a, "progress", None))
    if stats.interrupted:
        # stopped by Ctrl-C / SIGTERM: the summary and the outputs are complete, and the status says it was
        # interrupted (128 + the signal's number, as every other command: 130 for Ctrl-C, 143 for SIGTERM)
        import signal
        a.exit_code = 128 + int(signal.Signals[stats.interrupted])
    if a.json:
        for line in lines:
            print(line, file=sys.stderr)
        return [json.dumps({"interrupted": stats.interrupted or None,
                            "frames": stats.frames, "packets": stats.packets, "missing": stats.missing,
                            "late": stats.late, "malformed": stats.malformed, "unannounced": stats.unannounced,
                            "unsolved": stats.unsolved, "errors": stats.errors, "output_errors": stats.output_errors,
                            "dropouts": stats.dropouts,
                            "latency_p50_ms": _num(stats.percentile_ms(50)),
                            "latency_p99_ms": _num(stats.percentile_ms(99)),
                            "latency_max_ms": _num(stats.percentile_ms(100)),
                            "stages_p50_p99_ms": {k: [_num(v) for v in pq]
                                                  for k, pq in stats.stage_percentiles_ms().items()},
                            "x_real_time": _num(stats.x_real_time),
                            "wall_s": stats.wall_s, "stream_s": stats.stream_s, "outputs": list(a.out)})]
    return lines
