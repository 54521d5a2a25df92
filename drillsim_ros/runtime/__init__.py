"""Real-time rig runtime (pure Python, no rclpy): fixed-step pacer, rig session, stepping loop.

The ROS node ``drillsim_ros.nodes.sim`` is a thin adapter around these pieces.
"""

from .pacer import Pacer, PacerStats
from .runner import DiagnosticsSnapshot, RigRunner, steps_per_period
from .session import RigSample, RigSession, SessionConfig, SetpointResult, SlidingExtrema

__all__ = ["DiagnosticsSnapshot", "Pacer", "PacerStats", "RigRunner", "RigSample", "RigSession",
           "SessionConfig", "SetpointResult", "SlidingExtrema", "steps_per_period"]
