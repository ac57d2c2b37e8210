"""``imukin live``: joint angles (and predicted ones) in real time, one sample at a time (docs/live.md).

Sources: UDP packets in imukin's live format (:func:`encode_names`, :func:`encode_sample`; documented in
docs/live.md), a Lab Streaming Layer stream (pylsl), or ``replay:FILE[@RATE]`` (any file imukin reads, played at
its own rate or RATE times it through the same packet decoder). Each sample: streaming fusion (raw
acc/gyr(/mag), :func:`imukin.fusion.stream`) or orientations as sent -> the calibrated model's data rotation ->
streaming IK (:meth:`imukin.ik.OrientationIK.streaming`) -> optional prediction
(:class:`imukin.predict.streaming.StreamingPredictor`) -> sinks (a .mot written atomically at the end, UDP, LSL).

Missing packets (sequence gaps), late or duplicated packets, malformed packets and per-sensor dropouts are
counted and never stop the loop; a stream whose sensors the model lacks is one :class:`ModelError` naming them.
End-to-end latency is measured per frame from the packet's arrival to the last sink's return.
"""

from __future__ import annotations

import gc
import signal
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from imukin.errors import ConfigError, InputError, ModelError
from imukin.io import MotionTable, write_mot
from imukin.io.files import check_outputs
from imukin.io.opensim_xml import closest
from imukin.model import load_osim, read_calibration_record
from imukin.calibration.placer import world_vertical_rotation

__all__ = ["MAGIC", "VERSION", "KIND_NAMES", "KIND_QUAT", "KIND_RAW6", "KIND_RAW9", "KIND_ANGLES", "KIND_END",
           "HEADER", "Packet", "PacketError", "encode_names", "encode_sample", "encode_end", "decode",
           "table_packets", "send_packets", "lsl_stream_info", "send_lsl", "LiveSettings", "LiveStats", "LiveRunner",
           "run_live", "parse_source", "STAGES"]

MAGIC = b"IMKL"
VERSION = 1
KIND_NAMES, KIND_QUAT, KIND_RAW6, KIND_RAW9, KIND_ANGLES, KIND_END = 0, 1, 2, 3, 4, 5
#: magic, version, kind, count, sequence number, timestamp [s] (little-endian, 20 bytes)
HEADER = struct.Struct("<4sBBHId")
_NVAL = {KIND_QUAT: 4, KIND_RAW6: 6, KIND_RAW9: 9}
#: the record of one sensor in a data packet, per kind (made once: building a structured dtype costs more than
#: decoding the packet)
_REC = {k: np.dtype([("id", "<u2"), ("v", "<f4", (n,))]) for k, n in _NVAL.items()}
#: the per-frame stages timed in :attr:`LiveStats.stage_s`: packet decoding, checks and fusion (raw input) or the
#: quaternion checks, data rotation and IK, prediction, the sinks
STAGES = ("decode", "fusion", "ik", "predict", "output")


class PacketError(ValueError):
    """A packet that is not in imukin's live format (counted as malformed, never raised out of the loop)."""


@dataclass
class Packet:
    """One decoded packet. ``kind``: KIND_*; ``seq``; ``time_s``; for KIND_NAMES ``names`` and ``rate_hz``;
    for data ``ids`` (K,) sensor indices into the announced names and ``values`` (K, 4|6|9) float64."""

    kind: int
    seq: int
    time_s: float
    names: list[str] = field(default_factory=list)
    rate_hz: float = 0.0
    ids: np.ndarray | None = None
    values: np.ndarray | None = None


def encode_names(names, rate_hz: float, kind: int) -> bytes:
    """The announcement: the sensor names (index = id in data packets), the rate and the data kind to follow."""
    body = struct.pack("<dB", float(rate_hz), int(kind)) + "\n".join(names).encode("utf-8")
    return HEADER.pack(MAGIC, VERSION, KIND_NAMES, len(names), 0, 0.0) + body


def encode_sample(kind: int, seq: int, time_s: float, ids, values) -> bytes:
    """One sample of K sensors: ids (K,) and values (K, n) as float32 (quat: w x y z; raw6: gyr [rad/s],
    acc [m/s^2]; raw9: + mag, any unit)."""
    ids = np.asarray(ids, dtype="<u2")
    vals = np.asarray(values, dtype="<f4").reshape(len(ids), _NVAL.get(kind, -1) if kind in _NVAL else -1)
    rec = np.empty(len(ids), dtype=[("id", "<u2"), ("v", "<f4", (vals.shape[1],))])
    rec["id"] = ids
    rec["v"] = vals
    return HEADER.pack(MAGIC, VERSION, kind, len(ids), seq & 0xFFFFFFFF, float(time_s)) + rec.tobytes()


def encode_end(seq: int) -> bytes:
    return HEADER.pack(MAGIC, VERSION, KIND_END, 0, seq & 0xFFFFFFFF, 0.0)


def encode_angles(seq: int, time_s: float, values) -> bytes:
    v = np.asarray(values, dtype="<f4")
    return HEADER.pack(MAGIC, VERSION, KIND_ANGLES, v.size, seq & 0xFFFFFFFF, float(time_s)) + v.tobytes()


