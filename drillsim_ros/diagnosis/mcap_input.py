"""MCAP input (kept apart: it needs helper B's reader, drillsim_ros.recording, and rclpy's message types).

Topics read (names as the ``sim`` node publishes them):
  /bit/speed, /bit/torque         std_msgs/Float64 (required; time base = /bit/speed log times)
  /joint_states                   velocity of joint ``top_drive`` = surface speed (preferred)
  /top_drive/speed_setpoint       std_msgs/Float64, held between messages (if no /joint_states)
  /wob_setpoint                   std_msgs/Float64, held between messages
Log time (ns, the sim clock) is the sample time. Other channels are resampled onto /bit/speed by
the latest message at or before each sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import DiagnosisInputError, Record

TOPICS = ("/bit/speed", "/bit/torque", "/joint_states", "/top_drive/speed_setpoint", "/wob_setpoint")


def _held(t_ns: np.ndarray, src_t: list[int], src_v: list[float]) -> np.ndarray | None:
    """Latest value at or before each time (the first value before the first message)."""
    if not src_t:
        return None
    st = np.asarray(src_t, dtype=np.int64)
    order = np.argsort(st, kind="stable")
    st, sv = st[order], np.asarray(src_v, float)[order]
    i = np.searchsorted(st, t_ns, side="right") - 1
    return sv[np.clip(i, 0, sv.size - 1)]


def read_mcap_record(path: Path) -> Record:
    """Record from a sim / rosbag2 MCAP (see module docstring); raises DiagnosisInputError."""
    try:
        from drillsim_ros.recording import RecordingError, read_messages
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise DiagnosisInputError(
            f"{path}: MCAP input needs drillsim_ros.recording and rclpy ({exc})"
        ) from None
    data: dict[str, tuple[list[int], list[float]]] = {t: ([], []) for t in TOPICS}
    try:
        for topic, msg_type, t_ns, msg in read_messages(path, TOPICS):
            if topic == "/joint_states":
                names = list(msg.name)
                if "top_drive" in names and len(msg.velocity) > names.index("top_drive"):
                    data[topic][0].append(int(t_ns))
                    data[topic][1].append(float(msg.velocity[names.index("top_drive")]))
            elif msg_type.endswith("Float64"):
                data[topic][0].append(int(t_ns))
                data[topic][1].append(float(msg.data))
    except RecordingError as exc:
        raise DiagnosisInputError(f"{path}: not a readable MCAP recording: {exc}") from None
    except ImportError as exc:
        raise DiagnosisInputError(f"{path}: a recorded message type is not installed: {exc}") from None
    for req in ("/bit/speed", "/bit/torque"):
        if not data[req][0]:
            raise DiagnosisInputError(
                f"{path}: no messages on required topic {req} "
                f"(found: {', '.join(t for t in TOPICS if data[t][0]) or 'none of ' + ', '.join(TOPICS)})"
            )
    ts = np.asarray(data["/bit/speed"][0], dtype=np.int64)
    order = np.argsort(ts, kind="stable")
    ts = ts[order]
    w = np.asarray(data["/bit/speed"][1], float)[order]
    keep = np.concatenate(([True], np.diff(ts) > 0))  # duplicate stamps: keep the first
    ts, w = ts[keep], w[keep]
    T = _held(ts, *data["/bit/torque"])
    surf = _held(ts, *data["/joint_states"])
    notes = []
    if surf is None:
        surf = _held(ts, *data["/top_drive/speed_setpoint"])
        if surf is not None:
            notes.append("surface speed from /top_drive/speed_setpoint (no /joint_states in the recording)")
    wob = _held(ts, *data["/wob_setpoint"])
    rec = Record((ts - ts[0]) * 1e-9, w, T, surf, wob, source=str(path), notes=notes)
    return rec
