"""MCAP writer of the ``recorder`` role: every sample of a run, as it was on the bus.

Layout of a recording (one MCAP file, or a numbered series when rotating):

* one channel per key expression (``hil/pirajuba/simulator/state``, ...),
  message encoding ``msgpack`` (the payload bytes exactly as received), schema
  encoding ``jsonschema`` with the topic's declared fields
  (:meth:`protocols.schema.Topic.json_schema`); a key with no declared topic
  gets a channel without schema (schema id 0);
* message log time = receive wall time (ns since the epoch), publish time =
  the sample's simulation time ``t`` (ns), sequence = its ``seq`` (mod 2^32);
* a metadata record ``hil`` (vehicle, vehicle file, config, scenario, project
  version, host, ...) and the vehicle TOML as an attachment;
* two JSON channels with Foxglove's well-known schemas, derived from
  ``simulator/state`` (at most ``foxglove_rate`` per second): a
  ``foxglove.FrameTransform`` world -> base_link (NED world frame ``world``)
  on ``/tf`` and a ``foxglove.PoseInFrame`` on ``/vehicle/pose``, so
  Foxglove's 3D panel shows the vehicle without a plugin.

Durability: chunks are closed (written and handed to the OS) whenever
``flush_interval`` seconds of receive time have passed since the last one, or
when ``chunk_bytes`` are buffered; a SIGKILLed recorder loses only the chunk
in progress (at most ``flush_interval`` of data).  What was handed to the OS
is made durable with ``os.fdatasync`` after a flush that wrote something, at
most once every ``SYNC_INTERVAL_S`` (1 s) of receive time (``tick`` syncs what
an idle recorder flushed last), and always when a file is finished (rotation,
close) before it is closed; the folder is synced once per file (its entry).
So a power loss costs at most ``flush_interval`` + ``SYNC_INTERVAL_S`` of data,
and no finished file.  ``hil recording recover`` makes such a file valid
again.  A sync that fails (EIO; EINVAL: a file system without it) stops
nothing: it is counted in ``stats.sync_failures`` and the first one kept in
:attr:`McapRecorder.sync_error` (``snapshot()["sync_error"]``).

Validation: every sample of a declared topic is checked against its
declaration (``services.runtime.codec.Decoder``: msgspec in C for a clean
sample, a few us; the declared path for the rest).  A sample that does not
validate is still recorded, byte for byte, on the same topic but on a channel
of its own, marked by the channel metadata ``rejected`` = ``"true"`` (no
schema); it is counted in ``rejected`` (per key too) and does not enter the
seq/gap accounting nor the run's sim time.  ``t`` and ``seq`` are read from
the payload's first bytes (``protocols.schema`` packs them first); a payload
that is not in that form is unpacked to find them, and one that is not a
msgpack map with a numeric ``t`` and integer ``seq`` gets publish time 0,
sequence 0 and is counted in ``invalid`` too.  A key of no declared topic is
not validated (its samples go on its one channel, as received).

Rotation: the next file is opened before the current one is finished.  If it
cannot be opened (its folder is unwritable, gone, ...), the recorder keeps
writing into the current file (nothing is lost; the file grows past the
rotation size), says why in :attr:`McapRecorder.rotate_error` and tries
again every ``ROTATE_RETRY_S`` seconds.  If a file cannot be written at all
(a full disk), :meth:`write` raises ``OSError``; the samples received that are
not in a closed chunk are ``snapshot()["not_written"]``.
"""
from __future__ import annotations

import json
import math
import os
import platform
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import msgpack
import msgspec

from protocols.schema import MAX_GAP
from protocols.topics import REGISTRY

from services.runtime.codec import MS_ERRORS, Decoder

_SHAPES: dict = {}


