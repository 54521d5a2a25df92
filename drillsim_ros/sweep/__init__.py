"""Stability sweep (paper Sec. 4): grid parsing, batched engine, executors, output files."""

from .engine import MODELS, ChunkResult, SweepCancelled, SweepSpec, run_chunk
from .executors import StabilityMap, run_map
from .grid import GridError, parse_axis

__all__ = ["MODELS", "ChunkResult", "GridError", "StabilityMap", "SweepCancelled", "SweepSpec",
           "parse_axis", "run_chunk", "run_map"]