def decode(buf: bytes) -> Packet:
    """Parse one packet; :class:`PacketError` when it is not a valid version-1 packet."""
    if len(buf) < HEADER.size:
        raise PacketError(f"{len(buf)} bytes, shorter than the {HEADER.size}-byte header")
    magic, ver, kind, count, seq, t = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise PacketError(f"bad magic {magic!r}")
    if ver != VERSION:
        raise PacketError(f"version {ver}, this imukin reads version {VERSION}")
    body = buf[HEADER.size:]
    if kind == KIND_NAMES:
        if len(body) < 9:
            raise PacketError("names packet without rate and kind")
        rate, dkind = struct.unpack_from("<dB", body)
        try:
            names = body[9:].decode("utf-8").split("\n") if count else []
        except UnicodeDecodeError:
            raise PacketError("names are not UTF-8") from None
        # data announcements need a rate; an output announcement (kind 4, --out udp://) has rate 0
        ok = (dkind in _NVAL and np.isfinite(rate) and rate > 0) or (dkind == KIND_ANGLES and rate == 0)
        if len(names) != count or not ok:
            raise PacketError(f"names packet: {len(names)} names for count {count}, kind {dkind}, rate {rate}")
        return Packet(KIND_NAMES, seq, t, names=names, rate_hz=rate, ids=np.array([dkind]))
    if kind == KIND_END:
        return Packet(KIND_END, seq, t)
    if kind in _NVAL:
        n = _NVAL[kind]
        size = count * (2 + 4 * n)
        if len(body) != size:
            raise PacketError(f"kind {kind} with {count} sensors needs {size} payload bytes, got {len(body)}")
        rec = np.frombuffer(body, dtype=_REC[kind], count=count)
        if not np.isfinite(t):
            raise PacketError("non-finite timestamp")
        return Packet(kind, seq, t, ids=rec["id"].astype(np.int64), values=rec["v"].astype(np.float64))
    if kind == KIND_ANGLES:
        if len(body) != 4 * count:
            raise PacketError(f"angles packet: {len(body)} bytes for {count} values")
        return Packet(kind, seq, t, values=np.frombuffer(body, "<f4", count).astype(np.float64))
    raise PacketError(f"unknown packet kind {kind}")


# ------------------------------------------------------------------------------------------------------
# sources
# ------------------------------------------------------------------------------------------------------
def _table_kind(table, input_kind: str) -> int:
    sensors = list(table.sensors.values())
    raw = all(s.acc_m_s2 is not None and s.gyr_rad_s is not None for s in sensors)
    quat = all(s.quat is not None for s in sensors)
    if input_kind == "orientation" or (input_kind == "auto" and quat):
        if not quat:
            raise InputError("replay: --input orientation, but not every sensor has orientations",
                             path=table.source.get("path"))
        return KIND_QUAT
    if not raw:
        raise InputError("replay: the file has neither orientations for every sensor nor acc+gyr for every sensor",
                         path=table.source.get("path"))
    return KIND_RAW9 if all(s.mag is not None for s in sensors) else KIND_RAW6


def table_packets(table, input_kind: str = "auto") -> tuple[float, list[bytes]]:
    """(rate_hz, packets) of an :class:`~imukin.io.table.ImuTable`: the names packet, one packet per row and
    the end packet. Rows where a sensor has missing values leave that sensor out (a dropout)."""
    kind = _table_kind(table, input_kind)
    names = list(table.names)
    blocks = []
    for s in table.sensors.values():
        if kind == KIND_QUAT:
            blocks.append(s.quat)
        else:
            parts = [s.gyr_rad_s, s.acc_m_s2] + ([s.mag] if kind == KIND_RAW9 else [])
            blocks.append(np.hstack(parts))
    V = np.stack(blocks, axis=1)   # (N, S, n)
    ok = np.all(np.isfinite(V), axis=2)
    ids = np.arange(len(names))
    pk = [encode_names(names, table.rate_hz, kind)]
    for k in range(V.shape[0]):
        pk.append(encode_sample(kind, k, table.time_s[k], ids[ok[k]], V[k][ok[k]]))
    pk.append(encode_end(V.shape[0]))
    return table.rate_hz, pk


