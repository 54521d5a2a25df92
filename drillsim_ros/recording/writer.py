"""Crash-tolerant MCAP recorder writing what ``ros2 bag record -s mcap`` (Jazzy) writes.

File layout (https://mcap.dev/spec, profile ``ros2``):

- Header ``profile="ros2"``, library ``drillsim_ros <version>``.
- Schema per message type: name ``pkg/msg/Name``, encoding ``ros2msg``, data = complete
  concatenated definition (``schemas.full_definition``, byte-identical to rosbag2's).
- Channel per topic: message encoding ``cdr``, metadata ``offered_qos_profiles`` (rosbag2 v9 YAML)
  and ``topic_type_hash`` (``RIHS01_...``). Schemas and channels are written to the data section
  (outside chunks) as soon as ``add_topic`` is called, so a truncated file keeps them.
- Messages (CDR bytes from ``rclpy.serialization.serialize_message``) in zstd-compressed chunks
  (with CRC32 of the uncompressed data), each followed by its message index records.
- On ``close()``: a ``rosbag2`` metadata record with ``serialized_metadata`` (rosbag2 Jazzy
  ``BagMetadata`` YAML, version 9, ``ros_distro: jazzy``), Data End, then the summary (schemas,
  channels, statistics, chunk indexes, metadata index, summary offsets) and the footer.

Time convention: ``log_time`` is the caller's timestamp in ns (the sim node passes the sim-clock
time at which the message is published, i.e. ``/clock``, not the wall clock); ``publish_time``
defaults to ``log_time``. ``sequence`` is a per-channel counter starting at 1.

Durability: the file is ``<path>.part`` until ``close()`` renames it to ``<path>``. Every
``flush_interval_s`` the open chunk is closed (whatever its size), written, flushed and fsync'ed,
so a SIGKILL or power loss loses at most about ``flush_interval_s`` of messages; the ``.part``
file is then recovered with ``python -m drillsim_ros replay --recover IN.mcap.part OUT.mcap``
(``reader.recover``). A ``.part`` left by an earlier crash is never overwritten: it is moved to
``<path>.part.N`` (with a warning). An existing ``<path>`` is replaced when the recording closes.

Threading: ``write()`` only serialises the message and appends one record to an in-memory chunk
under a short lock (a few µs; no I/O, no compression). A daemon writer thread compresses, writes
and fsyncs. I/O failures never raise in ``write()``: they set ``error`` and the messages that can
no longer be stored are counted in ``dropped``.
"""

from __future__ import annotations

import atexit
import os
import struct
import sys
import threading
import time
import warnings
import zlib
from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message

from . import mcap_format as fmt
from .qos import qos_yaml
from .schemas import full_definition, message_class, normalize_type, type_hash

ROS_DISTRO = "jazzy"
_F64 = struct.Struct("<d")
_LITTLE = sys.byteorder == "little"
_HEAD, _OP_MESSAGE, _FIXED = fmt.MESSAGE_HEAD, fmt.OP_MESSAGE, fmt.MESSAGE_FIXED
_CDR_LE = b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header


_II = struct.Struct("<iI")


def _encode_float64(msg: Any) -> bytes:
    return _CDR_LE + _F64.pack(msg.data)


def _encode_clock(msg: Any) -> bytes:
    c = msg.clock
    return _CDR_LE + _II.pack(c.sec, c.nanosec)


# byte-identical to rclpy.serialization.serialize_message for these fixed-layout types (tested),
# 3-5x cheaper; everything else goes through serialize_message
_FAST_ENCODERS = {"std_msgs/msg/Float64": _encode_float64, "rosgraph_msgs/msg/Clock": _encode_clock}


def _library() -> str:
    try:
        from drillsim_ros import __version__
    except ImportError:  # pragma: no cover
        __version__ = "0"
    return f"drillsim_ros {__version__} (rosbag2_storage_mcap layout)"


