"""QoS profile <-> rosbag2 ``offered_qos_profiles`` YAML (metadata version 9, Jazzy).

rosbag2 (``rosbag2_storage/qos.cpp``) writes each offered profile as a map of history, depth,
reliability, durability, deadline, lifespan, liveliness, liveliness_lease_duration (``{sec, nsec}``)
and avoid_ros_namespace_conventions, with the policies as rmw's short strings; the channel metadata
holds ``YAML::Dump`` of the list. Unspecified durations (0) and ``system_default`` policies are
written as the values rmw reports for a discovered endpoint (infinite durations, ``reliable``,
``volatile``, ``automatic``), i.e. what ``ros2 bag record`` would store for the same publisher;
history and depth are the publisher's own (discovery would give ``unknown``/0; ``replay`` uses them).
"""

from __future__ import annotations

from typing import Any

import yaml
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

_HISTORY = {HistoryPolicy.KEEP_LAST: "keep_last", HistoryPolicy.KEEP_ALL: "keep_all",
            HistoryPolicy.SYSTEM_DEFAULT: "keep_last", HistoryPolicy.UNKNOWN: "unknown"}
_RELIABILITY = {ReliabilityPolicy.RELIABLE: "reliable", ReliabilityPolicy.BEST_EFFORT: "best_effort",
                ReliabilityPolicy.SYSTEM_DEFAULT: "reliable", ReliabilityPolicy.UNKNOWN: "unknown",
                ReliabilityPolicy.BEST_AVAILABLE: "best_available"}
_DURABILITY = {DurabilityPolicy.TRANSIENT_LOCAL: "transient_local", DurabilityPolicy.VOLATILE: "volatile",
               DurabilityPolicy.SYSTEM_DEFAULT: "volatile", DurabilityPolicy.UNKNOWN: "unknown",
               DurabilityPolicy.BEST_AVAILABLE: "best_available"}
_LIVELINESS = {LivelinessPolicy.AUTOMATIC: "automatic", LivelinessPolicy.MANUAL_BY_TOPIC: "manual_by_topic",
               LivelinessPolicy.SYSTEM_DEFAULT: "automatic", LivelinessPolicy.UNKNOWN: "unknown",
               LivelinessPolicy.BEST_AVAILABLE: "best_available"}
INFINITE_SEC, INFINITE_NSEC = 9223372036, 854775807  # RMW_DURATION_INFINITE as rmw_time_t
INFINITE_NS = INFINITE_SEC * 1_000_000_000 + INFINITE_NSEC