def send_packets(packets, address: tuple[str, int], rate_hz: float, speed: float = 1.0, repeat_names: int = 3):
    """Send packets over UDP, data at ``rate_hz * speed`` (speed <= 0: as fast as possible). The names packet
    is sent ``repeat_names`` times (UDP may lose one)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(repeat_names):
            sock.sendto(packets[0], address)
        time.sleep(0.05)
        dt = 1.0 / (rate_hz * speed) if speed > 0 else 0.0
        t0 = time.perf_counter()
        for k, p in enumerate(packets[1:]):
            if dt:
                wait = t0 + k * dt - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            sock.sendto(p, address)
    finally:
        sock.close()


class _ReplaySource:
    """Packets of a file, paced in this process (``speed`` times real time; 0: as fast as possible)."""

    def __init__(self, path, speed: float, input_kind: str, rate_hz=None):
        from imukin.workflow import read_imu
        table = read_imu(path, rate_hz)
        self.rate_hz, self.packets = table_packets(table, input_kind)
        self.speed = speed
        self.k = 0
        self.t0 = None

    def recv(self, timeout_s: float):
        if self.k >= len(self.packets):
            return None
        if self.t0 is None:
            self.t0 = time.perf_counter()
        if self.speed > 0 and self.k > 0:
            wait = self.t0 + (self.k - 1) / (self.rate_hz * self.speed) - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        p = self.packets[self.k]
        self.k += 1
        return p, time.perf_counter()

    def close(self):
        pass


class _UdpSource:
    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"cannot listen on udp://{host}:{port}: {exc.strerror}",
                              hint="choose another port, or stop the program using it") from None
        self.address = self.sock.getsockname()

    def recv(self, timeout_s: float):
        self.sock.settimeout(timeout_s)
        try:
            buf = self.sock.recv(65536)
        except socket.timeout:
            return b""   # nothing within the timeout
        return buf, time.perf_counter()

    def close(self):
        self.sock.close()


_LSL_KINDS = {"quat": KIND_QUAT, "raw6": KIND_RAW6, "raw9": KIND_RAW9}
_LSL_CHANNELS = {KIND_QUAT: ("qw", "qx", "qy", "qz"), KIND_RAW6: ("gx", "gy", "gz", "ax", "ay", "az"),
                 KIND_RAW9: ("gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz")}


def lsl_stream_info(name: str, sensors, rate_hz: float, kind: int):
    """The pylsl.StreamInfo imukin live reads: float32, S*n channels sensor-major labelled ``<sensor>_<ch>``
    (ch: qw qx qy qz | gx gy gz ax ay az [mx my mz]) and ``<imukin_kind>`` quat|raw6|raw9 in the description."""
    import pylsl
    ch = _LSL_CHANNELS[kind]
    info = pylsl.StreamInfo(name, "IMU", len(sensors) * len(ch), float(rate_hz), "float32", f"imukin-{name}")
    info.desc().append_child_value("imukin_kind", {v: k for k, v in _LSL_KINDS.items()}[kind])
    chans = info.desc().append_child("channels")
    for s in sensors:
        for c in ch:
            chans.append_child("channel").append_child_value("label", f"{s}_{c}")
    return info


def send_lsl(outlet, packets, rate_hz: float, speed: float = 1.0):
    """Push the data packets of :func:`table_packets` to a pylsl outlet (made with :func:`lsl_stream_info`) at
    ``rate_hz * speed``; a sensor absent from a packet is sent as NaN (a dropout). Timestamps: LSL's clock at
    the start plus the sample's time (a timestamp of 0 would mean "now" to LSL)."""
    import pylsl
    names = decode(packets[0])
    c0 = pylsl.local_clock()
    dt = 1.0 / (rate_hz * speed) if speed > 0 else 0.0
    t0 = time.perf_counter()
    k = 0
    for buf in packets[1:]:
        p = decode(buf)
        if p.kind == KIND_END:
            break
        row = np.full((len(names.names), p.values.shape[1]), np.nan)
        row[p.ids] = p.values
        if dt:
            wait = t0 + k * dt - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        outlet.push_sample(row.reshape(-1).tolist(), c0 + p.time_s)
        k += 1


class _LslSource:
    """An LSL stream as :func:`lsl_stream_info` describes it (docs/live.md). Times are the stream's timestamps
    relative to the first sample; LSL is lossless, so only dropouts (NaN channels) can occur."""

    def __init__(self, name: str, timeout_s: float = 10.0):
        import pylsl
        if not name:
            raise ConfigError("--source lsl: names no stream", hint="write lsl:STREAM_NAME")
        found = pylsl.resolve_byprop("name", name, timeout=min(timeout_s, pylsl.FOREVER))
        if not found:
            raise ConfigError(f"no LSL stream named {name!r} appeared within {timeout_s:g} s",
                              hint="start the sender first, check the name with an LSL browser, or wait longer "
                                   "(--wait-s)")
        self.inlet = pylsl.StreamInlet(found[0], max_buflen=60)
        full = self.inlet.info(timeout=timeout_s)
        n_ch = full.channel_count()
        labels = []
        ch = full.desc().child("channels").child("channel")
        for _ in range(n_ch):
            labels.append(ch.child_value("label"))
            ch = ch.next_sibling()
        kind_name = full.desc().child_value("imukin_kind")
        if kind_name not in _LSL_KINDS:
            raise InputError(f"LSL stream {name!r}: imukin_kind {kind_name!r} is not one of quat, raw6, raw9",
                             hint="describe the stream as imukin.apps.live.lsl_stream_info does (docs/live.md)")
        self.kind = _LSL_KINDS[kind_name]
        n = len(_LSL_CHANNELS[self.kind])
        if n_ch % n or len(labels) != n_ch or not all("_" in lab for lab in labels):
            raise InputError(f"LSL stream {name!r}: {n_ch} channels labelled {labels[:3]}... do not make "
                             f"<sensor>_<channel> groups of {n} ({kind_name})")
        self.names = [lab.rsplit("_", 1)[0] for lab in labels[::n]]
        self.n = n
        self.rate_hz = full.nominal_srate()
        if not self.rate_hz > 0:
            raise InputError(f"LSL stream {name!r} has no nominal rate (irregular); imukin live needs one")
        self.sent_names = False
        self.seq = 0
        self.t0 = None

    def recv(self, timeout_s: float):
        if not self.sent_names:
            self.sent_names = True
            return encode_names(self.names, self.rate_hz, self.kind), time.perf_counter()
        sample, ts = self.inlet.pull_sample(timeout=timeout_s)
        if sample is None:
            return b""
        arrival = time.perf_counter()
        if self.t0 is None:
            self.t0 = ts
        v = np.asarray(sample, float).reshape(-1, self.n)
        ok = np.all(np.isfinite(v), axis=1)
        p = encode_sample(self.kind, self.seq, ts - self.t0, np.flatnonzero(ok), v[ok])
        self.seq += 1
        return p, arrival

    def close(self):
        self.inlet.close_stream()


