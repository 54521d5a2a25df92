"""Stability sweep (paper Sec. 4): grid parsing, batched engine, Monte Carlo maps, executors, output files.

Exports are resolved lazily (PEP 562) so that ``drillsim_ros.sweep.worker`` can be imported by a
fresh pool worker without pulling in numpy/numba first.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MODELS": "engine", "ChunkResult": "engine", "SweepCancelled": "engine", "SweepSpec": "engine",
    "run_chunk": "engine", "check_measurable": "engine", "StabilityMap": "executors", "run_map": "executors",
    "MonteCarloMap": "executors", "run_mc_map": "executors", "SchedulerError": "executors",
    "MonteCarloSpec": "montecarlo", "GridError": "grid", "parse_axis": "grid",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