class _BlockDumper(yaml.SafeDumper):
    """PyYAML in yaml-cpp's block layout: sequences inside maps are indented."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        return super().increase_indent(flow, False)


# yaml-cpp writes empty strings as "" and null as ~ (PyYAML: '' and null); same data either way
_BlockDumper.add_representer(str, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", s,
                                                                   style='"' if s == "" else None))
_BlockDumper.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def to_yaml(doc: Any) -> str:
    """Block-style YAML (PyYAML, yaml-cpp's indentation), no trailing newline, as rosbag2 stores it."""
    return yaml.dump(doc, Dumper=_BlockDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 16).rstrip("\n")


def _duration(d: Duration) -> dict[str, int]:
    ns = int(d.nanoseconds)
    if ns <= 0 or ns >= INFINITE_NS:
        return {"sec": INFINITE_SEC, "nsec": INFINITE_NSEC}
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """One rosbag2 v9 QoS map (insertion order = rosbag2's key order)."""
    depth = int(qos.depth)
    if qos.history == HistoryPolicy.SYSTEM_DEFAULT and depth == 0:
        depth = 10
    return {
        "history": _HISTORY[qos.history],
        "depth": depth,
        "reliability": _RELIABILITY[qos.reliability],
        "durability": _DURABILITY[qos.durability],
        "deadline": _duration(qos.deadline),
        "lifespan": _duration(qos.lifespan),
        "liveliness": _LIVELINESS[qos.liveliness],
        "liveliness_lease_duration": _duration(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_yaml(profiles: list[QoSProfile]) -> str:
    """``offered_qos_profiles`` channel-metadata string (yaml-cpp ``Dump`` layout)."""
    return to_yaml([qos_to_dict(q) for q in profiles])


_POLICY_BY_NAME = {
    "history": {v: k for k, v in _HISTORY.items() if k != HistoryPolicy.SYSTEM_DEFAULT},
    "reliability": {v: k for k, v in _RELIABILITY.items() if k != ReliabilityPolicy.SYSTEM_DEFAULT},
    "durability": {v: k for k, v in _DURABILITY.items() if k != DurabilityPolicy.SYSTEM_DEFAULT},
    "liveliness": {v: k for k, v in _LIVELINESS.items() if k != LivelinessPolicy.SYSTEM_DEFAULT},
}
# metadata version <= 8 stored the rmw enum integers
_POLICY_BY_INT = {
    "history": {0: HistoryPolicy.SYSTEM_DEFAULT, 1: HistoryPolicy.KEEP_LAST, 2: HistoryPolicy.KEEP_ALL},
    "reliability": {0: ReliabilityPolicy.SYSTEM_DEFAULT, 1: ReliabilityPolicy.RELIABLE,
                    2: ReliabilityPolicy.BEST_EFFORT},
    "durability": {0: DurabilityPolicy.SYSTEM_DEFAULT, 1: DurabilityPolicy.TRANSIENT_LOCAL,
                   2: DurabilityPolicy.VOLATILE},
    "liveliness": {0: LivelinessPolicy.SYSTEM_DEFAULT, 1: LivelinessPolicy.AUTOMATIC,
                   3: LivelinessPolicy.MANUAL_BY_TOPIC},
}


def _policy(kind: str, value: Any, default: Any) -> Any:
    if isinstance(value, int):
        return _POLICY_BY_INT[kind].get(value, default)
    return _POLICY_BY_NAME[kind].get(str(value), default)


def _dur_from(d: Any) -> Duration:
    try:
        ns = int(d["sec"]) * 1_000_000_000 + int(d["nsec"])
    except (TypeError, KeyError, ValueError):
        return Duration()
    # infinite (or Foxy-era "infinite" sentinels) -> unspecified, which rmw treats as infinite
    return Duration() if ns >= INFINITE_NS or int(d["sec"]) >= 0x7FFFFFFF else Duration(nanoseconds=ns)


def qos_from_dict(d: dict[str, Any]) -> QoSProfile:
    """QoSProfile for republishing a recorded offer (unknown history -> keep_last 10)."""
    history = _policy("history", d.get("history"), HistoryPolicy.KEEP_LAST)
    depth = int(d.get("depth") or 0)
    if history in (HistoryPolicy.UNKNOWN, HistoryPolicy.SYSTEM_DEFAULT) or (
            history == HistoryPolicy.KEEP_LAST and depth <= 0):
        history, depth = HistoryPolicy.KEEP_LAST, max(depth, 10)
    rel = _policy("reliability", d.get("reliability"), ReliabilityPolicy.RELIABLE)
    dur = _policy("durability", d.get("durability"), DurabilityPolicy.VOLATILE)
    live = _policy("liveliness", d.get("liveliness"), LivelinessPolicy.AUTOMATIC)
    if rel == ReliabilityPolicy.UNKNOWN:
        rel = ReliabilityPolicy.RELIABLE
    if dur == DurabilityPolicy.UNKNOWN:
        dur = DurabilityPolicy.VOLATILE
    if live == LivelinessPolicy.UNKNOWN:
        live = LivelinessPolicy.AUTOMATIC
    return QoSProfile(history=history, depth=max(depth, 1), reliability=rel, durability=dur,
                      liveliness=live, deadline=_dur_from(d.get("deadline")),
                      lifespan=_dur_from(d.get("lifespan")),
                      liveliness_lease_duration=_dur_from(d.get("liveliness_lease_duration")),
                      avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)))


def qos_from_yaml(text: str) -> list[QoSProfile]:
    """Parse an ``offered_qos_profiles`` string; [] if empty or unreadable."""
    try:
        data = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    if not isinstance(data, list):
        return []
    return [qos_from_dict(x) for x in data if isinstance(x, dict)]