def parse_source(spec: str, *, input_kind: str = "auto", rate_hz=None, wait_s: float = 10.0):
    """``udp://HOST:PORT``, ``lsl:NAME`` or ``replay:FILE[@RATE]`` (RATE: times real time, ``max``: unpaced).
    wait_s: how long an LSL stream may take to appear [s]."""
    if spec.startswith("udp://"):
        host, _, port = spec[6:].rpartition(":")
        host = host[1:-1] if host.startswith("[") and host.endswith("]") else host   # [IPv6]:port
        if not host or not port.isdigit() or not 0 <= int(port) < 65536:   # 0: any free port (it is printed)
            raise ConfigError(f"--source {spec!r}: expected udp://HOST:PORT with a port 0-65535, e.g. "
                              "udp://127.0.0.1:9000")
        return _UdpSource(host, int(port))
    if spec.startswith("lsl:"):
        try:
            import pylsl  # noqa: F401
        except (ImportError, RuntimeError) as exc:
            raise ConfigError(f"--source lsl: needs pylsl with its liblsl ({exc})",
                              hint="pip install pylsl") from None
        return _LslSource(spec[4:], wait_s)
    if spec.startswith("replay:"):
        body = spec[7:]
        speed = 1.0
        path, at, r = body.rpartition("@")
        if at and (r == "max" or _is_float(r)):
            speed = 0.0 if r == "max" else float(r)
            if r != "max" and not speed > 0:
                raise ConfigError(f"--source {spec!r}: the replay rate must be > 0 (times real time) or 'max'")
        elif at and r and not Path(body).exists():   # a file name may hold an '@'
            raise ConfigError(f"--source {spec!r}: the replay rate {r!r} after '@' is not a number or 'max'",
                              hint="replay:FILE@2 plays twice as fast as recorded, replay:FILE@max unpaced")
        else:
            path = body
        if not path:
            raise ConfigError(f"--source {spec!r}: no file after 'replay:'", hint="replay:FILE[@RATE]")
        return _ReplaySource(path, speed, input_kind, rate_hz)
    raise ConfigError(f"--source {spec!r}: expected udp://HOST:PORT, lsl:STREAM or replay:FILE[@RATE]")


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# ------------------------------------------------------------------------------------------------------
# sinks
# ------------------------------------------------------------------------------------------------------
class _MotSink:
    labels = None   # set by start(); a sink never started (a Ctrl-C at the announcement) writes nothing

    def __init__(self, path: Path, overwrite: bool):
        # live names its outputs with --out (it has no -o): the clash message says so
        check_outputs([path], overwrite=overwrite, hint="pass --overwrite to replace it, or choose another --out")
        self.spec = str(path)
        self.path, self.overwrite = path, overwrite
        self.frames: list[tuple[float, np.ndarray]] = []

    def start(self, labels):
        self.labels = labels

    def emit(self, seq, t, row):
        self.frames.append((t, row))   # one append: a Ctrl-C cannot leave a time without its row

    def close(self):
        if self.labels is None:
            return
        times = np.array([t for t, _ in self.frames], float)
        vals = np.array([r for _, r in self.frames]).reshape(len(self.frames), len(self.labels))
        write_mot(MotionTable(times, list(self.labels), vals, in_degrees=True, name=self.path.stem),
                  self.path, overwrite=self.overwrite, extra_header={"imukin_mode": "live"})


class _UdpSink:
    def __init__(self, spec, host, port):
        """Resolves HOST and checks there is a route to it now (one ConfigError, before anything runs); sends
        from an unconnected socket, so a receiver started later (or restarted) still gets the frames."""
        self.spec = spec
        try:
            fam, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except (socket.gaierror, UnicodeError) as exc:
            raise ConfigError(f"--out {spec}: cannot resolve host {host!r} "
                              f"({getattr(exc, 'strerror', None) or exc})",
                              hint="check the name, or give the receiver's IP address") from None
        probe = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            probe.connect(addr)   # UDP connect sends nothing: it only asks the kernel for a route
        except OSError as exc:
            raise ConfigError(f"--out {spec}: host {host} is unreachable ({exc.strerror or exc})",
                              hint="check the address and the network (is the interface up?)") from None
        finally:
            probe.close()
        self.addr = addr
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)

    def start(self, labels):
        body = struct.pack("<dB", 0.0, KIND_ANGLES) + "\n".join(labels).encode()
        self.sock.sendto(HEADER.pack(MAGIC, VERSION, KIND_NAMES, len(labels), 0, 0.0) + body, self.addr)

    def emit(self, seq, t, row):
        self.sock.sendto(encode_angles(seq, t, row), self.addr)

    def close(self):
        self.sock.sendto(encode_end(0), self.addr)
        self.sock.close()


class _LslSink:
    def __init__(self, name):
        self.name = name
        self.spec = f"lsl:{name}"

    def start(self, labels):
        import pylsl
        info = pylsl.StreamInfo(self.name, "JointAngles", len(labels), pylsl.IRREGULAR_RATE, "float32",
                                f"imukin-live-{self.name}")
        chans = info.desc().append_child("channels")
        for lab in labels:
            chans.append_child("channel").append_child_value("label", lab)
        self.outlet = pylsl.StreamOutlet(info)

    def emit(self, seq, t, row):
        self.outlet.push_sample(row.astype(np.float32).tolist())

    def close(self):
        self.__dict__.pop("outlet", None)


def _sink(spec: str, overwrite: bool):
    if spec.startswith("udp://"):
        host, _, port = spec[6:].rpartition(":")
        host = host[1:-1] if host.startswith("[") and host.endswith("]") else host   # [IPv6]:port
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--out {spec!r}: expected udp://HOST:PORT with a port 1-65535")
        return _UdpSink(spec, host, int(port))
    if spec.startswith("lsl:"):
        if not spec[4:]:
            raise ConfigError(f"--out {spec!r}: expected lsl:NAME")
        return _LslSink(spec[4:])
    p = Path(spec)
    if p.suffix.lower() != ".mot":
        raise ConfigError(f"--out {spec!r}: expected udp://HOST:PORT, lsl:NAME or FILE.mot")
    return _MotSink(p, overwrite)


