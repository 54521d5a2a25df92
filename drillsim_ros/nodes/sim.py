"""``sim``: the real-time drilling-rig node (node name ``drillsim``).

Thin rclpy adapter around :mod:`drillsim_ros.runtime`: parameters -> SessionConfig, setpoint
subscriptions -> ``RigSession.submit_*``, runner samples -> publishers (+ MCAP recording).
The stepping loop runs in its own thread (the numba kernel releases the GIL); the main thread
spins the executor for the subscriptions and parameter services.

    python -m drillsim_ros sim [--ros-args -p real_time_factor:=1.0 --params-file config/sim.yaml]

Interface (relative names): subscribes ``top_drive/speed_setpoint`` [rad/s], ``wob_setpoint`` [N]
(std_msgs/Float64, reliable + transient local, depth 1); publishes ``bit/speed``, ``bit/torque``,
``top_drive/torque``, ``stick_slip_severity`` (Float64), ``joint_states`` (sensor_msgs/JointState,
``[top_drive, bit]``), ``clock`` (rosgraph_msgs/Clock) and ``diagnostics``
(diagnostic_msgs/DiagnosticArray). See docs/sim_node.md.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

__all__ = ["PARAMETERS", "main"]


@dataclass(frozen=True)
class _Param:
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()


# name -> declaration (ranges are enforced by rclpy, choices by the node)
PARAMETERS: dict[str, _Param] = {
    "dt": _Param(5e-4, "integration step [s] (the paper's 5e-4, fixed)", read_only=True),
    "publish_rate_hz": _Param(100.0, "state publishing rate [Hz] in sim time; 2000 = every step "
                              "(rounded to 1 / (k dt))", 1.0, 2000.0),
    "real_time_factor": _Param(1.0, "sim seconds per wall second; 0 = as fast as possible", 0.0, 1000.0),
    "model": _Param("hysteretic", "bit/rock law: 'hysteretic' (Eq. 12 + 13) or 'reversible' (Eq. 12, "
                    "H = 0)", choices=("hysteretic", "reversible")),
    "beta1": _Param(0.14, "hysteresis amplitude beta1 of Eq. 13 [-]", 0.0, 0.99),
    "beta2": _Param(10.6, "hysteresis acceleration scale beta2 of Eq. 13 [s^2/rad]", 0.0, 1000.0),
    "scheme": _Param("implicit", "stepper: 'implicit' (default, no chatter) or 'paper' (Sec. 4 explicit "
                     "Euler)", read_only=True, choices=("implicit", "paper")),
    "initial_speed_rad_s": _Param(4.0 * math.pi, "initial top-drive speed and speed setpoint [rad/s] "
                                  "(120 RPM)", 0.0, 100.0, read_only=True),
    "initial_wob_n": _Param(245e3, "initial weight on bit [N]", 0.0, 5e6, read_only=True),
    "string_config": _Param("", "drill-string YAML path; empty = the paper's string", read_only=True),
    "record": _Param("", "MCAP output path; empty = no recording", read_only=True),
    "ss_window_s": _Param(30.0, "sim-time window of the rolling stick-slip severity [s]", 0.01, 3600.0),
    "min_speed_setpoint_rad_s": _Param(0.0, "lowest accepted speed setpoint [rad/s]", -100.0, 100.0),
    "max_speed_setpoint_rad_s": _Param(10.0 * math.pi, "highest accepted speed setpoint [rad/s] "
                                       "(300 RPM)", 0.0, 100.0),
    "max_wob_n": _Param(500e3, "highest accepted WOB setpoint [N]", 1.0, 5e6),
    "max_catchup_s": _Param(0.1, "largest wall-time backlog replayed before it is dropped [s]", 0.0, 10.0),
    "diagnostics_period_s": _Param(1.0, "wall-time period of /diagnostics [s]", 0.05, 60.0,
                                   read_only=True),
}
_SESSION_KEYS = ("model", "beta1", "beta2", "scheme", "string_config", "initial_speed_rad_s",
                 "initial_wob_n", "ss_window_s", "min_speed_setpoint_rad_s",
                 "max_speed_setpoint_rad_s", "max_wob_n")
_RECONFIGURABLE = ("model", "beta1", "beta2", "ss_window_s", "min_speed_setpoint_rad_s",
                   "max_speed_setpoint_rad_s", "max_wob_n")

USAGE = """usage: python -m drillsim_ros sim [--help] [--ros-args ...]