def _shape_ok(topic, payload) -> bool:
    """A sample of a topic without the C path (optional fields: the health topics) has the
    topic's shape: a map whose keys are declared fields, every required one present, with a
    float t and an int seq, decoded in C into a Struct of that shape (the other fields' own
    kinds are not checked here, which the declared path costs 6.5 us a sample for).  False:
    the declared path decides."""
    dec = _SHAPES.get(id(topic))       # (by identity: a Topic's own hash walks its fields)
    if dec is None:
        spec = [("t", float), ("seq", int)]
        spec += [(f.name, Any) for f in topic.fields[2:] if not f.optional]
        spec += [(f.name, Any, None) for f in topic.fields[2:] if f.optional]
        st = msgspec.defstruct(f"Shape_{topic.name.replace('/', '_')}", spec, kw_only=True,
                               forbid_unknown_fields=True)
        dec = _SHAPES[id(topic)] = msgspec.msgpack.Decoder(st).decode
    try:
        dec(payload)
    except MS_ERRORS:
        return False
    return True

from .mcapw import FastWriter

PROFILE = ""            # no ROS profile: our own msgpack channels
LIBRARY = "auv-hil recorder"
SCHEMA_FRAME_TRANSFORM = "foxglove.FrameTransform"
SCHEMA_POSE_IN_FRAME = "foxglove.PoseInFrame"
TF_TOPIC = "/tf"
POSE_TOPIC = "/vehicle/pose"
WORLD_FRAME = "world"          # NED inertial frame
BODY_FRAME = "base_link"       # body frame: x forward, y starboard, z down

REJECTED_META = "rejected"      # channel metadata key of a channel of rejected samples ("true")
ROTATE_RETRY_S = 5.0            # s between two attempts to open the next file of a rotation
SYNC_INTERVAL_S = 1.0           # s (receive time) at least between two fdatasyncs while recording
_U32 = 0xFFFFFFFF
_U64 = (1 << 64) - 1
_BE_D = struct.Struct(">d")
_BE_B = struct.Struct(">B")
_BE_H = struct.Struct(">H")
_BE_I = struct.Struct(">I")
_BE_Q = struct.Struct(">Q")


def project_version() -> str:
    try:
        return version("auv-hil")
    except PackageNotFoundError:
        return "unknown"


# -- t and seq without decoding the sample ------------------------------------------
# the simulator's clock: a run's simulation time is the t of these samples (others may carry
# a t ahead of it, e.g. the base's timed commands, sent early with their future t)
CLOCK_SUFFIXES = ("/simulator/clock", "/simulator/state")


def is_clock_key(key: str) -> bool:
    return key.endswith(CLOCK_SUFFIXES)


def sample_header(payload: bytes) -> tuple[int, int] | None:
    """(publish time ns, seq) of a packed sample, or None when it has none.

    Fast path: ``protocols.schema.encode`` packs a map whose first two entries
    are ``t`` (float64) and ``seq`` (unsigned int); anything else goes through
    msgpack."""
    try:
        b0 = payload[0]
        if 0x80 <= b0 <= 0x8F:
            i = 1
        elif b0 == 0xDE:
            i = 3
        elif b0 == 0xDF:
            i = 5
        else:
            return None
        if payload[i:i + 3] == b"\xa1t\xcb" and payload[i + 11:i + 15] == b"\xa3seq":
            t = _BE_D.unpack_from(payload, i + 3)[0]
            j = i + 15
            c = payload[j]
            if c < 0x80:
                seq = c
            elif c == 0xCC:
                seq = payload[j + 1]
            elif c == 0xCD:
                seq = _BE_H.unpack_from(payload, j + 1)[0]
            elif c == 0xCE:
                seq = _BE_I.unpack_from(payload, j + 1)[0]
            elif c == 0xCF:
                seq = _BE_Q.unpack_from(payload, j + 1)[0]
            else:
                return _slow_header(payload)
            if t > 0.0 and t < 1.8e10:      # finite, positive, fits u64 ns (NaN fails both)
                return round(t * 1e9), seq
            return _t_ns(t), seq
        return _slow_header(payload)
    except (IndexError, struct.error):
        return None


def _t_ns(t: float) -> int:
    if not math.isfinite(t) or t <= 0.0:
        return 0
    return min(int(round(t * 1e9)), _U64)


