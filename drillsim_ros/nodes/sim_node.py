"""The ``drillsim`` node: a thin rclpy adapter over :mod:`drillsim_ros.runtime` (docs/sim_node.md).

Parameters -> SessionConfig / Scenario / LockstepGate; setpoint subscriptions -> O(1)
``RigSession.submit`` (+ lock-step answer); runner samples and events -> publishers and the MCAP
recording. The stepping loop runs in the runner's thread; the executor thread serves the
subscriptions, the parameter services and ``~/reset``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from ..model.config import ConfigError
from ..runtime import LockstepGate, Pacer, RigRunner, RigSession, SessionConfig, steps_per_period
from ..runtime.cdr import float64_cdr, float64_from_cdr
from .params import check_choices
from .sim import PARAMETERS, RECONFIGURABLE, SESSION_KEYS
from .sim_support import (
    DIAG_QOS,
    EVENTS_QOS,
    SETPOINT_QOS,
    STATE_QOS,
    build_templates,
    check_scenario_limits,
    declare_sim_parameters,
    diagnostics_msg,
    name_taken,
    open_recorder,
    recording_health,
    startup_lines,
)

__all__ = ["SimNode", "StartupError"]

class StartupError(Exception):
    """The node cannot start: bad parameter, string, scenario or record path, or name taken."""


class SimNode(Node):
    """The ``drillsim`` node (raises StartupError with a readable reason)."""

    def __init__(self) -> None:
        super().__init__("drillsim")
        self._created = time.monotonic()
        try:
            get, self.scenario, string = declare_sim_parameters(self, PARAMETERS)
            self.session = RigSession(SessionConfig(**{k: get[k] for k in SESSION_KEYS}), string=string)
            check_scenario_limits(self.scenario, self.session.cfg)
        except (ValueError, ConfigError) as exc:   # ScenarioError is a ValueError
            raise StartupError(str(exc)) from None
        self._desired = self.session.cfg          # combined parameter state, validated on every set
        self.k = steps_per_period(get["publish_rate_hz"], self.session.dt_s)
        pub = {t: self.create_publisher(typ, t, STATE_QOS) for t, typ in (
            ("clock", Clock), ("joint_states", JointState), ("bit/speed", Float64), ("bit/torque", Float64),
            ("stick_slip_severity", Float64), ("top_drive/speed_reference", Float64),
            ("wob_reference", Float64), ("top_drive/torque", Float64))}
        self.pubs = list(pub.values())            # publication order per period (contract)
        self.pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", DIAG_QOS)
        self.pub_events = self.create_publisher(String, "events", EVENTS_QOS)
        self.sub_speed = self.create_subscription(Float64, "top_drive/speed_setpoint", self._on_speed,
                                                  SETPOINT_QOS, raw=True)
        self.sub_wob = self.create_subscription(Float64, "wob_setpoint", self._on_wob, SETPOINT_QOS, raw=True)
        self._topics = {p: p.topic_name for p in self.pubs}
        self._js_cdr, self._clock_cdr = build_templates(serialize_message, deserialize_message, JointState,
                                                        Clock)
        self._matched: set = set()
        self._matched_at = -math.inf
        self._rejects_noted, self._next_reject_note, self._last_notify = 0, -math.inf, -math.inf
        self._record_failed = False
        self.gate = LockstepGate(self._connected, self._listening,
                                 min_controllers=get["lockstep_min_controllers"],
                                 settle_s=get["lockstep_start_settle_s"],
                                 timeout_s=get["lockstep_timeout_s"],
                                 max_consecutive_timeouts=get["lockstep_max_consecutive_timeouts"],
                                 ) if get["lockstep"] else None
        try:
            self.recorder = open_recorder(get["record"], get["record_overwrite"], self, SETPOINT_QOS,
                                          STATE_QOS, DIAG_QOS, EVENTS_QOS) if get["record"] else None
        except (ValueError, OSError) as exc:          # RecordingError is a ValueError/OSError
            raise StartupError(f"record: {exc}") from None
        self.runner = RigRunner(
            self.session, Pacer(self.session.dt_s, get["real_time_factor"], get["max_catchup_s"]), self.k,
            self._publish, on_inputs=self._record_inputs if self.recorder else None,
            on_diagnostics=self._publish_diagnostics, diagnostics_period_s=get["diagnostics_period_s"],
            on_error=self._on_runner_error, lockstep=self.gate, scenario=self.scenario,
            connected=self._connected, on_event=self._publish_event, on_log=self._log,
            status_period_s=get["status_period_s"],
            start_info={"lockstep": get["lockstep"], "parameters": get},
            exit_at_scenario_end=get["exit_at_scenario_end"],
            health_checks=(lambda: recording_health(self.recorder),))
        self.runner_error: BaseException | None = None
        self._exit_code: int | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self.create_service(Trigger, "~/reset", self._on_reset)
        for level, line in startup_lines(get, self.k, self.session, self.scenario, self.recorder):
            self._log(level, line)

    # -- parameters ------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate the COMBINED state (earlier accepted changes + these) before accepting."""
        changes = {p.name: p.value for p in params if p.name in RECONFIGURABLE}
        try:
            check_choices(PARAMETERS, {p.name: p.value for p in params})
            replace(self._desired, **changes).validate(initial=False)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params) -> None:
        """Apply accepted changes in the stepping thread at the next boundary (never fatal there)."""
        changes = {p.name: p.value for p in params if p.name in RECONFIGURABLE}
        if changes:
            self._desired = replace(self._desired, **changes)
            self.runner.call_soon(lambda: self.session.reconfigure(**changes))
        for p in params:
            if p.name == "publish_rate_hz":
                self.runner.set_publish_every(steps_per_period(float(p.value), self.session.dt_s))
            elif p.name == "real_time_factor":
                self.runner.set_real_time_factor(float(p.value))
            elif p.name == "max_catchup_s":
                self.runner.call_soon(lambda v=float(p.value): setattr(self.runner.pacer, "max_catchup_s", v))
            elif p.name == "lockstep_timeout_s" and self.gate is not None:
                self.gate.timeout_s = float(p.value)

    def _on_reset(self, _req, resp):
        self.runner.request_reset()
        resp.success, resp.message = True, "reset queued: takes effect at the next period boundary"
        return resp

    # -- graph (any thread) ----------------------------------------------------------------
    def _connected(self) -> dict[str, bool]:
        return {"speed": self.sub_speed.get_publisher_count() > 0,
                "wob": self.sub_wob.get_publisher_count() > 0}

    def _listening(self) -> bool:
        return any(p.get_subscription_count() > 0 for p in self.pubs)

    def check_unique_name(self, wait_s: float = 4.0) -> None:
        """StartupError if another node of this name and namespace shows up on the domain's graph
        within ``wait_s`` of wall time after this node was created (discovery)."""
        while True:
            if (reason := name_taken(self)) is not None:
                raise StartupError(reason)
            if time.monotonic() >= self._created + wait_s:
                return
            time.sleep(0.1)

    # -- subscriptions (executor thread): O(1) per message -------------------------------------
    def _on_speed(self, data: bytes) -> None:
        self._inbox("speed", self.sub_speed.topic_name, data)

    def _on_wob(self, data: bytes) -> None:
        self._inbox("wob", self.sub_wob.topic_name, data)

    def _inbox(self, kind: str, topic: str, data: bytes) -> None:
        value = float64_from_cdr(data)
        if value is None:
            try:
                value = deserialize_message(data, Float64).data
            except Exception:
                value = math.nan  # undecodable: rejected and counted like any bad value
        ok = self.session.submit(kind, value, (topic, data) if self.recorder else None)
        if self.gate is not None:
            self.gate.answer(kind)
        now = time.monotonic()
        if ok:
            if self.gate is None and now - self._last_notify >= 1e-3:   # wake-ups rate-limited
                self._last_notify = now
                self.runner.notify()
        elif now >= self._next_reject_note:                               # log + diagnostics <= 1/s
            total = self.session.rejected_total
            n, self._rejects_noted = total - self._rejects_noted, total
            self._next_reject_note = now + 1.0
            self.get_logger().warning(f"{topic}: {self.session.last_rejection} ({n} rejected since the last "
                                      "note); keeping the last good setpoint")
            self.runner.request_diagnostics()

    # -- stepping thread ---------------------------------------------------------------------
    def _publish(self, s) -> None:
        sec, nsec = divmod(s.time_ns, 1_000_000_000)
        f64 = float64_cdr
        out = [self._clock_cdr.pack((sec, nsec)), self._js_cdr.pack(
            (sec, nsec, s.top_angle_rad, s.bit_angle_rad, s.top_speed_rad_s, s.bit_speed_rad_s,
             s.surface_torque_nm, s.bit_torque_nm)), f64(s.bit_speed_rad_s), f64(s.bit_torque_nm),
            None if s.severity is None else f64(s.severity), f64(s.speed_reference_rad_s),
            f64(s.wob_reference_n), f64(s.surface_torque_nm)]
        now = time.monotonic()
        if now >= self._matched_at:  # refresh which topics have subscribers (10 Hz)
            self._matched = {p for p in self.pubs if p.get_subscription_count() > 0}
            self._matched_at = now + 0.1
        rec = self.recorder
        for pub, data in zip(self.pubs, out, strict=True):
            if data is None:
                continue
            if pub in self._matched:   # DDS write skipped while nobody listens
                pub.publish(data)
            if rec is not None:
                rec.write(self._topics[pub], data, s.time_ns)
        if rec is not None and not self._record_failed and getattr(rec, "error", None) is not None:
            self._record_failed = True
            self.get_logger().error(f"recording failed: {rec.error}; the sim keeps running, messages are "
                                    "counted as lost, and the exit code will be 1")
            self.runner.request_diagnostics()

    def _record_inputs(self, tags: list, time_ns: int) -> None:
        for topic, msg in tags:
            self.recorder.write(topic, msg, time_ns)

    def _publish_event(self, ev: dict) -> None:
        msg = String(data=json.dumps(ev, separators=(",", ":")))
        self.pub_events.publish(msg)
        if self.recorder is not None:
            self.recorder.write(self.pub_events.topic_name, msg, self.session.time_ns)
        self.get_logger().info(f"event: {msg.data if ev['event'] != 'start' else 'start'}")

    def _publish_diagnostics(self, snap) -> None:
        arr = diagnostics_msg(snap, f"{self.get_fully_qualified_name().lstrip('/')}: rig")
        self.pub_diag.publish(arr)
        if self.recorder is not None:
            self.recorder.write(self.pub_diag.topic_name, arr, snap.time_ns)
        if snap.level == 2:
            self.get_logger().error(snap.message, throttle_duration_sec=5.0)

    def _log(self, level: str, text: str) -> None:
        log = self.get_logger()  # one call site per severity (rclpy requires it)
        if level == "error":
            log.error(text)
        elif level == "warn":
            log.warning(text)
        else:
            log.info(text)

    def _on_runner_error(self, exc: BaseException) -> None:
        self.runner_error = exc
        self.get_logger().fatal(f"stepping loop failed: {exc!r}")

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self.runner.start()

    def shutdown(self) -> int:
        """Stop stepping, log the summary, finish the recording; exit code 0, 1 (failure) or 3
        (lock-step controller stopped answering) (idempotent)."""
        if self._exit_code is not None:
            return self._exit_code
        self.runner.stop()
        self.get_logger().info(self.runner.summary())
        code = 1 if self.runner_error is not None else (3 if self.runner.gave_up else 0)
        if self.recorder is not None:
            try:
                self.recorder.close()
                self.get_logger().info(f"recording finished: {self.recorder.path}")
            except Exception as exc:
                self.get_logger().error(f"recording failed: {exc}")
                code = 1
        self._exit_code = code
        return code