# ------------------------------------------------------------------------------------------------------
# the loop
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LiveSettings:
    """fusion_method: an online method of :func:`imukin.fusion.stream` (raw input); idle_s: stop after this
    long without a packet once data has arrived (UDP/LSL); duration_s: stop after this long (None: until the end
    packet, the idle timeout or Ctrl-C); wait_s: how long to wait for the source before giving up with an error
    (LSL: the stream to appear; UDP: the first packet; ``inf``: forever); predict_threads: torch threads of the
    predictor."""

    fusion_method: str = "vqf"
    idle_s: float = 2.0
    duration_s: float | None = None
    wait_s: float = 10.0
    predict_threads: int = 1


@dataclass
class LiveStats:
    """Counts and latencies of a live run; ``latency_s`` (F,) per output frame, arrival to the last sink;
    ``stage_s`` (F, 5) the same frames split into :data:`STAGES` [s]; ``busy_wall_s``: the first data packet's
    arrival to the last frame's output (start-up excluded); ``output_errors``: sink sends that failed (e.g. a
    UDP receiver's ICMP error), the frame still counted as output by the other sinks."""

    frames: int = 0
    packets: int = 0
    malformed: int = 0
    missing: int = 0
    late: int = 0
    unannounced: int = 0
    unsolved: int = 0
    errors: int = 0
    first_error: str = ""
    first_output_error: str = ""
    output_errors: int = 0
    dropouts: dict = field(default_factory=dict)
    wall_s: float = 0.0
    stream_s: float = 0.0
    busy_wall_s: float = 0.0
    interrupted: str = ""    # the signal that stopped the run ("SIGINT": Ctrl-C, "SIGTERM"), "" otherwise
    # per frame: latency, then the stages; preallocated and grown by doubling, so a frame adds no Python object
    # (nothing new for the garbage collector to sweep in a run of hours)
    _times: np.ndarray = field(default_factory=lambda: np.empty((8192, 1 + len(STAGES))), repr=False)
    _n: int = 0

    def add_frame(self, latency_s: float, *stage_s: float) -> None:
        if self._n == len(self._times):
            self._times = np.concatenate([self._times, np.empty_like(self._times)])
        self._times[self._n] = (latency_s, *stage_s)
        self._n += 1

    @property
    def latency_s(self) -> np.ndarray:
        """(F,) [s] per output frame, arrival to the last sink's return."""
        return self._times[:self._n, 0]

    @property
    def stage_s(self) -> np.ndarray:
        """(F, len(STAGES)) [s] per output frame."""
        return self._times[:self._n, 1:]

    def percentile_ms(self, p: float) -> float:
        return float(np.percentile(self.latency_s, p) * 1e3) if self._n else float("nan")

    def stage_percentiles_ms(self) -> dict:
        """{stage: (p50, p99)} [ms] per frame, stages as :data:`STAGES`."""
        if not self._n:
            return {k: (float("nan"), float("nan")) for k in STAGES}
        a = self.stage_s * 1e3
        return {k: (float(np.percentile(a[:, i], 50)), float(np.percentile(a[:, i], 99)))
                for i, k in enumerate(STAGES)}

    @property
    def x_real_time(self) -> float:
        """Frames output per second of busy wall time over the stream's rate: how many times real time the
        pipeline kept up (meaningful for an unpaced replay, ``@max``; paced sources give about 1)."""
        if self.frames < 2 or not self.busy_wall_s > 0 or not self.stream_s > 0:
            return float("nan")
        return self.stream_s / self.busy_wall_s

    def lines(self) -> list[str]:
        drops = ", ".join(f"{k} {v}" for k, v in self.dropouts.items() if v) or "none"
        stop = ([f"stopped by {self.interrupted}" + (" (Ctrl-C)" if self.interrupted == "SIGINT" else "")
                 + ": the outputs hold every frame up to then"] if self.interrupted else [])
        return stop + [f"{self.frames} frames from {self.packets} packets in {self.wall_s:.2f} s "
                f"(stream {self.stream_s:.2f} s)",
                f"latency arrival -> output: p50 {self.percentile_ms(50):.3f} ms, p99 {self.percentile_ms(99):.3f} ms, "
                f"max {self.percentile_ms(100):.3f} ms",
                "per stage p50/p99 [ms]: " + ", ".join(f"{k} {a:.3f}/{b:.3f}"
                                                      for k, (a, b) in self.stage_percentiles_ms().items()),
                f"missing packets {self.missing}, late/duplicate {self.late}, malformed {self.malformed}, "
                f"before the names packet {self.unannounced}, frames not solvable {self.unsolved}",
                f"sensor dropouts (samples): {drops}"] + \
            ([f"warning: {self.errors} samples failed in the pipeline and gave no frame (first: {self.first_error})"]
             if self.errors else []) + \
            ([f"warning: {self.output_errors} frame sends to an output failed (first: {self.first_output_error})"]
             if self.output_errors else [])


