"""Message definitions and type hashes for the MCAP ``ros2msg`` schema, as rosbag2 stores them.

rosbag2 (``rosbag2_cpp::LocalMessageDefinitionSource``) stores the *complete* definition of a
type: the top-level ``.msg`` text first, then every dependency, depth first, each preceded by a
line of 80 ``=`` and a line ``MSG: <type as written in the field>``. Dependencies of one file are
visited in sorted order and each type appears once. This module reproduces that byte for byte,
reading the ``.msg`` files the installed interface packages ship in ``<prefix>/share/<pkg>/msg``.

Search prefixes: ``AMENT_PREFIX_PATH`` (if set), then ``sys.prefix`` (the PyPI ROS wheels install
their share/ directories there and leave ``AMENT_PREFIX_PATH`` unset).

The type hash (``RIHS01_<sha256>``, REP-2011) is read from the ``<Name>.json`` type description
that ``rosidl_generator_type_description`` installs next to each ``.msg``; it is the same string
rmw reports in ``TopicEndpointInfo.topic_type_hash`` (checked in test/test_recording.py).
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
import sys
from pathlib import Path

DELIMITER = "=" * 80 + "\n"

# rosbag2's regexes (local_message_definition_source.cpp): field types at the start of a line.
_MSG_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_RE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


class DefinitionNotFoundError(LookupError):
    """No installed ``.msg`` file for a type."""


def split_type(msg_type: str) -> tuple[str, str, str]:
    """``"pkg/msg/Name"`` or ``"pkg/Name"`` -> ``(pkg, "msg", Name)``; ValueError if malformed."""
    m = _TYPE_RE.match(msg_type)
    if not m:
        raise ValueError(f"invalid message type {msg_type!r} (expected 'pkg/msg/Name')")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type(msg_type: str) -> str:
    """Canonical ``pkg/msg/Name`` form."""
    pkg, ns, name = split_type(msg_type)
    return f"{pkg}/{ns}/{name}"


def share_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>``: AMENT_PREFIX_PATH entries, then sys.prefix."""
    out: list[Path] = []
    for entry in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if entry:
            out.append(Path(entry))
    for entry in (sys.prefix, sys.base_prefix):
        p = Path(entry)
        if p not in out:
            out.append(p)
    return out


def _interface_file(pkg: str, ns: str, name: str, ext: str) -> Path:
    for prefix in share_prefixes():
        f = prefix / "share" / pkg / ns / f"{name}{ext}"
        if f.is_file():
            return f
    raise DefinitionNotFoundError(
        f"no {ns}/{name}{ext} for package {pkg!r} under "
        + ", ".join(str(p / "share") for p in share_prefixes()))


@functools.cache
def _load_msg(msg_type: str) -> tuple[str, tuple[str, ...]]:
    """(.msg text, sorted dependency names as written) for a type in either spelling."""
    pkg, ns, name = split_type(msg_type)
    text = _interface_file(pkg, ns, name, ".msg").read_text(encoding="utf-8")
    deps: set[str] = set()
    for m in _MSG_FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{pkg}/{t}")
    return text, tuple(sorted(deps))


@functools.cache
def full_definition(msg_type: str) -> str:
    """Complete ``ros2msg`` definition of ``msg_type`` exactly as rosbag2 writes it to MCAP.

    Raises DefinitionNotFoundError when a .msg file (of the type or a dependency) is missing.
    """
    seen: set[str] = set()

    def append(t: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {msg_type} nests too deep")
        text, deps = _load_msg(t)
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                text += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return text

    return append(normalize_type(msg_type), 50)


@functools.cache
def type_hash(msg_type: str) -> str:
    """REP-2011 type hash ``RIHS01_<hex>`` of ``msg_type``; empty string if not installed."""
    pkg, ns, name = split_type(msg_type)
    canonical = f"{pkg}/{ns}/{name}"
    try:
        desc = json.loads(_interface_file(pkg, ns, name, ".json").read_text(encoding="utf-8"))
    except (DefinitionNotFoundError, OSError, ValueError):
        return ""
    for entry in desc.get("type_hashes", []):
        if entry.get("type_name") == canonical:
            return str(entry.get("hash_string", ""))
    return ""


@functools.cache
def message_class(msg_type: str) -> type:
    """The rclpy message class for ``pkg/msg/Name`` (imports ``pkg.msg``); ImportError if absent."""
    pkg, ns, name = split_type(msg_type)
    module = importlib.import_module(f"{pkg}.{ns}")
    try:
        return getattr(module, name)
    except AttributeError as exc:
        raise ImportError(f"{pkg}.{ns} has no message {name!r}") from exc


def type_name_of(msg: object) -> str:
    """``pkg/msg/Name`` of an rclpy message instance or class."""
    cls = msg if isinstance(msg, type) else type(msg)
    module = cls.__module__.split(".")  # e.g. std_msgs.msg._float64
    return f"{module[0]}/{module[1]}/{cls.__name__}"


@functools.cache
def _hash_index() -> dict[str, str]:
    """Every installed type description's ``RIHS01_...`` hash -> ``pkg/msg/Name``."""
    out: dict[str, str] = {}
    for prefix in share_prefixes():
        for f in sorted((prefix / "share").glob("*/msg/*.json")):
            try:
                desc = json.loads(f.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            for entry in desc.get("type_hashes", []) if isinstance(desc, dict) else []:
                if isinstance(entry, dict) and entry.get("hash_string") and entry.get("type_name"):
                    out.setdefault(str(entry["hash_string"]), str(entry["type_name"]))
    return out


def type_for_hash(type_hash_string: str) -> str | None:
    """The installed message type whose REP-2011 hash is ``type_hash_string``, or None.

    Used by recovery to rebuild a schema record that was damaged, from the channel's
    ``topic_type_hash`` metadata.
    """
    return _hash_index().get(type_hash_string) if type_hash_string else None