def _slow_header(payload: bytes) -> tuple[int, int] | None:
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:
        return None
    if not isinstance(obj, dict):
        return None
    t, seq = obj.get("t"), obj.get("seq")
    if isinstance(t, bool) or not isinstance(t, (int, float)):
        return None
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        return None
    return _t_ns(float(t)), seq


# -- Foxglove well-known schemas (JSON Schema encoding) ---------------------------------
def _time_schema() -> dict:
    return {"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _vec3_schema(title: str) -> dict:
    return {"type": "object", "title": title,
            "properties": {k: {"type": "number"} for k in ("x", "y", "z")}}


def _quat_schema() -> dict:
    return {"type": "object", "title": "foxglove.Quaternion",
            "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")}}


FRAME_TRANSFORM_SCHEMA = {
    "title": SCHEMA_FRAME_TRANSFORM,
    "description": "A transform between two reference frames in 3D space",
    "$comment": "foxglove well-known schema",
    "type": "object",
    "properties": {
        "timestamp": _time_schema(),
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _vec3_schema("foxglove.Vector3"),
        "rotation": _quat_schema(),
    },
}

POSE_IN_FRAME_SCHEMA = {
    "title": SCHEMA_POSE_IN_FRAME,
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "$comment": "foxglove well-known schema",
    "type": "object",
    "properties": {
        "timestamp": _time_schema(),
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "title": "foxglove.Pose", "properties": {
            "position": _vec3_schema("foxglove.Vector3"),
            "orientation": _quat_schema(),
        }},
    },
}


def foxglove_messages(state: dict, stamp_ns: int) -> tuple[bytes, bytes] | None:
    """(FrameTransform JSON, PoseInFrame JSON) of a decoded ``simulator/state``
    sample: NED world frame ``world`` -> body ``base_link``, translation
    (x, y, z) = (north, east, down), rotation = the body->NED quaternion."""
    try:
        x, y, z = float(state["x"]), float(state["y"]), float(state["z"])
        qw, qx, qy, qz = (float(state[k]) for k in ("qw", "qx", "qy", "qz"))
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (x, y, z, qw, qx, qy, qz)):
        return None
    ts = {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}
    pos = {"x": x, "y": y, "z": z}
    rot = {"x": qx, "y": qy, "z": qz, "w": qw}
    tf = {"timestamp": ts, "parent_frame_id": WORLD_FRAME, "child_frame_id": BODY_FRAME,
          "translation": pos, "rotation": rot}
    pose = {"timestamp": ts, "frame_id": WORLD_FRAME, "pose": {"position": pos, "orientation": rot}}
    return json.dumps(tf).encode(), json.dumps(pose).encode()


# -- metadata ------------------------------------------------------------------
def run_metadata(*, vehicle: str, vehicle_file: str | None = None, config: Any = None,
                 scenario: str | None = None, extra: dict | None = None) -> dict[str, str]:
    """The ``hil`` metadata record: every value a string (MCAP metadata is str -> str)."""
    md = {
        "vehicle": vehicle,
        "vehicle_file": vehicle_file or "",
        "config": config if isinstance(config, str) else json.dumps(config or {}, default=str, sort_keys=True),
        "scenario": scenario or "",
        "project_version": project_version(),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "pid": str(os.getpid()),
    }
    for k, v in (extra or {}).items():
        md[str(k)] = v if isinstance(v, str) else json.dumps(v, default=str)
    return md


def default_vehicle_file() -> str | None:
    """The shipped Pirajuba TOML, if present."""
    d = Path(__file__).resolve().parents[1] / "simulator" / "vehicles"
    for name in ("pirajuba.toml",):
        if (d / name).is_file():
            return str(d / name)
    tomls = sorted(d.glob("*.toml")) if d.is_dir() else []
    return str(tomls[0]) if tomls else None


# -- the writer ----------------------------------------------------------------------
def _fdatasync(fd: int) -> None:
    (getattr(os, "fdatasync", None) or os.fsync)(fd)     # (macOS has no fdatasync)


