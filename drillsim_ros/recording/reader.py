"""Read MCAP recordings (complete or truncated) and recover ``.part`` files.

- ``read_messages(path, topics=None)``: ``(topic, msg_type, log_time_ns, msg)`` with deserialised
  rclpy messages, in log-time order for complete files (``mcap`` library, summary-indexed) and in
  file order for truncated ones (tolerant stream scan, which is time order for our recorder).
- ``read_raw(path, topics=None)``: same with ``RawMessage`` (CDR bytes + channel info), for replay.
- ``scan(path)``: tolerant record stream: stops at the first incomplete record, skips a chunk whose
  CRC or decompression fails, never raises on truncation.
- ``recover(src, dst)``: rewrite every complete chunk/message of a truncated file as a valid,
  indexed MCAP with a fresh rosbag2 metadata record.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from rclpy.serialization import deserialize_message

from . import mcap_format as fmt
from .schemas import message_class


class RecordingError(RuntimeError):
    """A file that is not a readable MCAP recording."""


@dataclass(frozen=True)
class ChannelInfo:
    """One recorded topic: id, topic, type, encodings, channel metadata, full definition."""
    id: int
    topic: str
    msg_type: str
    message_encoding: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]

    @property
    def offered_qos_profiles(self) -> str:
        return self.metadata.get("offered_qos_profiles", "")

    @property
    def type_hash(self) -> str:
        return self.metadata.get("topic_type_hash", "")


@dataclass(frozen=True)
class RawMessage:
    """A recorded message: channel, sequence, log/publish time (ns) and CDR bytes."""
    channel: ChannelInfo
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class ScanResult:
    """Outcome of a tolerant scan (filled while iterating ``scan``)."""
    complete: bool = False          # footer reached
    truncated_at: int | None = None  # offset of the first incomplete record
    bad_chunks: int = 0              # chunks skipped (CRC/decompression failure)
    chunks: int = 0
    profile: str = ""
    library: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


# ------------------------------------------------------------------ low-level parsing
def _str(b: memoryview, o: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, o)
    o += 4
    if o + n > len(b):
        raise ValueError("string past end of record")
    return bytes(b[o:o + n]).decode("utf-8"), o + n


def _map(b: memoryview, o: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", b, o)
    o += 4
    end = o + n
    out: dict[str, str] = {}
    while o < end:
        k, o = _str(b, o)
        v, o = _str(b, o)
        out[k] = v
    return out, end


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if kind == "":
        return data
    if kind == "zstd":
        try:
            import zstandard
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except ImportError:  # pragma: no cover
            from backports import zstd
            return zstd.decompress(data)
    if kind == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported compression {kind!r}")


def _records(buf: memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of complete records in an in-memory buffer (chunk payload)."""
    o, n = 0, len(buf)
    while o + 9 <= n:
        op, ln = struct.unpack_from("<BQ", buf, o)
        if o + 9 + ln > n:
            return
        yield op, buf[o + 9:o + 9 + ln]
        o += 9 + ln


def scan(path: str | os.PathLike[str], result: ScanResult | None = None
         ) -> Iterator[tuple[str, Any]]:
    """Tolerant pass over an MCAP file; yields ``("schema"|"channel"|"message"|"metadata", obj)``.

    schema: ``(id, name, encoding, data)``; channel: ``(id, schema_id, topic, encoding, metadata)``;
    message: ``(channel_id, sequence, log_time, publish_time, data)``; metadata: ``(name, dict)``.
    Chunks are verified (CRC when non-zero) and their messages yielded only if the whole chunk is
    intact. Raises RecordingError only if the file does not start with the MCAP magic.
    """
    res = result if result is not None else ScanResult()
    with open(path, "rb") as fh:
        if fh.read(8) != fmt.MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (bad magic)")
        yield from _scan_stream(fh, res)


def _inner(op: int, body: memoryview) -> tuple[str, Any] | None:
    if op == fmt.OP_MESSAGE:
        cid, seq, lt, pt = struct.unpack_from("<HIQQ", body, 0)
        return "message", (cid, seq, lt, pt, bytes(body[fmt.MESSAGE_FIXED:]))
    if op == fmt.OP_SCHEMA:
        (sid,) = struct.unpack_from("<H", body, 0)
        name, o = _str(body, 2)
        enc, o = _str(body, o)
        (n,) = struct.unpack_from("<I", body, o)
        return "schema", (sid, name, enc, bytes(body[o + 4:o + 4 + n]))
    if op == fmt.OP_CHANNEL:
        cid, sid = struct.unpack_from("<HH", body, 0)
        topic, o = _str(body, 4)
        enc, o = _str(body, o)
        meta, o = _map(body, o)
        return "channel", (cid, sid, topic, enc, meta)
    if op == fmt.OP_METADATA:
        name, o = _str(body, 0)
        meta, o = _map(body, o)
        return "metadata", (name, meta)
    return None


