"""MCAP record encoding (spec: https://mcap.dev/spec) and rosbag2-compatible YAML snippets.

Only what the recorder needs: little-endian records ``opcode:u8 length:u64 body``; strings are
``u32 length + utf-8``; maps are ``u32 byte length + key/value pairs``.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterable, Mapping
from typing import Any

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

# opcode u8, record length u64, channel_id u16, sequence u32, log_time u64, publish_time u64
MESSAGE_HEAD = struct.Struct("<BQHIQQ")
MESSAGE_FIXED = 22  # body bytes before the message data

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")

INFINITE_SEC, INFINITE_NSEC = 9223372036, 854775807  # RMW_DURATION_INFINITE as rmw_time_t


def string(s: str) -> bytes:
    b = s.encode("utf-8")
    return _U32.pack(len(b)) + b


def bytes_field(b: bytes) -> bytes:
    return _U32.pack(len(b)) + b


def str_map(m: Mapping[str, str]) -> bytes:
    body = b"".join(string(k) + string(v) for k, v in m.items())
    return _U32.pack(len(body)) + body


def record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


def header(profile: str, library: str) -> bytes:
    return record(OP_HEADER, string(profile) + string(library))


def schema(schema_id: int, name: str, encoding: str, data: bytes) -> bytes:
    return record(OP_SCHEMA, _U16.pack(schema_id) + string(name) + string(encoding) + bytes_field(data))


def channel(channel_id: int, schema_id: int, topic: str, message_encoding: str,
            metadata: Mapping[str, str]) -> bytes:
    return record(OP_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id) + string(topic)
                  + string(message_encoding) + str_map(metadata))


def message(channel_id: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> bytes:
    return MESSAGE_HEAD.pack(OP_MESSAGE, MESSAGE_FIXED + len(data), channel_id, sequence & 0xFFFFFFFF,
                             log_time, publish_time) + data


def chunk(start: int, end: int, uncompressed_size: int, crc: int, compression: str,
          payload: bytes) -> bytes:
    return record(OP_CHUNK, struct.pack("<QQQI", start, end, uncompressed_size, crc)
                  + string(compression) + _U64.pack(len(payload)) + payload)


def message_index(channel_id: int, entries: Iterable[tuple[int, int]]) -> bytes:
    body = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
    return record(OP_MESSAGE_INDEX, _U16.pack(channel_id) + _U32.pack(len(body)) + body)


def message_index_raw(channel_id: int, body: bytes) -> bytes:
    """Message index from pre-packed little-endian ``(log_time u64, offset u64)`` pairs."""
    return record(OP_MESSAGE_INDEX, _U16.pack(channel_id) + _U32.pack(len(body)) + body)


def chunk_index(start: int, end: int, chunk_offset: int, chunk_length: int,
                index_offsets: Mapping[int, int], index_length: int, compression: str,
                compressed_size: int, uncompressed_size: int) -> bytes:
    offs = b"".join(struct.pack("<HQ", k, v) for k, v in index_offsets.items())
    return record(OP_CHUNK_INDEX, struct.pack("<QQQQ", start, end, chunk_offset, chunk_length)
                  + _U32.pack(len(offs)) + offs + _U64.pack(index_length) + string(compression)
                  + struct.pack("<QQ", compressed_size, uncompressed_size))


def metadata(name: str, data: Mapping[str, str]) -> bytes:
    return record(OP_METADATA, string(name) + str_map(data))


def metadata_index(offset: int, length: int, name: str) -> bytes:
    return record(OP_METADATA_INDEX, struct.pack("<QQ", offset, length) + string(name))


def statistics(message_count: int, schema_count: int, channel_count: int, metadata_count: int,
               chunk_count: int, start: int, end: int, channel_counts: Mapping[int, int]) -> bytes:
    counts = b"".join(struct.pack("<HQ", k, v) for k, v in channel_counts.items())
    return record(OP_STATISTICS, struct.pack("<QHIIIIQQ", message_count, schema_count, channel_count, 0,
                                             metadata_count, chunk_count, start, end)
                  + _U32.pack(len(counts)) + counts)


def summary_offset(group_opcode: int, group_start: int, group_length: int) -> bytes:
    return record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", group_opcode, group_start, group_length))


def data_end(crc: int = 0) -> bytes:
    return record(OP_DATA_END, _U32.pack(crc))


def footer_head(summary_start: int, summary_offset_start: int) -> bytes:
    """Footer without its trailing summary_crc (the CRC covers these bytes too)."""
    return _REC.pack(OP_FOOTER, 20) + struct.pack("<QQ", summary_start, summary_offset_start)


# ---------------------------------------------------------------- YAML in yaml-cpp's block style
_PLAIN_RE = re.compile(r"^[A-Za-z_/][A-Za-z0-9_/.\-]*$")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"}


def _scalar(v: Any) -> str:
    if v is None:
        return "~"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    s = str(v)
    if _PLAIN_RE.match(s) and s.lower() not in _YAML_WORDS:
        return s
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _lines(v: Any, indent: int) -> list[str]:
    pad = " " * indent
    out: list[str] = []
    if isinstance(v, Mapping):
        for k, x in v.items():
            if isinstance(x, Mapping) and x:
                out.append(f"{pad}{k}:")
                out += _lines(x, indent + 2)
            elif isinstance(x, list) and x:
                out.append(f"{pad}{k}:")
                out += _lines(x, indent + 2)
            else:
                out.append(f"{pad}{k}: {_empty_or_scalar(x)}")
    elif isinstance(v, list):
        for x in v:
            if isinstance(x, (Mapping, list)) and x:
                sub = _lines(x, indent + 2)
                sub[0] = pad + "- " + sub[0][indent + 2:]
                out += sub
            else:
                out.append(f"{pad}- {_empty_or_scalar(x)}")
    else:
        out.append(pad + _scalar(v))
    return out


def _empty_or_scalar(x: Any) -> str:
    if isinstance(x, Mapping):
        return "{}"
    if isinstance(x, list):
        return "[]"
    return _scalar(x)


def dump_yaml(v: Any) -> str:
    """Block-style YAML as ``YAML::Dump`` (yaml-cpp) emits it: no trailing newline."""
    return "\n".join(_lines(v, 0))