def _sync_dir(d: Path) -> None:
    """Make a folder's entries durable (a new file's name is in its folder, not in the file)."""
    fd = os.open(d, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _discard(fh, p: Path) -> None:
    """Close and remove a file that was opened but never became part of the recording."""
    try:
        fh.close()
    except OSError:
        pass
    try:
        p.unlink()
    except OSError:
        pass


@dataclass
class ChannelStats:
    key: str
    count: int = 0
    invalid: int = 0                # without a readable t / seq (also in rejected when of a declared topic)
    rejected: int = 0               # did not validate against the topic's declaration (kept, on the rejected channel)
    last_seq: int | None = None
    first_seq: int | None = None    # the first sample's seq: > 0, that many were published before we began
    gaps: int = 0


@dataclass
class WriterStats:
    received: int = 0          # write() calls
    written: int = 0           # messages handed to the MCAP writer (all samples + Foxglove)
    invalid: int = 0           # samples without a readable t / seq (recorded anyway)
    rejected: int = 0          # samples that do not validate against their topic's declaration (recorded anyway)
    invalid_rejected: int = 0  # of the invalid, those of a declared topic (in rejected too)
    lost: int = 0              # samples received but never handed to the writer (a write failed in their batch)
    flushed: int = 0           # sample messages in closed chunks (handed to the OS: survive a kill; a power loss once synced)
    foxglove: int = 0          # derived Foxglove messages
    chunks: int = 0
    files: list = field(default_factory=list)
    bytes_closed: int = 0      # size of rotated-out files
    syncs: int = 0             # fdatasyncs that succeeded (what was flushed is on disk, survives a power loss)
    sync_failures: int = 0     # fdatasyncs that failed (EIO, EINVAL ...): recording went on


_COMPRESSION = ("zstd", "lz4", "none")


class McapRecorder:
    """Writes raw bus samples to MCAP (thread-safe: one lock around the writer).

    ``path``: the first file; with rotation (``rotate_bytes`` / ``rotate_seconds``)
    the next ones are ``STEM.001.mcap``, ``STEM.002.mcap``, ... next to it.
    """

    def __init__(self, path: str | os.PathLike, *, metadata: dict[str, str] | None = None,
                 vehicle_toml: bytes | None = None, vehicle_toml_name: str = "vehicle.toml",
                 attachments: list[tuple[str, str, bytes]] | None = None,
                 chunk_bytes: int = 256 * 1024, flush_interval: float = 0.25,
                 rotate_bytes: int | None = None, rotate_seconds: float | None = None,
                 foxglove_rate: float = 50.0, compression: str = "zstd"):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression {compression!r}: expected one of {', '.join(_COMPRESSION)}")
        if not chunk_bytes > 0:
            raise ValueError(f"chunk_bytes = {chunk_bytes!r}: expected > 0")
        if not flush_interval > 0:
            raise ValueError(f"flush_interval = {flush_interval!r}: expected > 0 s")
        self.base = Path(path)
        self.metadata = dict(metadata or {})
        self.vehicle_toml = vehicle_toml
        self.vehicle_toml_name = vehicle_toml_name
        self.attachments = list(attachments or [])     # (name, media type, data): the scenario file, ...
        self.chunk_bytes = int(chunk_bytes)
        self.flush_ns = int(flush_interval * 1e9)
        self.rotate_bytes = int(rotate_bytes) if rotate_bytes else None
        self.rotate_ns = int(rotate_seconds * 1e9) if rotate_seconds else None
        # no Foxglove channels: a period no receive time reaches
        self.fox_period_ns = int(1e9 / foxglove_rate) if foxglove_rate and foxglove_rate > 0 else 1 << 80
        self.compression = compression
        self.stats = WriterStats()
        self.channels: dict[str, ChannelStats] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._clock_t_ns = 0        # latest t of the simulator's clock/state samples (ns)
        self._any_t_ns = 0          # latest t of any other sample (ns)
        self.on_disk_t_ns = 0       # last_t_ns when the last chunk closed (on disk; survives a kill)
        self._clock_seen = False
        self._index = 0
        self.rotate_error: OSError | None = None   # why the next file of a rotation could not be opened
        self.rotate_failures = 0                   # attempts that failed
        self.rotate_resumed = 0                    # times rotation worked again after failing
        self._rotate_retry_ns = 0
        self.dead: OSError | None = None           # the next file was created but could not be written
        self._unfinished: Path | None = None       # a file whose finishing failed (not valid: recover it)
        self.finished_files: list[str] = []        # files closed complete (summary + footer)
        self.sync_ns = int(SYNC_INTERVAL_S * 1e9)
        self._last_sync_ns = -(1 << 62)           # the first flush syncs at once
        self.sync_error: OSError | None = None     # the first fdatasync that failed
        self._w = None
        self._open_file()

    # -- files --------------------------------------------------------------
    def _file_path(self, index: int) -> Path:
        if index == 0:
            return self.base
        name = self.base.name
        stem = name[:-5] if name.endswith(".mcap") else name
        return self.base.with_name(f"{stem}.{index:03d}.mcap")

    def _open_file(self, fh=None) -> None:
        """Make file ``self._index`` the current one (``fh``: already opened for it).  On an
        OSError the file is closed and removed, and the recorder has no current file."""
        p = self._file_path(self._index)
        if fh is None:
            fh = self._create(p)
        try:
            w = FastWriter(fh, chunk_size=self.chunk_bytes, compression=self.compression)
            w.start(profile=PROFILE, library=f"{LIBRARY} {project_version()}")
            now = time.time_ns()
            md = dict(self.metadata)
            md["file_index"] = str(self._index)
            w.add_metadata("hil", md)
            if self.vehicle_toml is not None:
                w.add_attachment(create_time=now, log_time=now, name=self.vehicle_toml_name,
                                 media_type="application/toml", data=self.vehicle_toml)
            for name, media_type, data in self.attachments:
                w.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)
            fh.flush()
        except OSError as e:
            self._w = None              # no current file: what comes is counted as not written
            self.dead = e
            _discard(fh, p)
            if getattr(e, "filename", None) is None:
                e.filename = str(p)
            raise
        self._fh = fh
        self.path = p
        self.stats.files.append(str(p))
        self._w = w
        self._add = w.add_message
        self._hot: dict[str, tuple] = {}
        self._ch: dict[str, int] = {}
        self._rej_ch: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._file_t0: int | None = None
        self._last_flush = -(1 << 62)   # the first sample closes a chunk at once (and starts the clock)
        self._pending = 0
        self._synced = 0                # bytes of this file made durable by the last fdatasync
        self._dir_synced = False        # its folder synced (the file's name is durable)
        self._last_fox = -(1 << 62)

    @staticmethod
    def _create(p: Path):
        p.parent.mkdir(parents=True, exist_ok=True)
        return open(p, "wb")

    def _rotate_due(self, now_ns: int) -> bool:
        if self.rotate_bytes and self._w.tell() >= self.rotate_bytes:
            return True
        if self.rotate_ns and self._file_t0 is not None and now_ns - self._file_t0 >= self.rotate_ns:
            return True
        return False

    def _rotate(self, now_ns: int | None = None) -> None:
        """Start the next file.  It is opened before the current one is finished: if it
        cannot be (an unwritable or vanished folder), the current file goes on (nothing
        lost), ``rotate_error`` says why, and the next attempt is ROTATE_RETRY_S later."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        if now_ns < self._rotate_retry_ns:
            return
        nxt = self._file_path(self._index + 1)
        try:
            fh = self._create(nxt)
        except OSError as e:
            if getattr(e, "filename", None) is None:
                e.filename = str(nxt)
            self.rotate_error = e
            self.rotate_failures += 1
            self._rotate_retry_ns = now_ns + int(ROTATE_RETRY_S * 1e9)
            return
        try:
            self._finish_file()
        except BaseException:
            _discard(fh, nxt)           # the current file could not be finished: no empty next one
            raise
        if self.rotate_error is not None:
            self.rotate_resumed += 1
        self.rotate_error = None
        self._index += 1
        self._open_file(fh)

    def _finish_file(self) -> None:
        w = self._w
        if w is None:                     # no current file (its opening failed), or finished already
            return
        pending, self._pending = self._pending, 0
        self.stats.received += pending
        self._w = None                    # (a second attempt after a failure would write into a closed file)
        self._unfinished = self.path
        w.finish()                        # (raises on a full disk: those samples are not on disk)
        self.stats.flushed += pending
        self.on_disk_t_ns = self.last_t_ns
        self.stats.bytes_closed += w.tell()
        self._sync(self._fh, w.written)   # a finished file is on disk before it is closed (never raises)
        self._fh.close()
        self._unfinished = None
        self.finished_files.append(str(self.path))

    # -- channels -----------------------------------------------------------------
    def _schema_id(self, name: str, schema: dict) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._w.register_schema(name=name, encoding="jsonschema",
                                          data=json.dumps(schema, separators=(",", ":")).encode())
            self._schemas[name] = sid
        return sid

    def _channel(self, key: str) -> int:
        topic = REGISTRY.for_key(key)
        meta = {}
        if topic is not None:
            sid = self._schema_id(topic.suffix, topic.json_schema())
            meta = {"topic": topic.suffix, "role": topic.role, "vehicle": key.split("/")[1]}
        else:
            sid = 0
        cid = self._w.register_channel(topic=key, message_encoding="msgpack", schema_id=sid, metadata=meta)
        self._ch[key] = cid
        if key not in self.channels:
            self.channels[key] = ChannelStats(key)
        return cid

    def _rejected_channel(self, key: str) -> int:
        """The channel of the samples of ``key`` that do not validate: same topic, no
        schema (they do not follow it), channel metadata ``rejected`` = ``"true"``."""
        cid = self._rej_ch.get(key)
        if cid is None:
            topic = REGISTRY.for_key(key)
            meta = {"topic": topic.suffix, "role": topic.role, "vehicle": key.split("/")[1]} if topic else {}
            meta[REJECTED_META] = "true"
            meta["why"] = "does not validate against the topic's declaration; kept as received"
            cid = self._rej_ch[key] = self._w.register_channel(topic=key, message_encoding="msgpack",
                                                              schema_id=0, metadata=meta)
        return cid

    def _fox_channels(self) -> tuple[int, int]:
        cid_tf = self._ch.get(TF_TOPIC)
        if cid_tf is None:
            s1 = self._schema_id(SCHEMA_FRAME_TRANSFORM, FRAME_TRANSFORM_SCHEMA)
            s2 = self._schema_id(SCHEMA_POSE_IN_FRAME, POSE_IN_FRAME_SCHEMA)
            cid_tf = self._w.register_channel(TF_TOPIC, "json", s1, {"derived_from": "simulator/state"})
            cid_pose = self._w.register_channel(POSE_TOPIC, "json", s2, {"derived_from": "simulator/state"})
            self._ch[TF_TOPIC], self._ch[POSE_TOPIC] = cid_tf, cid_pose
        return self._ch[TF_TOPIC], self._ch[POSE_TOPIC]

    # -- hot path -------------------------------------------------------------------
    def write(self, key: str, payload: bytes, recv_ns: int) -> None:
        """Record one raw sample received at wall time ``recv_ns`` (the hot path:
        keep it lean; per-channel counts and seq gaps are kept for the health)."""
        with self._lock:
            self._write_locked(key, payload, recv_ns)

    def write_batch(self, items, recv_ns: int) -> None:
        """Record the (key, payload) samples taken from the queue together at ``recv_ns``
        (poll mode): one lock and one clock reading for the batch.  On an OSError (the
        file cannot be written) the samples of the batch not yet handed to the writer
        are counted in ``lost`` (``not_written`` of the snapshot) before it is raised."""
        with self._lock:
            w = self._write_locked
            i = 0
            try:
                for key, payload in items:
                    i += 1
                    w(key, payload, recv_ns)
            except OSError:
                self.stats.lost += len(items) - i
                raise

    def _write_locked(self, key: str, payload: bytes, recv_ns: int) -> None:
        if self._w is None:             # no file to write into (a failure said already)
            if not self._closed:
                self.stats.lost += 1
            return
        ent = self._hot.get(key)
        if ent is None:
            if self._closed:
                return
            clock = is_clock_key(key)
            self._clock_seen = self._clock_seen or clock
            topic = REGISTRY.for_key(key)
            dec = Decoder(topic) if topic is not None else None
            ent = self._hot[key] = (self._channel(key), self.channels[key], clock,
                                    dec, dec.fast if dec is not None else None)
        cid, cs, clock, dec, fast = ent
        cs.count += 1
        hdr = None
        if dec is not None:             # a declared topic: the sample must validate
            try:
                if fast is None:        # (a topic with optional fields, health: its shape, in C)
                    if not _shape_ok(dec.topic, payload):
                        raise MS_ERRORS[0]
                else:
                    st = fast(payload)  # msgspec, in C: the clean sample, its header read off it
                    t, seq = st.t, st.seq
                    if seq >= 0:
                        hdr = (round(t * 1e9) if 0.0 < t < 1.8e10 else _t_ns(t)), seq
            except MS_ERRORS:
                try:
                    dec(payload)        # the declared path decides (an int for a float is fine)
                except Exception:
                    self._write_rejected(key, cs, payload, sample_header(payload), recv_ns)
                    return
        if hdr is None:
            hdr = sample_header(payload)
        if hdr is None:
            pub_ns = seq = 0
            cs.invalid += 1
            self.stats.invalid += 1
        else:
            pub_ns, seq = hdr
            if clock:
                if pub_ns > self._clock_t_ns:
                    self._clock_t_ns = pub_ns
            elif pub_ns > self._any_t_ns:
                self._any_t_ns = pub_ns
            last = cs.last_seq
            if last is None:
                if cs.first_seq is None:
                    cs.first_seq = seq
            elif seq != last + 1 and seq > last and seq - last - 1 <= MAX_GAP:
                cs.gaps += seq - last - 1       # (a jump beyond MAX_GAP: another publisher, as the runtime counts it)
            cs.last_seq = seq
        self._add(cid, recv_ns, payload, pub_ns, seq & _U32)
        self._pending += 1
        if recv_ns - self._last_flush >= self.flush_ns:
            self._flush_locked(recv_ns)
        if recv_ns - self._last_fox >= self.fox_period_ns and key.endswith("/simulator/state"):
            self._last_fox = recv_ns
            self._write_foxglove(payload, recv_ns, pub_ns)

    def _write_rejected(self, key: str, cs: ChannelStats, payload: bytes, hdr, recv_ns: int) -> None:
        """Keep a sample that does not validate, on its key's rejected channel: publish
        time and sequence as read (0 without), out of the seq and sim-time accounting."""
        cs.rejected += 1
        self.stats.rejected += 1
        if hdr is None:
            cs.invalid += 1
            self.stats.invalid += 1
            self.stats.invalid_rejected += 1
            pub_ns = seq = 0
        else:
            pub_ns, seq = hdr
        self._add(self._rejected_channel(key), recv_ns, payload, pub_ns, seq & _U32)
        self._pending += 1
        if recv_ns - self._last_flush >= self.flush_ns:
            self._flush_locked(recv_ns)

    def _write_foxglove(self, payload: bytes, recv_ns: int, pub_ns: int) -> None:
        try:
            s = msgpack.unpackb(payload, raw=False)
        except Exception:
            return
        if not isinstance(s, dict):
            return
        msgs = foxglove_messages(s, pub_ns)
        if msgs is None:
            return
        cid_tf, cid_pose = self._fox_channels()
        self._w.add_message(cid_tf, recv_ns, msgs[0], pub_ns, 0)
        self._w.add_message(cid_pose, recv_ns, msgs[1], pub_ns, 0)
        self.stats.foxglove += 2

    # -- flushing ---------------------------------------------------------------------
    def _flush_locked(self, now_ns: int) -> None:
        if self._file_t0 is None and self._pending:
            self._file_t0 = self._w.chunk_start_time
        self._w.flush()   # closes the chunk in progress and flushes the stream to the OS
        self.stats.flushed += self._pending
        self.stats.received += self._pending
        self.on_disk_t_ns = self.last_t_ns
        self.stats.chunks += 1 if self._pending else 0
        self._pending = 0
        self._last_flush = now_ns
        if self._rotate_due(now_ns):
            self._rotate(now_ns)
        self._sync_if_due(now_ns)

    # -- durability ---------------------------------------------------------------------
    def _sync_if_due(self, now_ns: int) -> None:
        """fdatasync what was flushed of the current file when it is not synced yet and
        SYNC_INTERVAL_S has passed since the last sync (or the clock stepped back)."""
        w = self._w
        if w is None or w.written == self._synced:
            return
        d = now_ns - self._last_sync_ns
        if d >= self.sync_ns or d < -self.sync_ns:
            self._last_sync_ns = now_ns
            self._sync(self._fh, w.written)

    def _sync(self, fh, written: int) -> bool:
        """fdatasync the file (and its folder, once): False, counted and kept, on an OSError."""
        try:
            _fdatasync(fh.fileno())
            if not self._dir_synced:
                _sync_dir(self.path.parent)
                self._dir_synced = True
        except OSError as e:
            self.stats.sync_failures += 1
            if self.sync_error is None:
                if getattr(e, "filename", None) is None:
                    e.filename = str(self.path)
                self.sync_error = e
            return False
        self.stats.syncs += 1
        self._synced = written
        return True

    def tick(self, now_ns: int | None = None) -> None:
        """Call periodically (e.g. every 50 ms): closes the chunk when the
        flush interval has passed with no new sample to trigger it, and syncs
        what was flushed once SYNC_INTERVAL_S has passed since the last sync."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        with self._lock:
            if self._closed:
                return
            if self._w is None:
                return
            if self._pending and now_ns - self._last_flush >= self.flush_ns:
                self._flush_locked(now_ns)
            elif self.rotate_ns and self._w is not None and self._rotate_due(now_ns):
                self._rotate(now_ns)
            self._sync_if_due(now_ns)       # (what an idle recorder flushed last)

    def flush(self) -> None:
        with self._lock:
            if not self._closed and self._w is not None:
                self._flush_locked(time.time_ns())

    @property
    def last_t_ns(self) -> int:
        """Latest simulation time seen (ns): the simulator's clock/state t once any was
        recorded (a sample sent ahead of the clock does not move it), else any sample's t."""
        return self._clock_t_ns if self._clock_seen else self._any_t_ns

    def close(self) -> None:
        """Write the summary and footer (the file is then complete)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._hot = {}
            self._finish_file()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def snapshot(self) -> dict:
        with self._lock:
            st = self.stats
            received = st.received + self._pending + st.lost
            return {"received": received, "written": received - st.lost + st.foxglove, "invalid": st.invalid,
                    "rejected": st.rejected,
                    # every sample the recorder could not take as valid: rejected, and those without
                    # t/seq on a key of no declared topic (the health's "rejected")
                    "bad": st.rejected + st.invalid - st.invalid_rejected,
                    # samples received that are not in a closed chunk of a file (after a write failure)
                    "not_written": received - st.flushed,
                    "rejected_by_key": {k: c.rejected for k, c in self.channels.items() if c.rejected},
                    "finished_files": list(self.finished_files),
                    "rotate_error": (f"{self.rotate_error.filename}: {self.rotate_error.strerror or self.rotate_error}"
                                     if self.rotate_error is not None else None),
                    "flushed": st.flushed, "foxglove": st.foxglove, "chunks": st.chunks,
                    # fdatasyncs: done, failed (recording went on), the first failure
                    "syncs": st.syncs, "sync_failures": st.sync_failures,
                    "sync_error": (f"{self.sync_error.filename}: {self.sync_error.strerror or self.sync_error}"
                                   if self.sync_error is not None else None),
                    "files": list(st.files), "channels": len(self.channels),
                    "gaps": sum(c.gaps for c in self.channels.values()),
                    "counts": {k: c.count for k, c in self.channels.items()},   # samples written, per key
                    # channels whose first recorded sample is not seq 0: (key, first seq)
                    "late_start": sorted((k, c.first_seq) for k, c in self.channels.items() if c.first_seq)}