def _data_rotations(model_path, model, sensors) -> tuple[np.ndarray, list[str]]:
    """Per-sensor matrices (S, 3, 3) of the data rotation ``imukin ik`` applies (the calibration record)."""
    rec = read_calibration_record(model_path)
    if rec is None:
        return (np.tile(np.eye(3), (len(sensors), 1, 1)),
                ["warning: model has no imukin calibration record: data used as is (no data rotation)"])
    R = np.asarray(rec["R_world_to_ground"], float)
    sh = rec.get("sensor_heading_rad") or {}
    Rs = [R @ world_vertical_rotation(rec["sensor_to_opensim_rad"], sh.get(s, 0.0)) if sh else R for s in sensors]
    return np.ascontiguousarray(np.stack(Rs)), [f"data rotation from the calibration record (heading "
                                                f"{np.degrees(rec['heading_rad']):+.2f} deg)"]


@njit(cache=True)
def _ground_matrices(R_data, quats, col, R_out, valid_out):  # pragma: no cover - numba
    """One frame's IK input, in one compiled call: for each model-ordered sensor k, the stream's quaternion
    ``quats[col[k]]`` (S, 4 sensor-to-earth, NaN row: absent) -> R_out[k] = R_data[k] @ R(q / |q|) (what
    ``imukin ik`` computes as ``R_data @ quat_to_matrix(q)``), or the identity and valid_out[k] False."""
    for k in range(col.size):
        w, x, y, z = quats[col[k], 0], quats[col[k], 1], quats[col[k], 2], quats[col[k], 3]
        n = np.sqrt(w * w + x * x + y * y + z * z)
        ok = np.isfinite(n) and n > 0.0
        valid_out[k] = ok
        if not ok:
            for i in range(3):
                for j in range(3):
                    R_out[k, i, j] = 1.0 if i == j else 0.0
            continue
        w, x, y, z = w / n, x / n, y / n, z / n
        m00, m01, m02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        m10, m11, m12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        m20, m21, m22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        for i in range(3):
            a0, a1, a2 = R_data[k, i, 0], R_data[k, i, 1], R_data[k, i, 2]
            R_out[k, i, 0] = a0 * m00 + a1 * m10 + a2 * m20
            R_out[k, i, 1] = a0 * m01 + a1 * m11 + a2 * m21
            R_out[k, i, 2] = a0 * m02 + a1 * m12 + a2 * m22


