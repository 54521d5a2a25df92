"""Controller scorecards: ``evaluate`` (run controllers against a scenario in lock-step) and
``analyze`` (the same numbers and figures from any sim MCAP). See docs/controllers.md.

    run = load_run("run1.mcap"); phases = score(run)   # list of per-phase dicts (metrics.py)
"""

from .data import AnalysisError, RunData, load_run, segments
from .metrics import SS_WINDOW_S, STICK_FRACTION, SUPPRESS_SS, SUPPRESS_WINDOW_S, Segment, phase_metrics
from .report import score

__all__ = ["SS_WINDOW_S", "STICK_FRACTION", "SUPPRESS_SS", "SUPPRESS_WINDOW_S", "AnalysisError", "RunData",
           "Segment", "load_run", "phase_metrics", "score", "segments"]