def _compressor(kind: str):  # -> Callable[[bytes], bytes]
    if kind == "":
        return lambda b: b
    if kind == "zstd":
        try:
            import zstandard
            c = zstandard.ZstdCompressor(level=3)
            return c.compress
        except ImportError:  # pragma: no cover - mcap's reader needs zstandard anyway
            from backports import zstd
            return lambda b: zstd.compress(b, level=3)
    if kind == "lz4":
        import lz4.frame
        return lz4.frame.compress
    raise ValueError(f"unsupported chunk compression {kind!r} (use 'zstd', 'lz4' or '')")


@dataclass
class _Channel:
    id: int
    topic: str
    msg_type: str
    cls: type | None
    encode: Any  # msg -> CDR bytes
    seq: int = 0  # messages accepted (the MCAP sequence is this modulo 2**32)


@dataclass
class _Chunk:
    """Uncompressed chunk being filled by write()."""
    buf: bytearray = field(default_factory=bytearray)
    index: dict[int, array] = field(default_factory=dict)  # channel id -> [t0, off0, t1, off1, ...]
    n: int = 0


@dataclass
class RecorderStats:
    """Counters of a McapRecorder (messages, bytes written, chunks, dropped messages)."""
    messages: int
    dropped: int
    chunks: int
    bytes_written: int
    pending_bytes: int