def _scan_stream(fh: BinaryIO, res: ScanResult) -> Iterator[tuple[str, Any]]:
    while True:
        pos = fh.tell()
        head = fh.read(9)
        if len(head) < 9:
            if head:
                res.truncated_at = pos
            elif not res.complete:
                res.truncated_at = pos
            return
        op, ln = struct.unpack("<BQ", head)
        if op == 0 or ln > 1 << 40:  # zero fill or garbage after a crash
            res.truncated_at = pos
            return
        body = fh.read(ln)
        if len(body) < ln:
            res.truncated_at = pos
            return
        mv = memoryview(body)
        try:
            if op == fmt.OP_HEADER:
                res.profile, o = _str(mv, 0)
                res.library, _ = _str(mv, o)
            elif op == fmt.OP_FOOTER:
                res.complete = True
                return
            elif op == fmt.OP_DATA_END:
                res.complete = True  # the rest is the (redundant) summary
                return
            elif op == fmt.OP_CHUNK:
                _, _, usize, crc = struct.unpack_from("<QQQI", mv, 0)
                comp, o = _str(mv, 28)
                (clen,) = struct.unpack_from("<Q", mv, o)
                payload = bytes(mv[o + 8:o + 8 + clen])
                try:
                    raw = _decompress(comp, payload, usize)
                    if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
                        raise ValueError("chunk size/CRC mismatch")
                except Exception:  # corrupt chunk: skip it, keep going
                    res.bad_chunks += 1
                    continue
                res.chunks += 1
                for iop, ibody in _records(memoryview(raw)):
                    item = _inner(iop, ibody)
                    if item is not None:
                        yield item
            else:
                item = _inner(op, mv)
                if item is not None:
                    if item[0] == "metadata":
                        res.metadata[item[1][0]] = item[1][1]
                    yield item
        except (struct.error, ValueError, UnicodeDecodeError):
            res.truncated_at = pos
            return


# ------------------------------------------------------------------ high-level reading
def _has_footer(path: str | os.PathLike[str]) -> bool:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() < 8 + 37:
                return False
            fh.seek(-8, os.SEEK_END)
            return fh.read(8) == fmt.MAGIC
    except OSError:
        return False


def channels(path: str | os.PathLike[str]) -> dict[str, ChannelInfo]:
    """Topics of a recording (complete or truncated) -> ChannelInfo."""
    out: dict[str, ChannelInfo] = {}
    if _has_footer(path):
        try:
            from mcap.reader import make_reader
            with open(path, "rb") as fh:
                summary = make_reader(fh).get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    sc = summary.schemas.get(ch.schema_id)
                    out[ch.topic] = ChannelInfo(ch.id, ch.topic, sc.name if sc else "", ch.message_encoding,
                                                sc.encoding if sc else "", bytes(sc.data) if sc else b"",
                                                dict(ch.metadata))
                return out
        except Exception:  # fall back to scanning
            out.clear()
    schemas: dict[int, tuple[str, str, bytes]] = {}
    for kind, obj in scan(path):
        info = _track_definition(kind, obj, schemas)
        if info is not None:
            out[info.topic] = info
    return out


def _track_definition(kind: str, obj: tuple, schemas: dict[int, tuple[str, str, bytes]]
                      ) -> ChannelInfo | None:
    """Record a scanned schema in ``schemas``; turn a scanned channel into its ChannelInfo."""
    if kind == "schema":
        schemas[obj[0]] = (obj[1], obj[2], obj[3])
    elif kind == "channel":
        cid, sid, topic, enc, meta = obj
        name, senc, sdata = schemas.get(sid, ("", "", b""))
        return ChannelInfo(cid, topic, name, enc, senc, sdata, meta)
    return None


