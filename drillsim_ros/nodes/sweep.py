"""``sweep`` node (``drillsim_sweep``): stability maps as a ROS 2 service. Thin adapter over
:mod:`drillsim_ros.sweep`.

Parameters (types are exact: doubles must be given as doubles, e.g. ``rpm_min:=60.0``):

=============== ======= ============================ ==========================================
name            type    default                      meaning / range
=============== ======= ============================ ==========================================
rpm_min         double  50.0                         first surface speed [RPM], (0, 1000]
rpm_max         double  160.0                        last surface speed [RPM] (included on grid)
rpm_step        double  5.0                          [RPM], (0, 1000]
wob_min_kn      double  22.0                         first WOB [kN], [0, 5000]
wob_max_kn      double  267.0                        last WOB [kN] (included on grid)
wob_step_kn     double  10.208333333333334           [kN] (25 values over 22..267 kN), (0, 5000]
model           string  hysteretic                   reversible | hysteretic
beta1           double  0.14                         Eq. 13, [0, 0.99]
beta2           double  10.6                         Eq. 13, [0, 1000]
sim_time_s      double  150.0                        simulated time per point [s], (0, 3600]
settle_time_s   double  100.0                        transient discarded [s], [0, 3600], < sim_time_s
output_dir      string  stability_map                directory for the CSV/PNG/JSON files
scheduler       string  ""                           Dask scheduler address; empty = local processes
=============== ======= ============================ ==========================================

Services (std_srvs/Trigger): ``~/run`` validates the parameters, starts the sweep in a background
thread and answers at once (``success`` false with the reason on a bad grid or when a sweep is
already running); ``~/cancel`` stops a running sweep. Parameters changed during a sweep apply
to the next run (the running job keeps its snapshot).

Topics: ``~/progress`` std_msgs/Float64 (0..1); ``/diagnostics``; ``~/stability_map``
std_msgs/Float64MultiArray (reliable, transient local, depth 1) with layout dims ``rpm`` then
``wob`` (sizes and strides), row-major SS; a point the kernel flagged as failed is NaN there
(not a number) and is counted in diagnostics and summary.json. Axis values are in summary.json.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from ..model.laws import PAPER
from ..sweep.engine import MODELS, SweepCancelled, SweepSpec
from ..sweep.executors import StabilityMap, default_workers, run_map
from ..sweep.grid import MAX_GRID_POINTS, GridError, arange_inclusive, validate_axis

__all__ = ["SweepNode", "main"]

NODE_NAME = "drillsim_sweep"
RPM_MAX = 1000.0
WOB_MAX_KN = 5000.0

# name: (default, description, (min, max) or None, additional constraints)
_DOUBLES: dict[str, tuple[float, str, tuple[float, float]]] = {
    "rpm_min": (50.0, "first surface speed [RPM]", (1e-3, RPM_MAX)),
    "rpm_max": (160.0, "last surface speed [RPM], included when on the grid", (1e-3, RPM_MAX)),
    "rpm_step": (5.0, "surface-speed step [RPM]", (1e-3, RPM_MAX)),
    "wob_min_kn": (22.0, "first weight on bit [kN]", (0.0, WOB_MAX_KN)),
    "wob_max_kn": (267.0, "last weight on bit [kN], included when on the grid", (0.0, WOB_MAX_KN)),
    "wob_step_kn": (245.0 / 24.0, "weight-on-bit step [kN]", (1e-3, WOB_MAX_KN)),
    "beta1": (0.14, "Eq. 13 beta1 [-] (hysteretic model only)", (0.0, 0.99)),
    "beta2": (PAPER["beta2"], "Eq. 13 beta2 [s^2/rad] (hysteretic model only)", (0.0, 1000.0)),
    "sim_time_s": (150.0, "simulated time per grid point [s]", (1e-3, 3600.0)),
    "settle_time_s": (100.0, "transient discarded before SS is measured [s], < sim_time_s", (0.0, 3600.0)),
}
_STRINGS: dict[str, tuple[str, str, str]] = {
    "model": ("hysteretic", "bit/rock law", "one of: " + ", ".join(MODELS)),
    "output_dir": ("stability_map", "directory for stability_map.csv/.png and summary.json", ""),
    "scheduler": ("", "Dask scheduler address (tcp://host:port); empty = local process pool", ""),
}


class SweepNode(Node):
    """Service adapter: parameters -> SweepSpec + grid -> background run_map -> topics and files."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        for name, (default, desc, (lo, hi)) in _DOUBLES.items():
            self.declare_parameter(name, float(default), ParameterDescriptor(
                name=name, type=ParameterType.PARAMETER_DOUBLE, description=desc,
                floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]))
        for name, (default, desc, constraints) in _STRINGS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                name=name, type=ParameterType.PARAMETER_STRING, description=desc,
                additional_constraints=constraints))
        self.add_on_set_parameters_callback(self._on_set)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._map_pub = self.create_publisher(Float64MultiArray, "~/stability_map", latched)
        self._progress_pub = self.create_publisher(Float64, "~/progress", 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Trigger, "~/run", self._on_run)
        self.create_service(Trigger, "~/cancel", self._on_cancel)
        self.create_timer(1.0, self._publish_diagnostics)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._cancel = threading.Event()
        self._job = 0
        self._state = "idle"           # idle | running | done | cancelled | error
        self._message = "no sweep run yet"
        self._done = 0
        self._total = 0
        self._t_start = 0.0
        self._last: StabilityMap | None = None
        self.get_logger().info("ready: call ~/run to start a sweep")

    # -- parameters ------------------------------------------------------------------------------
    def _on_set(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "model" and p.value not in MODELS:
                return SetParametersResult(successful=False,
                                           reason=f"model must be one of {', '.join(MODELS)}")
            if p.name in _DOUBLES and not math.isfinite(p.value):
                return SetParametersResult(successful=False, reason=f"{p.name} must be finite")
        return SetParametersResult(successful=True)

    def _p(self, name: str):
        return self.get_parameter(name).value

    def _build_job(self) -> tuple[SweepSpec, np.ndarray, np.ndarray, Path, str | None]:
        """Snapshot the parameters and validate them; raises GridError/ValueError with the reason."""
        rpm = validate_axis(arange_inclusive(self._p("rpm_min"), self._p("rpm_max"), self._p("rpm_step"),
                                             "rpm"), "rpm", 0.0, RPM_MAX)
        wob = validate_axis(arange_inclusive(self._p("wob_min_kn"), self._p("wob_max_kn"),
                                             self._p("wob_step_kn"), "wob"), "wob", 0.0, WOB_MAX_KN,
                            min_inclusive=True)
        if rpm.size * wob.size > MAX_GRID_POINTS:
            raise GridError(f"grid of {rpm.size * wob.size} points exceeds {MAX_GRID_POINTS}")
        spec = SweepSpec(model=self._p("model"), beta1=self._p("beta1"), beta2=self._p("beta2"),
                         sim_time_s=self._p("sim_time_s"), settle_time_s=self._p("settle_time_s")).validate()
        out = Path(self._p("output_dir") or "stability_map").expanduser()
        out.mkdir(parents=True, exist_ok=True)
        return spec, rpm, wob, out, (self._p("scheduler").strip() or None)

    # -- services --------------------------------------------------------------------------------
    def _on_run(self, request, response):
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                response.success = False
                response.message = f"already running: job {self._job} ({self._done}/{self._total} points)"
                return response
            try:
                spec, rpm, wob, out, scheduler = self._build_job()
            except (GridError, ValueError, OSError) as e:
                response.success = False
                response.message = f"bad grid/parameters: {e}"
                self.get_logger().warning(response.message)
                return response
            self._job += 1
            self._cancel = threading.Event()
            self._state, self._done, self._total = "running", 0, rpm.size * wob.size
            self._t_start = time.monotonic()
            where = f"dask {scheduler}" if scheduler else f"local processes x{default_workers()}"
            desc = (f"job {self._job}: {rpm.size} rpm x {wob.size} wob = {self._total} points, "
                    f"rpm {rpm[0]:g}..{rpm[-1]:g}, wob {wob[0]:g}..{wob[-1]:g} kN, model {spec.model}"
                    + (f" beta1={spec.beta1:g} beta2={spec.beta2:g}" if spec.model == "hysteretic" else "")
                    + f", {spec.sim_time_s:g} s per point (settle {spec.settle_time_s:g} s), {where}, "
                    f"output {out}")
            self._message = desc
            self._thread = threading.Thread(target=self._run_job, name=f"sweep-job-{self._job}", daemon=True,
                                            args=(self._job, spec, rpm, wob, out, scheduler, self._cancel))
            self._thread.start()
        self.get_logger().info(f"started {desc}")
        self._publish_progress(0.0)
        response.success = True
        response.message = desc
        return response

    def _on_cancel(self, request, response):
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                response.success = False
                response.message = "no sweep running"
                return response
            self._cancel.set()
            response.success = True
            response.message = f"cancelling job {self._job}"
        self.get_logger().info(response.message)
        return response

    # -- background job --------------------------------------------------------------------------
    def _run_job(self, job: int, spec: SweepSpec, rpm: np.ndarray, wob: np.ndarray, out: Path,
                 scheduler: str | None, cancel: threading.Event) -> None:
        def progress(done: int, total: int) -> None:
            self._done, self._total = done, total
            self._publish_progress(done / total if total else 1.0)

        try:
            m = run_map(spec, rpm, wob, scheduler=scheduler, progress=progress, cancel=cancel)
            from ..sweep.output import write_all

            write_all(m, out)
            self._publish_map(m)
            n_bad = int(m.failed.sum())
            self._last = m
            self._state = "done"
            self._message = (f"job {job} done in {m.wall_s:.1f} s ({m.point_steps_per_s / 1e6:.2f} M "
                             f"point-steps/s); failed points {n_bad}; unsettled {int(m.unsettled.sum())}; "
                             f"files in {out}")
            self.get_logger().info(self._message)
        except SweepCancelled:
            self._state, self._message = "cancelled", f"job {job} cancelled"
            self.get_logger().info(self._message)
        except Exception as e:  # report, keep the node alive
            self._state, self._message = "error", f"job {job} failed: {type(e).__name__}: {e}"
            self.get_logger().error(self._message)
        self._publish_diagnostics()

    # -- publishing ------------------------------------------------------------------------------
    def _publish_progress(self, fraction: float) -> None:
        self._progress_pub.publish(Float64(data=float(min(max(fraction, 0.0), 1.0))))

    def _publish_map(self, m: StabilityMap) -> None:
        n_rpm, n_wob = m.ss.shape
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label="rpm", size=n_rpm, stride=n_rpm * n_wob),
                          MultiArrayDimension(label="wob", size=n_wob, stride=n_wob)]
        msg.layout.data_offset = 0
        msg.data = np.ascontiguousarray(m.ss, dtype=float).ravel().tolist()
        self._map_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name=f"{NODE_NAME}: sweep", hardware_id="drillsim")
        state = self._state
        m = self._last
        n_failed = int(m.failed.sum()) if (m is not None and state == "done") else 0
        if state == "error" or n_failed:
            st.level = DiagnosticStatus.ERROR if state == "error" else DiagnosticStatus.WARN
        else:
            st.level = DiagnosticStatus.OK
        st.message = self._message
        elapsed = time.monotonic() - self._t_start if state == "running" else 0.0
        vals = {"state": state, "job": self._job, "points_done": self._done, "points_total": self._total,
                "progress": f"{(self._done / self._total if self._total else 0.0):.4f}",
                "elapsed_s": f"{elapsed:.1f}", "failed_points": n_failed}
        if m is not None and state == "done":
            vals.update({"unsettled_points": int(m.unsettled.sum()), "wall_s": f"{m.wall_s:.2f}",
                         "point_steps_per_s": f"{m.point_steps_per_s:.4g}"})
        st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    def shutdown(self) -> None:
        """Cancel a running sweep and wait for its thread (bounded)."""
        self._cancel.set()
        t = self._thread
        if t is not None:
            t.join(timeout=10.0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(
        prog="python -m drillsim_ros sweep",
        description="Stability-sweep service node (drillsim_sweep): ~/run, ~/cancel, ~/progress, "
                    "~/stability_map. Parameters via --ros-args -p name:=value (doubles as 60.0).")
    parser.parse_args(remove_ros_args(["sweep", *argv])[1:])
    rclpy.init(args=["sweep", *argv])
    node = SweepNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
