"""Helpers of the ``drillsim`` node kept out of its class: CDR templates, the recorder (opened
through the recording API: path checked at start, errors visible at once) and its health check."""

from __future__ import annotations

import os
from typing import Any

from ..runtime.cdr import CdrTemplate

__all__ = ["build_templates", "open_recorder", "recording_health"]


def build_templates(serialize, deserialize, joint_state_cls, clock_cls) -> tuple[CdrTemplate, CdrTemplate]:
    """CDR templates of /joint_states and /clock (see runtime.cdr), checked once against rclpy."""
    sec, nsec, dbl = 0x7A3B2C1D, 0x6E5F4A3B, [1.234567890123e-300 * (i + 1) for i in range(6)]
    js = joint_state_cls()
    js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
    js.name = ["top_drive", "bit"]
    js.position, js.velocity, js.effort = dbl[0:2], dbl[2:4], dbl[4:6]
    clk = clock_cls()
    clk.clock.sec, clk.clock.nanosec = sec, nsec
    for attempt in range(3):  # padding bytes are not initialised by rmw: zeroed, retry on a clash
        try:
            js_cdr = CdrTemplate(_zero_padding(serialize(js), js, deserialize),
                                 [("i", sec), ("I", nsec)] + [("d", d) for d in dbl])
            clock_cdr = CdrTemplate(_zero_padding(serialize(clk), clk, deserialize),
                                    [("i", sec), ("I", nsec)])
            break
        except ValueError:
            if attempt == 2:
                raise
    vals = [12, 345, 1.5, -2.5, 3.25, 4.0, -5.0, 6.125]
    back = deserialize(js_cdr.pack(vals), joint_state_cls)
    got = [back.header.stamp.sec, back.header.stamp.nanosec, *back.position, *back.velocity, *back.effort]
    back_clk = deserialize(clock_cdr.pack(vals[:2]), clock_cls)
    if got != vals or list(back.name) != ["top_drive", "bit"] or \
            [back_clk.clock.sec, back_clk.clock.nanosec] != vals[:2]:
        raise RuntimeError("CDR template self-check failed")
    return js_cdr, clock_cdr


def _zero_padding(data: bytes, msg, deserialize) -> bytes:
    """Zero every byte whose value does not matter (CDR alignment padding, which rmw leaves
    uninitialised): the published and recorded bytes are then reproducible run to run."""
    buf = bytearray(data)
    saved = os.dup(2)   # the C deserializer prints to stderr when a zeroed byte was a length
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            for i in range(len(buf)):
                if buf[i]:
                    old, buf[i] = buf[i], 0
                    try:
                        same = deserialize(bytes(buf), type(msg)) == msg
                    except Exception:  # e.g. a zeroed length or encapsulation byte
                        same = False
                    if not same:
                        buf[i] = old
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return bytes(buf)


def open_recorder(value: str, overwrite: bool, node, setpoint_qos, state_qos, diag_qos, events_qos):
    """Resolve ``value`` (file, or existing directory -> timestamped file inside; refusals raise
    RecordingError / ValueError / OSError with the reason) and declare every topic of the node."""
    from ..recording import McapRecorder

    try:
        from ..recording import resolve_record_path
    except ImportError:  # older recording package: McapRecorder checks what it can
        def resolve_record_path(v, *, overwrite):
            return v
    path = resolve_record_path(value, overwrite=overwrite)
    try:
        rec = McapRecorder(path, overwrite=overwrite)
    except TypeError:  # recorder without the overwrite keyword
        rec = McapRecorder(path)
    f64 = "std_msgs/msg/Float64"
    types = ["rosgraph_msgs/msg/Clock", "sensor_msgs/msg/JointState"] + [f64] * (len(node.pubs) - 2)
    for pub, typ in zip(node.pubs, types, strict=True):  # node.pubs: clock, joint_states, Float64s
        rec.add_topic(pub.topic_name, typ, state_qos)
    rec.add_topic(node.pub_diag.topic_name, "diagnostic_msgs/msg/DiagnosticArray", diag_qos)
    rec.add_topic(node.pub_events.topic_name, "std_msgs/msg/String", events_qos)
    for sub in (node.sub_speed, node.sub_wob):
        rec.add_topic(sub.topic_name, f64, setpoint_qos)
    return rec


def recording_health(rec: Any) -> tuple[int, str, dict[str, str]]:
    """(level, problem, diagnostics values) of a recorder; ERROR once a write or flush failed."""
    if rec is None:
        return 0, "", {}
    err = getattr(rec, "error", None)
    lost = getattr(rec, "messages_lost", None)
    if lost is None:
        stats = getattr(rec, "stats", None)
        lost = getattr(stats, "dropped", 0) if stats is not None else 0
    values = {"recording": str(rec.path), "recording_error": "" if err is None else str(err),
              "recording_messages_lost": str(lost)}
    if err is None:
        return 0, "", values
    return 2, f"recording failed: {err}; {lost} message(s) not stored", values