def read_raw(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
    """Recorded messages as RawMessage (CDR bytes), log-time order if the file is complete."""
    want = set(topics) if topics is not None else None
    if _has_footer(path):
        try:
            yield from _read_raw_chunked(path, want)
            return
        except _FallbackError:
            pass
        try:
            yield from _read_raw_indexed(path, want)
            return
        except _FallbackError:
            pass
    yield from _read_raw_scan(path, want)


class _FallbackError(Exception):
    pass


def _read_raw_indexed(path: str | os.PathLike[str], want: set[str] | None) -> Iterator[RawMessage]:
    from mcap.reader import make_reader
    infos: dict[int, ChannelInfo] = {}
    first = True
    with open(path, "rb") as fh:
        try:
            reader = make_reader(fh)
            it = reader.iter_messages(topics=sorted(want) if want is not None else None,
                                      log_time_order=True)
            for sc, ch, m in it:
                first = False
                info = infos.get(ch.id)
                if info is None:
                    info = infos[ch.id] = ChannelInfo(
                        ch.id, ch.topic, sc.name if sc else "", ch.message_encoding,
                        sc.encoding if sc else "", bytes(sc.data) if sc else b"", dict(ch.metadata))
                yield RawMessage(info, m.sequence, m.log_time, m.publish_time, bytes(m.data))
        except Exception as exc:
            if first:
                raise _FallbackError() from exc
            raise RecordingError(f"{path}: {exc}") from exc


def _chunk_messages(fh: BinaryIO, ci: Any, wanted: dict[int, ChannelInfo]
                    ) -> Iterator[tuple[int, int, int, int, bytes]]:
    """(log_time, channel_id, sequence, publish_time, data) of one chunk in log-time order.

    The order comes from the chunk's message index records (vectorised; ties keep file order),
    or from one pass over the record headers if the file has no message indexes. Messages are
    then decoded one at a time, so a large chunk costs no stall.
    """
    import numpy as np

    fh.seek(ci.chunk_start_offset)
    op, ln = struct.unpack("<BQ", fh.read(9))
    if op != fmt.OP_CHUNK:
        raise RecordingError(f"no chunk at offset {ci.chunk_start_offset}")
    mv = memoryview(fh.read(ln))
    _, _, usize, crc = struct.unpack_from("<QQQI", mv, 0)
    comp, o = _str(mv, 28)
    (clen,) = struct.unpack_from("<Q", mv, o)
    raw = _decompress(comp, bytes(mv[o + 8:o + 8 + clen]), usize)
    if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
        raise RecordingError(f"chunk at offset {ci.chunk_start_offset}: size/CRC mismatch")
    pairs = []
    if ci.message_index_offsets:
        for cid, off in ci.message_index_offsets.items():
            if cid not in wanted:
                continue
            fh.seek(off)
            iop, iln = struct.unpack("<BQ", fh.read(9))
            body = fh.read(iln)
            if iop != fmt.OP_MESSAGE_INDEX or len(body) != iln:
                raise RecordingError(f"bad message index at offset {off}")
            (n,) = struct.unpack_from("<I", body, 2)
            pairs.append(np.frombuffer(body, dtype="<u8", count=n // 8, offset=6).reshape(-1, 2))
    else:
        rows, pos = [], 0
        while pos + 9 + fmt.MESSAGE_FIXED <= usize:
            rop, rln = struct.unpack_from("<BQ", raw, pos)
            if rop == fmt.OP_MESSAGE:
                cid, lt = struct.unpack_from("<H4xQ", raw, pos + 9)
                if cid in wanted:
                    rows.append((lt, pos))
            pos += 9 + rln
        if rows:
            pairs.append(np.array(rows, dtype=np.uint64))
    if not pairs:
        return
    allp = np.concatenate(pairs)
    order = np.lexsort((allp[:, 1], allp[:, 0]))
    unpack = struct.Struct("<BQHIQQ").unpack_from
    for off in allp[order, 1].tolist():
        _, rln, cid, seq, lt, pt = unpack(raw, off)
        yield lt, cid, seq, pt, raw[off + 9 + fmt.MESSAGE_FIXED:off + 9 + rln]


def _read_raw_chunked(path: str | os.PathLike[str], want: set[str] | None) -> Iterator[RawMessage]:
    """Log-time-ordered read of a complete chunked file via its chunk and message indexes.

    Chunks are opened lazily in order of their start time and merged (k-way) where they overlap.
    """
    import heapq

    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        try:
            summary = make_reader(fh).get_summary()
        except Exception as exc:
            raise _FallbackError() from exc
        if (summary is None or not summary.chunk_indexes or summary.statistics is None
                or summary.statistics.chunk_count != len(summary.chunk_indexes)):
            raise _FallbackError()
        infos: dict[int, ChannelInfo] = {}
        for ch in summary.channels.values():
            if want is not None and ch.topic not in want:
                continue
            sc = summary.schemas.get(ch.schema_id)
            infos[ch.id] = ChannelInfo(ch.id, ch.topic, sc.name if sc else "", ch.message_encoding,
                                       sc.encoding if sc else "", bytes(sc.data) if sc else b"",
                                       dict(ch.metadata))
        chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
        cursors: list[tuple[int, int, Any, Iterator]] = []  # (next log time, chunk order, item, iterator)
        i = 0
        while True:
            # open every chunk that may hold a message earlier than the earliest pending one
            while i < len(chunks) and (not cursors or chunks[i].message_start_time <= cursors[0][0]):
                it = _chunk_messages(fh, chunks[i], infos)
                first = next(it, None)
                if first is not None:
                    heapq.heappush(cursors, (first[0], i, first, it))
                i += 1
            if not cursors:
                break
            _, ci, m, it = cursors[0]
            nxt = next(it, None)
            if nxt is None:
                heapq.heappop(cursors)
            else:
                heapq.heapreplace(cursors, (nxt[0], ci, nxt, it))
            yield RawMessage(infos[m[1]], m[2], m[0], m[3], m[4])


def _read_raw_scan(path: str | os.PathLike[str], want: set[str] | None) -> Iterator[RawMessage]:
    schemas: dict[int, tuple[str, str, bytes]] = {}
    infos: dict[int, ChannelInfo] = {}
    for kind, obj in scan(path):
        if kind == "message":
            info = infos.get(obj[0])
            if info is None or (want is not None and info.topic not in want):
                continue
            yield RawMessage(info, obj[1], obj[2], obj[3], obj[4])
        else:
            chan = _track_definition(kind, obj, schemas)
            if chan is not None:
                infos[chan.id] = chan


def read_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, str, int, Any]]:
    """``(topic, msg_type, log_time_ns, msg)`` with msg deserialised into its rclpy class.

    Works on complete files and on truncated ``.part`` files (their complete chunks).
    Raises ImportError if a recorded type is not installed, RecordingError for non-MCAP input.
    """
    classes: dict[str, type] = {}
    for m in read_raw(path, topics):
        t = m.channel.msg_type
        cls = classes.get(t)
        if cls is None:
            cls = classes[t] = message_class(t)
        yield m.channel.topic, t, m.log_time_ns, deserialize_message(m.data, cls)


# ------------------------------------------------------------------ recovery
@dataclass
class RecoveryReport:
    """What ``recover`` kept: messages and chunks, and where the input was cut."""
    messages: int
    chunks: int
    bad_chunks: int
    truncated_at: int | None
    input_complete: bool
    topics: dict[str, int]
    start_ns: int
    end_ns: int


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
            chunk_size: int = 768 * 1024) -> RecoveryReport:
    """Rewrite every intact message of ``src`` (typically a ``.part`` after a crash) into ``dst``.

    Schemas, channels (with their QoS/type-hash metadata) and message times/sequences are kept;
    a new summary and rosbag2 metadata record are written. ``dst`` is written under
    ``dst.part`` and renamed when complete. Raises RecordingError if ``src`` is not MCAP or
    ValueError if ``src`` and ``dst`` are the same file.
    """
    from .writer import McapRecorder

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError("recover: output must differ from input")
    with open(src, "rb") as fh:  # fail before creating any output
        if fh.read(8) != fmt.MAGIC:
            raise RecordingError(f"{src}: not an MCAP file (bad magic)")
    res = ScanResult()
    schemas: dict[int, tuple[str, str, bytes]] = {}
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    t0, t1, n = -1, 0, 0
    tmp = dst.with_name(dst.name + ".part")
    if tmp.resolve() == src.resolve():
        tmp = dst.with_name(dst.name + ".recovering")
    w = McapRecorder(dst, flush_interval_s=60.0, chunk_size=chunk_size, fsync=False, part_path=tmp)
    try:
        for kind, obj in scan(src, res):
            if kind == "message":
                topic = topics.get(obj[0])
                if topic is None:
                    continue
                w.write(topic, obj[4], obj[2], obj[3])
                counts[topic] += 1
                n += 1
                t0 = obj[2] if t0 < 0 else min(t0, obj[2])
                t1 = max(t1, obj[2])
            elif kind == "schema":
                schemas[obj[0]] = (obj[1], obj[2], obj[3])
            elif kind == "channel":
                cid, sid, topic, enc, meta = obj
                if cid in topics:
                    continue
                name, senc, sdata = schemas.get(sid, ("", "", b""))
                w.add_channel_raw(topic, name, senc, sdata, enc, meta)
                topics[cid] = topic
                counts.setdefault(topic, 0)
    finally:
        w.close()
    return RecoveryReport(n, res.chunks, res.bad_chunks, res.truncated_at, res.complete, counts,
                          max(t0, 0), t1)