class McapRecorder:
    """Record rclpy messages to ``path`` (an MCAP file rosbag2/rosbags/mcap_ros2 can read).

    Parameters: ``flush_interval_s`` (s) — maximum age of buffered data before it is written
    and fsync'ed; ``chunk_size`` (bytes, uncompressed) — a chunk is also closed when it gets this
    large; ``compression`` ``"zstd"`` (default), ``"lz4"`` or ``""``; ``fsync`` (default True);
    ``max_pending_bytes`` — backlog beyond which new messages are dropped (counted) instead of
    growing memory without bound; ``part_path`` — temporary name (default ``<path>.part``).
    """

    def __init__(self, path: str | os.PathLike[str], flush_interval_s: float = 1.0, *,
                 chunk_size: int = 768 * 1024, compression: str = "zstd", fsync: bool = True,
                 max_pending_bytes: int = 256 * 1024 * 1024, custom_data: Mapping[str, str] | None = None,
                 part_path: str | os.PathLike[str] | None = None):
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be > 0, got {chunk_size!r}")
        self.path = Path(path)
        self.part_path = Path(part_path) if part_path else self.path.with_name(self.path.name + ".part")
        self.flush_interval_s = float(flush_interval_s)
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self._compress = _compressor(compression)
        self._fsync = fsync
        self._max_pending = int(max_pending_bytes)
        self.custom_data = dict(custom_data or {})
        self.error: BaseException | None = None

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.moved_aside: Path | None = None
        if self.part_path.exists():  # left by a crashed run: keep it for recovery, never overwrite
            n = 1
            while self.part_path.with_name(f"{self.part_path.name}.{n}").exists():
                n += 1
            self.moved_aside = self.part_path.with_name(f"{self.part_path.name}.{n}")
            os.replace(self.part_path, self.moved_aside)
            warnings.warn(f"{self.part_path} existed (crashed recording?); moved to {self.moved_aside}; "
                          "recover it with: python -m drillsim_ros replay --recover "
                          f"{self.moved_aside} OUT.mcap", stacklevel=2)
        self._fh = open(self.part_path, "wb")  # closed in close()
        self._pos = 0
        self._emit(fmt.MAGIC + fmt.header("ros2", _library()))
        self._fh.flush()  # a .part file is a valid MCAP prefix from the start

        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._chunk = _Chunk()
        self._outbox: list[Any] = []  # bytes (raw records) or _Chunk, in file order
        self._pending = 0
        self._reject = False  # closing, failed or backlog too large: write() drops (counted)
        self._closing = False
        self._closed = False
        self._close_lock = threading.Lock()
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, tuple[int, bytes]] = {}  # type -> (id, schema record)
        self._channel_records: list[bytes] = []
        self._qos_yaml: dict[str, str] = {}
        self._hash: dict[str, str] = {}
        self._chunk_indexes: list[bytes] = []
        self._n_chunks = 0
        self._dropped = 0
        self._msg_start = -1
        self._msg_end = 0

        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # ------------------------------------------------------------------ public API
    def add_topic(self, topic: str, msg_type: str, qos: QoSProfile | None = None,
                  offered_qos: list[QoSProfile] | None = None) -> None:
        """Declare a topic before writing to it. ``msg_type`` like ``"std_msgs/msg/Float64"``.

        ``qos`` is the publisher's (or subscription's) profile, stored as ``offered_qos_profiles``
        (``offered_qos`` gives several). Re-adding the same topic with the same type is a no-op.
        """
        msg_type = normalize_type(msg_type)
        if not topic.startswith("/"):
            raise ValueError(f"topic must be an absolute name like '/bit/speed', got {topic!r}")
        profiles = list(offered_qos) if offered_qos else [qos if qos is not None else QoSProfile(depth=10)]
        with self._lock:
            old = self._channels.get(topic)
        if old is not None:
            if old.msg_type != msg_type:
                raise ValueError(f"topic {topic!r} already recorded as {old.msg_type}, not {msg_type}")
            return
        definition = full_definition(msg_type)  # raises if not installed: nothing gets recorded half
        meta = {"offered_qos_profiles": qos_yaml(profiles), "topic_type_hash": type_hash(msg_type)}
        self.add_channel_raw(topic, msg_type, "ros2msg", definition.encode("utf-8"), "cdr", meta)

    def add_channel_raw(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                        message_encoding: str, metadata: Mapping[str, str]) -> None:
        """Declare a topic from already-encoded schema/channel fields (used by ``recover``)."""
        try:
            cls: type | None = message_class(schema_name) if message_encoding == "cdr" else None
        except (ImportError, ValueError):
            cls = None
        with self._lock:
            if self._closing:
                raise RuntimeError("recorder is closed")
            if topic in self._channels:
                return
            raw = b""
            if schema_name not in self._schemas:
                sid = len(self._schemas) + 1
                rec = fmt.schema(sid, schema_name, schema_encoding, bytes(schema_data))
                self._schemas[schema_name] = (sid, rec)
                raw += rec
            sid = self._schemas[schema_name][0]
            cid = len(self._channels) + 1
            crec = fmt.channel(cid, sid, topic, message_encoding, dict(metadata))
            self._channel_records.append(crec)
            self._qos_yaml[topic] = metadata.get("offered_qos_profiles", "")
            self._hash[topic] = metadata.get("topic_type_hash", "")
            raw += crec
            self._outbox.append(raw)
            self._channels[topic] = _Channel(cid, topic, schema_name, cls,
                                             _FAST_ENCODERS.get(schema_name, serialize_message))
        self._wake.set()

    def write(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one message (rclpy message instance, or its CDR ``bytes``). Thread-safe, no I/O.

        Raises KeyError for an undeclared topic, TypeError for a message of the wrong type and
        ValueError for a negative time; never raises for I/O problems (see ``error``/``dropped``).
        """
        ch = self._channels.get(topic)
        if ch is None:
            raise KeyError(f"topic {topic!r} was not declared with add_topic()")
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
        elif ch.cls is not None and type(msg) is not ch.cls:
            raise TypeError(f"topic {topic!r} records {ch.msg_type}, got {type(msg).__name__}")
        else:
            data = ch.encode(msg)
        pub = log_time_ns if publish_time_ns is None else publish_time_ns
        with self._lock:
            if self._reject:
                self._dropped += 1
                return
            c = self._chunk
            idx = c.index.get(ch.id)
            if idx is None:
                idx = c.index[ch.id] = array("Q")
            off = len(c.buf)
            try:
                c.buf += _HEAD.pack(_OP_MESSAGE, _FIXED + len(data), ch.id, (ch.seq + 1) & 0xFFFFFFFF,
                                    log_time_ns, pub) + data
            except struct.error as exc:
                raise ValueError(f"times must be integers in [0, 2**64) ns, got {log_time_ns!r}, {pub!r}"
                                 ) from exc
            idx.append(log_time_ns)
            idx.append(off)
            ch.seq += 1
            c.n += 1
            if off >= self.chunk_size:  # full: hand it to the writer thread (O(1), no I/O here)
                self._seal_locked()
                self._wake.set()

    @property
    def topics(self) -> dict[str, str]:
        """Declared topics -> message types."""
        return {t: c.msg_type for t, c in self._channels.items()}

    @property
    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(sum(c.seq for c in self._channels.values()), self._dropped,
                                 self._n_chunks, self._pos, self._pending + len(self._chunk.buf))

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Write everything buffered so far to disk now (blocks until done)."""
        done = threading.Event()
        with self._lock:
            if self._closing:
                return
            self._seal_locked()
            self._outbox.append(done)
        self._wake.set()
        done.wait(30.0)

    def close(self) -> None:
        """Finish the file: last chunk, rosbag2 metadata, summary, footer; rename ``.part``. Idempotent."""
        with self._close_lock:
            if self._closed:
                return
            with self._lock:
                self._closing = self._reject = True
            self._wake.set()
            self._thread.join()
            try:
                if self.error is None:
                    self._finish()
                    self._fh.flush()
                    if self._fsync:
                        os.fsync(self._fh.fileno())
                self._fh.close()
                if self.error is None:
                    os.replace(self.part_path, self.path)
                    _fsync_dir(self.path.parent)
            except OSError as exc:
                self.error = exc
            finally:
                self._closed = True
                atexit.unregister(self.close)
            if self.error is not None:
                raise OSError(f"recording {self.path} failed: {self.error}; "
                              f"recover with: python -m drillsim_ros replay --recover "
                              f"{self.part_path} {self.path}") from self.error

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writer thread
    def _seal_locked(self) -> None:
        c = self._chunk
        if c.n:
            self._outbox.append(c)
            self._pending += len(c.buf)
            self._chunk = _Chunk()
            self._reject = self._closing or self.error is not None or self._pending > self._max_pending

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        while True:
            self._wake.wait(max(0.0, next_flush - time.monotonic()))
            self._wake.clear()
            now = time.monotonic()
            with self._lock:
                closing = self._closing
                flush_due = closing or now >= next_flush
                if flush_due or len(self._chunk.buf) >= self.chunk_size:
                    self._seal_locked()
                items, self._outbox = self._outbox, []
            done = 0
            try:
                if self.error is None:
                    for item in items:
                        if isinstance(item, _Chunk):
                            self._write_chunk(item)
                            with self._lock:
                                self._pending -= len(item.buf)
                                self._reject = (self._closing or self.error is not None
                                                or self._pending > self._max_pending)
                        elif isinstance(item, threading.Event):
                            self._sync()
                        else:
                            self._emit(item)
                        done += 1
                    if flush_due:
                        self._sync()
            except Exception as exc:  # disk full, I/O error, ...: stop writing, keep the sim running
                with self._lock:
                    self.error = exc
                    self._reject = True
            finally:
                lost = sum(x.n for x in items[done:] if isinstance(x, _Chunk))
                if lost:
                    with self._lock:
                        self._dropped += lost
                for item in items:
                    if isinstance(item, threading.Event):
                        item.set()
            if flush_due:
                next_flush = now + self.flush_interval_s
            if closing:
                return

    def _sync(self) -> None:
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())

    def _emit(self, data: bytes) -> None:
        self._fh.write(data)
        self._pos += len(data)

    def _write_chunk(self, c: _Chunk) -> None:
        raw = bytes(c.buf)
        payload = self._compress(raw)
        crc = zlib.crc32(raw)
        entries: dict[int, bytes] = {}
        start, end = -1, 0
        for cid in sorted(c.index):
            a = c.index[cid]
            ts = a[0::2]
            lo, hi = min(ts), max(ts)
            if _LITTLE and ts == array("Q", sorted(ts)):
                body = a.tobytes()  # already the wire layout: (log_time u64, offset u64) pairs
            else:  # message indexes are sorted by log time
                body = b"".join(struct.pack("<QQ", t, o) for t, o in sorted(zip(ts, a[1::2], strict=True)))
            entries[cid] = body
            start = lo if start < 0 else min(start, lo)
            end = max(end, hi)
        rec = fmt.chunk(start, end, len(raw), crc, self.compression, payload)
        chunk_offset = self._pos
        self._emit(rec)
        index_start = self._pos
        offsets: dict[int, int] = {}
        parts = []
        o = index_start
        for cid, body in entries.items():
            offsets[cid] = o
            parts.append(fmt.message_index_raw(cid, body))
            o += len(parts[-1])
        self._emit(b"".join(parts))
        self._n_chunks += 1
        self._chunk_indexes.append(fmt.chunk_index(
            start, end, chunk_offset, len(rec), offsets, self._pos - index_start,
            self.compression, len(payload), len(raw)))
        if self._msg_start < 0 or start < self._msg_start:
            self._msg_start = start
        self._msg_end = max(self._msg_end, end)

    # ------------------------------------------------------------------ summary
    def _finish(self) -> None:
        counts = {c.id: c.seq for c in self._channels.values()}
        n_msgs = sum(counts.values())
        start = self._msg_start if self._msg_start >= 0 else 0
        end = self._msg_end
        topics = [(c.topic, c.msg_type, self._qos_yaml[c.topic], self._hash[c.topic], c.seq)
                  for c in self._channels.values()]
        meta_text = bag_metadata_yaml(self.path.name, start, end, n_msgs, topics, self.custom_data)
        meta_rec = fmt.metadata("rosbag2", {"serialized_metadata": meta_text})
        meta_off = self._pos
        self._emit(meta_rec)
        self._emit(fmt.data_end(0))
        write_summary(self, [rec for _, rec in self._schemas.values()], self._channel_records,
                      fmt.statistics(n_msgs, len(self._schemas), len(self._channels), 1, self._n_chunks,
                                     start, end, counts),
                      self._chunk_indexes, [fmt.metadata_index(meta_off, len(meta_rec), "rosbag2")])


