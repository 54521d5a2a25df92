"""Real-time rig runtime (pure Python, no rclpy): fixed-step pacer, rig session, lock-step gate,
scenarios and the stepping loop.

The ROS node ``drillsim_ros.nodes.sim_node.SimNode`` is a thin adapter around these pieces.
"""

from .lockstep import LockstepGate
from .pacer import Pacer, PacerStats
from .runner import DiagnosticsSnapshot, RigRunner, steps_per_period
from .scenario import Scenario, ScenarioError, ScenarioState
from .session import RigSample, RigSession, SessionConfig, SetpointResult, SlidingExtrema, SlidingMean

__all__ = ["DiagnosticsSnapshot", "LockstepGate", "Pacer", "PacerStats", "RigRunner", "RigSample",
           "RigSession", "Scenario", "ScenarioError", "ScenarioState", "SessionConfig", "SetpointResult",
           "SlidingExtrema", "SlidingMean", "steps_per_period"]