class LiveRunner:
    """The per-sample pipeline for one calibrated model: ``start(names, rate_hz, kind)`` then ``sample(packet)``
    returns the output row (coordinates [deg for rotational], then predicted angles [deg]) or None."""

    def __init__(self, model_path, settings: LiveSettings = LiveSettings(), predictor_dir=None):
        from imukin import fusion
        from imukin.ik import OrientationIK
        self.model_path = Path(model_path)
        self.model = load_osim(model_path)
        self.settings = settings
        self.predictor_dir = predictor_dir
        self.OrientationIK = OrientationIK
        self.stats = LiveStats()
        self.started = False
        self.lines: list[str] = []
        self.imu_frames = [n.name for n in self.model.nodes if n.name.endswith("_imu")]
        fusion.stream(settings.fusion_method, 100.0)   # an unknown or offline method: its error now, not at data
        self.predictor = None
        if predictor_dir is not None:
            from imukin.predict.io import load_predictor   # lazy: torch
            self.predictor = load_predictor(predictor_dir)

    def warm_up(self):
        """Run each stage once on dummy data, so that nothing is loaded, compiled or optimised at the first
        real frame: the numba IK kernel (one solve over every IMU frame of the model), the fusion filter, and
        the predictor's TorchScript module (its profiling executor optimises on the first calls)."""
        from imukin import fusion
        if self.imu_frames:
            S = len(self.imu_frames)
            R, valid = np.empty((S, 3, 3)), np.empty(S, dtype=np.bool_)
            _ground_matrices(np.tile(np.eye(3), (S, 1, 1)), np.tile([1.0, 0, 0, 0], (S, 1)), np.arange(S), R, valid)
            self.OrientationIK(self.model, self.imu_frames).streaming().update_matrices(R, valid)
        f = fusion.stream(self.settings.fusion_method, 100.0)
        for _ in range(3):
            f.update(np.zeros(3), np.array([0.0, 0.0, 9.81]), np.array([0.3, 0.0, -0.4]))
        if self.predictor is not None:
            from imukin.predict.streaming import StreamingPredictor
            sp = StreamingPredictor(self.predictor, threads=self.settings.predict_threads)
            x = np.tile([1.0, 0, 0, 0], len(sp.sensors)) if sp.model_type == "lstm-raw" else np.zeros(sp.n_features)
            for _ in range(5):
                sp.step(x)

    def start(self, names: list[str], rate_hz: float, kind: int):
        from imukin import fusion
        model = self.model
        unknown = [s for s in names if not model.has_frame(s)]
        if unknown:
            frames = [n.name for n in model.nodes if n.name.endswith("_imu")]
            desc = ", ".join(f"{s} (closest: {c})" if (c := closest(s, frames)) else s for s in unknown)
            raise ModelError(f"stream sensor(s) with no frame in the model: {desc}; the model's IMU frames: "
                             f"{', '.join(frames) or 'none'}", path=self.model_path,
                             hint="calibrate this model with data from these sensors, or rename the stream's sensors")
        self.names = list(names)
        self.sensors = sorted(names, key=model.frame_index)       # model order, as imukin ik
        self.col = np.array([names.index(s) for s in self.sensors])
        self.rate_hz, self.kind = float(rate_hz), kind
        self.R_data, self.lines = _data_rotations(self.model_path, model, self.sensors)
        self.R_frame = np.empty((len(self.sensors), 3, 3))     # reused every frame
        self.valid_frame = np.empty(len(self.sensors), dtype=np.bool_)
        self.nan_row = np.full(model.compiled().n_coord, np.nan)
        self.ik = self.OrientationIK(model, self.sensors)
        self.sik = self.ik.streaming()
        absent = [f for f in self.imu_frames if f not in names]
        if absent:   # as imukin ik on a file without them: solved without, the coordinates they alone see held
            self.lines.append(f"warning: the model's IMU frame(s) {', '.join(absent)} get no data from the stream"
                              + (f"; not observed, held at the default: {', '.join(self.ik.unobserved)}"
                                 if self.ik.unobserved else ""))
        self.filters = None
        if kind != KIND_QUAT:
            self.filters = [fusion.stream(self.settings.fusion_method, rate_hz) for _ in names]
            self.last_raw = [None] * len(names)
        self.stats.dropouts = {s: 0 for s in names}
        self.labels = list(model.coordinate_names)
        self.rot_idx = np.flatnonzero(self.ik.rotational)
        self.t_stage = (0.0, 0.0, 0.0)
        self.pred = None
        if self.predictor_dir is not None:
            from imukin.predict.streaming import StreamingPredictor   # lazy: torch
            self.pred = StreamingPredictor(self.predictor, input_rate_hz=rate_hz,
                                           threads=self.settings.predict_threads)
            missing = [j for j in self.pred.input_joints if j not in self.labels]
            if self.pred.model_type == "lstm-raw":
                missing = [s for s in self.pred.sensors if s not in self.names]
            if missing:
                raise ModelError(f"the predictor needs {', '.join(missing)}, which this model/stream lacks",
                                 path=self.predictor_dir)
            self.pred_cols = np.array([self.names.index(c) for c in self.pred.sensors] if
                                      self.pred.model_type == "lstm-raw" else
                                      [self.labels.index(j) for j in self.pred.input_joints], dtype=np.int64)
            self.pred_nan = np.full(len(self.pred.horizons_ms) * len(self.pred.joints), np.nan)
            self.labels += [f"{j}_pred_{h:g}ms" for h in self.pred.horizons_ms for j in self.pred.joints]
        self.expected = None
        self.started = True
        self.lines.append(f"{len(names)} sensors at {rate_hz:g} Hz, "
                          f"{'orientations' if kind == KIND_QUAT else 'raw -> ' + self.settings.fusion_method}")
        return self.labels

    def _solve(self, quats):
        """quats (S, 4) in the stream's order and the data frame, NaN rows for absent sensors -> q (n_coord,)
        [rad, m] or NaN."""
        _ground_matrices(self.R_data, quats, self.col, self.R_frame, self.valid_frame)
        valid = self.valid_frame
        # every sensor present is the whole set: solvable by definition (skips the per-frame pattern check)
        if not valid.all() and not self.ik.solvable(valid[None])[0]:
            self.stats.unsolved += 1
            self.sik.q = self.ik.q_start.copy()  # after a gap from the start pose, as the batch solve
            return self.nan_row.copy()
        return self.sik.update_matrices(self.R_frame, valid)

    def sample(self, p: Packet):
        """The output row of one data packet (coordinates [deg for rotational], then predicted angles [deg]), or
        None (late, malformed); the time of each stage in ``self.t_stage`` (fusion, ik, predict) [s]."""
        t0 = time.perf_counter()
        st = self.stats
        if self.expected is not None:
            if p.seq < self.expected:
                st.late += 1
                return None
            gap = p.seq - self.expected
            if gap:
                st.missing += gap
                if self.filters is not None:   # keep the filters in time: hold the last sample through the gap
                    for i, f in enumerate(self.filters):
                        if self.last_raw[i] is not None:
                            for _ in range(min(gap, int(self.rate_hz * 5))):
                                f.update(*self.last_raw[i])
        self.expected = p.seq + 1   # a malformed packet below still used its number: not counted as missing too
        S = len(self.names)
        ids = p.ids
        if p.kind != self.kind or (ids.size and (ids.min() < 0 or ids.max() >= S)) or \
                len(set(ids.tolist())) != ids.size:
            st.malformed += 1
            return None
        vals = np.full((S, p.values.shape[1]), np.nan)
        vals[ids] = p.values
        present = np.isfinite(vals).all(axis=1)
        if self.filters is None:
            n = np.sqrt(np.einsum("ij,ij->i", vals, vals))
            ok = present & (n > 0.5) & (n < 1.5)   # else not a unit quaternion: a corrupt block, a dropout
            quats = vals / n[:, None]
            if not ok.all():
                quats[~ok] = np.nan
                for i in np.flatnonzero(~ok):
                    st.dropouts[self.names[i]] += 1
        else:
            quats = np.full((S, 4), np.nan)
            for i in range(S):
                if not present[i]:
                    st.dropouts[self.names[i]] += 1
                    if self.last_raw[i] is not None:
                        self.filters[i].update(*self.last_raw[i])
                    continue
                v = vals[i]
                raw = (v[0:3], v[3:6], v[6:9] if v.size == 9 else None)
                self.last_raw[i] = raw
                quats[i] = self.filters[i].update(*raw)
        t1 = time.perf_counter()
        row = self._solve(quats)
        row[self.rot_idx] *= 180.0 / np.pi
        t2 = time.perf_counter()
        if self.pred is not None:
            x = quats[self.pred_cols] if self.pred.model_type == "lstm-raw" else row[self.pred_cols]
            y = self.pred.step(x).reshape(-1) if np.isfinite(x).all() else self.pred_nan
            row = np.concatenate([row, y])
        self.t_stage = (t1 - t0, t2 - t1, time.perf_counter() - t2)
        return row