def write_summary(w: Any, schemas: list[bytes], channels: list[bytes], stats: bytes,
                  chunk_indexes: list[bytes], metadata_indexes: list[bytes]) -> None:
    """Summary section, summary offsets and footer (``w`` has ``_emit`` and ``_pos``)."""
    summary_start = w._pos
    groups: list[tuple[int, int, int]] = []
    buf = bytearray()
    for op, recs in ((fmt.OP_SCHEMA, schemas), (fmt.OP_CHANNEL, channels), (fmt.OP_STATISTICS, [stats]),
                     (fmt.OP_CHUNK_INDEX, chunk_indexes), (fmt.OP_METADATA_INDEX, metadata_indexes)):
        if recs:
            g0 = summary_start + len(buf)
            for r in recs:
                buf += r
            groups.append((op, g0, summary_start + len(buf) - g0))
    offsets_start = summary_start + len(buf)
    for op, g0, glen in groups:
        buf += fmt.summary_offset(op, g0, glen)
    buf += fmt.footer_head(summary_start, offsets_start)
    crc = zlib.crc32(bytes(buf))
    buf += struct.pack("<I", crc) + fmt.MAGIC
    w._emit(bytes(buf))


def bag_metadata_yaml(file_name: str, start_ns: int, end_ns: int, message_count: int,
                      topics: list[tuple[str, str, str, str, int]],
                      custom_data: Mapping[str, str] | None = None) -> str:
    """rosbag2 Jazzy ``BagMetadata`` (version 9) as ``YAML::Dump`` writes it into MCAP.

    ``topics``: (name, type, offered_qos_profiles YAML, type hash, message count).
    """

    duration = max(0, end_ns - start_ns) if message_count else 0
    start = start_ns if message_count else 0
    doc = {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": message_count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": typ, "serialization_format": "cdr",
                                "offered_qos_profiles": _qos_list(qos),
                                "type_description_hash": th},
             "message_count": n}
            for name, typ, qos, th, n in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": message_count}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }
    return fmt.dump_yaml(doc)


def _qos_list(text: str) -> list:
    import yaml
    try:
        data = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return data if isinstance(data, list) else []


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