Real-time torsional drill-string simulator node 'drillsim' (Ritto et al., hysteretic bit/rock law).
Subscribes top_drive/speed_setpoint [rad/s] and wob_setpoint [N] (std_msgs/Float64, reliable +
transient local); publishes bit/speed, bit/torque, top_drive/torque, stick_slip_severity,
joint_states, clock, diagnostics. SIGINT/SIGTERM shut down cleanly and finish the recording.

examples:
  python -m drillsim_ros sim
  python -m drillsim_ros sim --ros-args --params-file config/sim.yaml
  python -m drillsim_ros sim --ros-args -p publish_rate_hz:=2000.0 -p record:=/tmp/run.mcap

parameters (--ros-args -p name:=value):
"""


def _usage() -> str:
    lines = [USAGE]
    for name, p in PARAMETERS.items():
        rng = f" [{p.lo:g}, {p.hi:g}]" if p.lo is not None else ""
        ch = f" {{{'|'.join(p.choices)}}}" if p.choices else ""
        ro = " (read-only)" if p.read_only else ""
        lines.append(f"  {name:26s} default {p.default!r}{rng}{ch}{ro}\n      {p.description}")
    return "\n".join(lines)


def _make_node_class():  # rclpy imported lazily so --help and bad CLI args are fast
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from ..runtime import Pacer, RigRunner, RigSession, SessionConfig, steps_per_period
    from ..runtime.cdr import CdrTemplate, float64_cdr, float64_from_cdr

    setpoint_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
    state_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
    diag_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    level_bytes = {0: DiagnosticStatus.OK, 1: DiagnosticStatus.WARN, 2: DiagnosticStatus.ERROR}

    class SimNode(Node):
        """The ``drillsim`` node. Raises ValueError (bad parameter) or ConfigError (bad string)."""

        def __init__(self) -> None:
            super().__init__("drillsim")
            self._declare_parameters()
            get = {n: self.get_parameter(n).value for n in PARAMETERS}
            for n, p in PARAMETERS.items():
                if p.choices and get[n] not in p.choices:
                    raise ValueError(f"parameter {n} must be one of {list(p.choices)}, got {get[n]!r}")
            if get["dt"] != 5e-4:
                raise ValueError(f"parameter dt is fixed at 5e-4 s, got {get['dt']}")
            cfg = SessionConfig(**{k: get[k] for k in _SESSION_KEYS})
            self.session = RigSession(cfg)
            self.k = steps_per_period(get["publish_rate_hz"], self.session.dt_s)
            if abs(1.0 / (self.k * self.session.dt_s) - get["publish_rate_hz"]) > 1e-6:
                self.get_logger().warning(
                    f"publish_rate_hz {get['publish_rate_hz']:g} is not 2000/k; publishing at "
                    f"{1.0 / (self.k * self.session.dt_s):g} Hz")
            self.pacer = Pacer(self.session.dt_s, get["real_time_factor"], get["max_catchup_s"])

            self.pub_bit_speed = self.create_publisher(Float64, "bit/speed", state_qos)
            self.pub_bit_torque = self.create_publisher(Float64, "bit/torque", state_qos)
            self.pub_surface_torque = self.create_publisher(Float64, "top_drive/torque", state_qos)
            self.pub_ss = self.create_publisher(Float64, "stick_slip_severity", state_qos)
            self.pub_joints = self.create_publisher(JointState, "joint_states", state_qos)
            self.pub_clock = self.create_publisher(Clock, "clock", state_qos)
            self.pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", diag_qos)
            # raw (CDR bytes) subscriptions: decoded here, recorded as received, no message objects
            self.sub_speed = self.create_subscription(Float64, "top_drive/speed_setpoint",
                                                      self._on_speed, setpoint_qos, raw=True)
            self.sub_wob = self.create_subscription(Float64, "wob_setpoint", self._on_wob, setpoint_qos,
                                                    raw=True)
            self._diag_name = f"{self.get_fully_qualified_name().lstrip('/')}: rig"
            self._topic_names = {p: p.topic_name for p in (
                self.pub_bit_speed, self.pub_bit_torque, self.pub_surface_torque, self.pub_ss,
                self.pub_joints, self.pub_clock)}
            self._build_templates()
            self._matched: set = set()
            self._matched_at = -math.inf

            self.recorder = None
            if get["record"]:
                self.recorder = self._open_recorder(get["record"], setpoint_qos, state_qos, diag_qos)

            self.runner = RigRunner(self.session, self.pacer, self.k, self._publish,
                                    on_inputs=self._record_inputs if self.recorder else None,
                                    on_diagnostics=self._publish_diagnostics,
                                    diagnostics_period_s=get["diagnostics_period_s"],
                                    on_error=self._on_runner_error)
            self.runner_error: BaseException | None = None
            self.add_on_set_parameters_callback(self._on_set_parameters)
            self.get_logger().info(
                f"drillsim: {self.session.cfg.model} law, {1.0 / (self.k * self.session.dt_s):g} Hz "
                f"publishing, real_time_factor {self.pacer.real_time_factor:g}, "
                f"setpoints {self.session.speed_setpoint_rad_s:g} rad/s / {self.session.wob_setpoint_n:g} N"
                + (f", recording to {get['record']}" if self.recorder else ""))

        # -- parameters --------------------------------------------------------------------
        def _declare_parameters(self) -> None:
            for name, p in PARAMETERS.items():
                d = ParameterDescriptor(name=name, description=p.description, read_only=p.read_only)
                if p.lo is not None:
                    d.floating_point_range = [FloatingPointRange(from_value=float(p.lo),
                                                                 to_value=float(p.hi), step=0.0)]
                if p.choices:
                    d.additional_constraints = "one of: " + ", ".join(p.choices)
                self._coerce_int_override(name, p.default)
                try:
                    self.declare_parameter(name, p.default, d)
                except Exception as exc:  # InvalidParameterTypeException / ...ValueException
                    hint = " (write floats with a decimal point, e.g. 0.0)" \
                        if isinstance(p.default, float) and "type" in str(exc) else ""
                    raise ValueError(f"parameter {name}: {exc}{hint}") from None

        def _coerce_int_override(self, name: str, default: Any) -> None:
            """Accept ``-p real_time_factor:=0`` (an integer) for a float parameter."""
            overrides = getattr(self, "_parameter_overrides", None)
            ov = overrides.get(name) if isinstance(overrides, dict) else None
            if ov is not None and isinstance(default, float) and ov.type_ == Parameter.Type.INTEGER:
                overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(ov.value))

        def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
            changes: dict[str, Any] = {}
            new_k, new_rtf = None, None
            for prm in params:
                spec = PARAMETERS.get(prm.name)
                if spec is None:
                    continue
                if spec.choices and prm.value not in spec.choices:
                    return SetParametersResult(successful=False,
                                               reason=f"{prm.name} must be one of {list(spec.choices)}")
                if prm.name in _RECONFIGURABLE:
                    changes[prm.name] = prm.value
                elif prm.name == "publish_rate_hz":
                    new_k = steps_per_period(float(prm.value), self.session.dt_s)
                elif prm.name == "real_time_factor":
                    new_rtf = float(prm.value)
                elif prm.name == "max_catchup_s":
                    self.pacer.max_catchup_s = float(prm.value)
            if changes:
                try:
                    from dataclasses import replace
                    replace(self.session.cfg, **changes).validate(initial=False)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                self.runner.call_soon(lambda: self.session.reconfigure(**changes))
            if new_k is not None:
                self.runner.set_publish_every(new_k)
            if new_rtf is not None:
                self.runner.set_real_time_factor(new_rtf)
            return SetParametersResult(successful=True)

        # -- recording ---------------------------------------------------------------------
        def _open_recorder(self, path: str, setpoint_qos: QoSProfile, state_qos: QoSProfile,
                           diag_qos: QoSProfile):
            from ..recording import McapRecorder

            rec = McapRecorder(path)
            f64 = "std_msgs/msg/Float64"
            for pub, typ, qos in ((self.pub_bit_speed, f64, state_qos), (self.pub_bit_torque, f64, state_qos),
                                  (self.pub_surface_torque, f64, state_qos), (self.pub_ss, f64, state_qos),
                                  (self.pub_joints, "sensor_msgs/msg/JointState", state_qos),
                                  (self.pub_clock, "rosgraph_msgs/msg/Clock", state_qos),
                                  (self.pub_diag, "diagnostic_msgs/msg/DiagnosticArray", diag_qos)):
                rec.add_topic(pub.topic_name, typ, qos)  # fully resolved names
            for sub in (self.sub_speed, self.sub_wob):
                rec.add_topic(sub.topic_name, f64, setpoint_qos)
            return rec

        def _record_inputs(self, tags: list, time_ns: int) -> None:
            for topic, msg in tags:
                self.recorder.write(topic, msg, time_ns)

        # -- subscriptions (executor thread) -----------------------------------------------
        def _on_speed(self, data: bytes) -> None:
            self._submit(self.session.submit_speed, self.sub_speed.topic_name, data)

        def _on_wob(self, data: bytes) -> None:
            self._submit(self.session.submit_wob, self.sub_wob.topic_name, data)

        def _submit(self, fn, topic: str, data: bytes) -> None:
            value = float64_from_cdr(data)
            if value is None:
                try:
                    value = deserialize_message(data, Float64).data
                except Exception:
                    value = math.nan  # undecodable: rejected and counted like any bad value
            res = fn(value, tag=(topic, data) if self.recorder else None)
            if not res.accepted:
                self.get_logger().warning(f"{topic}: {res.reason}; keeping the last good setpoint",
                                          throttle_duration_sec=1.0)
                self.runner.request_diagnostics()
            self.runner.notify()

        # -- publishing (stepping thread) --------------------------------------------------
        def _build_templates(self) -> None:
            """CDR templates of /joint_states and /clock (see runtime.cdr), checked once."""
            sec, nsec, dbl = 0x7A3B2C1D, 0x6E5F4A3B, [1.234567890123e-300 * (i + 1) for i in range(6)]
            js = JointState()
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            js.name = ["top_drive", "bit"]
            js.position, js.velocity, js.effort = dbl[0:2], dbl[2:4], dbl[4:6]
            clk = Clock()
            clk.clock.sec, clk.clock.nanosec = sec, nsec
            for attempt in range(3):  # padding bytes are not initialised by rmw: retry on a clash
                try:
                    self._js_cdr = CdrTemplate(serialize_message(js),
                                               [("i", sec), ("I", nsec)] + [("d", d) for d in dbl])
                    self._clock_cdr = CdrTemplate(serialize_message(clk), [("i", sec), ("I", nsec)])
                    break
                except ValueError:
                    if attempt == 2:
                        raise
            vals = [12, 345, 1.5, -2.5, 3.25, 4.0, -5.0, 6.125]
            back = deserialize_message(self._js_cdr.pack(vals), JointState)
            got = [back.header.stamp.sec, back.header.stamp.nanosec, *back.position, *back.velocity,
                   *back.effort]
            back_clk = deserialize_message(self._clock_cdr.pack(vals[:2]), Clock)
            if got != vals or list(back.name) != ["top_drive", "bit"] or \
                    [back_clk.clock.sec, back_clk.clock.nanosec] != vals[:2]:
                raise RuntimeError("CDR template self-check failed")

        def _publish(self, s) -> None:
            sec, nsec = divmod(s.time_ns, 1_000_000_000)
            out = [(self.pub_bit_speed, float64_cdr(s.bit_speed_rad_s)),
                   (self.pub_bit_torque, float64_cdr(s.bit_torque_nm)),
                   (self.pub_surface_torque, float64_cdr(s.surface_torque_nm))]
            if s.severity is not None:
                out.append((self.pub_ss, float64_cdr(s.severity)))
            out.append((self.pub_joints, self._js_cdr.pack(
                (sec, nsec, s.top_angle_rad, s.bit_angle_rad, s.top_speed_rad_s, s.bit_speed_rad_s,
                 s.surface_torque_nm, s.bit_torque_nm))))
            out.append((self.pub_clock, self._clock_cdr.pack((sec, nsec))))
            rec = self.recorder
            now = time.monotonic()
            if now >= self._matched_at:  # refresh which topics have subscribers (10 Hz)
                self._matched = {p for p in self._topic_names if p.get_subscription_count() > 0}
                self._matched_at = now + 0.1
            matched = self._matched
            for pub, data in out:
                if pub in matched:   # DDS write skipped while nobody listens (~5 us each at 2 kHz)
                    pub.publish(data)
                if rec is not None:
                    rec.write(self._topic_names[pub], data, s.time_ns)

        def _publish_diagnostics(self, snap) -> None:
            arr = DiagnosticArray()
            sec, nsec = divmod(snap.time_ns, 1_000_000_000)
            arr.header.stamp.sec = sec
            arr.header.stamp.nanosec = nsec
            st = DiagnosticStatus(level=level_bytes[snap.level], name=self._diag_name,
                                  message=snap.message, hardware_id="drillsim")
            st.values = [KeyValue(key=k, value=v) for k, v in snap.values.items()]
            arr.status = [st]
            self.pub_diag.publish(arr)
            if self.recorder is not None:
                self.recorder.write(self.pub_diag.topic_name, arr, snap.time_ns)
            if snap.level == 2:
                self.get_logger().error(snap.message, throttle_duration_sec=1.0)

        def _on_runner_error(self, exc: BaseException) -> None:
            self.runner_error = exc
            self.get_logger().fatal(f"stepping loop failed: {exc!r}")

        # -- lifecycle ---------------------------------------------------------------------
        def start(self) -> None:
            self.runner.start()

        def shutdown(self) -> None:
            """Stop stepping, then finish the recording (closed and renamed)."""
            self.runner.stop()
            if self.recorder is not None:
                try:
                    self.recorder.close()
                    self.get_logger().info("recording finished")
                except Exception as exc:
                    self.get_logger().error(f"finishing the recording failed: {exc!r}")
                self.recorder = None

    return SimNode, rclpy


def _make_executor():
    """rclpy's C++ EventsExecutor where available (per-message cost a fraction of the Python
    SingleThreadedExecutor's, which matters for 2 kHz setpoint streams); else the Python one.
    ``DRILLSIM_EXECUTOR=single`` forces the Python executor."""
    import os

    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("DRILLSIM_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except (ImportError, AttributeError, RuntimeError):
            pass
    return SingleThreadedExecutor()


def main(argv: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit code 0, 1 (runtime failure) or 2 (bad arguments)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    from rclpy.utilities import remove_ros_args

    plain = remove_ros_args(["sim", *argv])[1:]
    if "-h" in plain or "--help" in plain:
        print(_usage())
        return 0
    if plain:
        print(f"sim: unexpected arguments {plain} (parameters go after --ros-args)\n\n{_usage()}",
              file=sys.stderr)
        return 2
    from rclpy.signals import SignalHandlerOptions

    from ..model.config import ConfigError

    SimNode, rclpy = _make_node_class()
    try:
        rclpy.init(args=["sim", *argv], signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:
        print(f"sim: bad ROS arguments: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        try:
            node = SimNode()
        except (ValueError, ConfigError, OSError) as exc:  # bad parameter / string file / record path
            print(f"sim: {exc}", file=sys.stderr)
            return 2
        executor = _make_executor()
        executor.add_node(node)
        node.start()
        while not stop.is_set() and rclpy.ok() and node.runner.running:
            executor.spin_once(timeout_sec=0.1)
        node.shutdown()
        executor.remove_node(node)
        return 1 if node.runner_error is not None else 0
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for sig, h in previous.items():
            signal.signal(sig, h)


if __name__ == "__main__":
    sys.exit(main())