def run_live(source: str, model_path, *, out=(), predict=None, settings: LiveSettings = LiveSettings(),
             overwrite: bool = False, input_kind: str = "auto", rate_hz=None,
             on_ready=None, progress=None) -> tuple[LiveStats, list[str]]:
    """``imukin live``: run until the end packet, the idle timeout, ``settings.duration_s`` or Ctrl-C.

    out: sink specs (``udp://HOST:PORT``, ``lsl:NAME``, ``FILE.mot``); a .mot is written atomically at the end
    (also after Ctrl-C). A KeyboardInterrupt (Ctrl-C; the CLI turns SIGTERM into one with a ``signum``) once the
    stream has started stops the loop like an end packet: the sinks are closed and the stats returned, with
    ``stats.interrupted`` naming the signal; before the stream started it propagates (nothing to summarise).
    on_ready(address): called once the source listens (UDP: the bound address).
    progress: the CLI's reporter; told each phase (warming up, waiting, streaming), never per frame.

    Everything slow happens before the source listens: the model, the compiled IK kernels, the fusion filter
    and the predictor (torch, TorchScript's first optimising calls) are loaded and run once on dummy data, so
    the first frame costs what any other does; the objects alive then are frozen out of the garbage
    collector's sweeps (``gc.freeze``), which otherwise pause the loop for milliseconds once torch is loaded."""
    phase = getattr(progress, "phase", lambda text: None)
    sinks = [_sink(s, overwrite) for s in out]
    phase("loading the model" + (" and the predictor" if predict is not None else ""))
    runner = LiveRunner(model_path, settings, predict)
    phase("warming up the kernels")
    runner.warm_up()
    phase(f"waiting for {source}")
    src = parse_source(source, input_kind=input_kind, rate_hz=rate_hz, wait_s=settings.wait_s)
    stats = runner.stats
    clock = time.perf_counter
    t_start = None
    try:
        gc.collect()
        gc.freeze()
        if on_ready is not None:
            on_ready(getattr(src, "address", None))
        t_start = clock()
        try:
            _loop(src, runner, sinks, stats, settings, source, phase, clock, t_start)
        except KeyboardInterrupt as exc:
            if not runner.started:
                raise
            stats.interrupted = signal.Signals(getattr(exc, "signum", signal.SIGINT)).name
    finally:
        gc.unfreeze()
        src.close()
        stats.wall_s = time.perf_counter() - t_start if t_start is not None else 0.0
        if runner.started:
            for s in sinks:
                s.close()
    if not runner.started:
        raise InputError(f"no stream announcement (names packet) arrived from {source} "
                         f"({stats.packets} packets, {stats.unannounced} data packets before any names packet)",
                         hint="start the sender, check the port, and send the names packet first (docs/live.md)")
    return stats, runner.lines + stats.lines()


def _loop(src, runner, sinks, stats, settings, source, phase, clock, t_start) -> None:
    """The receive loop of :func:`run_live`, until the end packet, the idle timeout or the duration."""
    t_last = None
    t_first_data = None
    t_first_arrival = None
    seq = 0
    while True:
        now = clock()
        if settings.duration_s is not None and now - t_start > settings.duration_s:
            break
        if t_last is not None and now - t_last > settings.idle_s:
            break
        if t_last is None and now - t_start > settings.wait_s:
            raise InputError(f"no packet arrived from {source} within {settings.wait_s:g} s",
                             hint="start the sender and check its address (or wait longer: --wait-s)")
        got = src.recv(0.1)
        if got is None:
            break
        if got == b"":
            continue
        buf, arrival = got
        t_last = arrival
        stats.packets += 1
        try:
            p = decode(buf)
        except PacketError:
            stats.malformed += 1
            continue
        if p.kind == KIND_END:
            if runner.started:
                break
            continue
        if p.kind == KIND_NAMES:
            if int(p.ids[0]) not in _NVAL:
                stats.malformed += 1   # an output stream's announcement sent to an input: not data
            elif not runner.started:
                labels = runner.start(p.names, p.rate_hz, int(p.ids[0]))
                for s in sinks:
                    s.start(labels)
                phase(f"streaming from {source} (counts in the summary at the end)")
                t_last = clock()   # the set-up is not idle time
            elif p.names != runner.names:
                stats.malformed += 1   # a different announcement mid-stream: ignored, counted
            continue
        if not runner.started:
            stats.unannounced += 1
            continue
        t_dec = clock()
        try:
            row = runner.sample(p)
        except Exception as exc:   # the loop must survive one bad sample; counted and the first one reported
            stats.errors += 1
            stats.first_error = stats.first_error or f"packet {p.seq}: {type(exc).__name__}: {exc}"
            continue
        if row is None:
            continue
        if t_first_data is None:
            t_first_data, t_first_arrival = p.time_s, arrival
        t_out = clock()
        for s in sinks:
            try:
                s.emit(seq, p.time_s, row)
            except OSError as exc:   # e.g. a UDP receiver's ICMP "port unreachable": counted, the loop goes on
                stats.output_errors += 1
                stats.first_output_error = stats.first_output_error or f"{s.spec}: {exc}"
        seq += 1
        stats.frames += 1
        stats.stream_s = p.time_s - t_first_data
        done = clock()
        stats.add_frame(done - arrival, t_dec - arrival, *runner.t_stage, done - t_out)
        stats.busy_wall_s = done - t_first_arrival
