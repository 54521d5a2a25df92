"""Operating-point grids for stability maps: ``LIST|START:STOP:STEP`` parsing and validation.

A grid axis is either a comma-separated list (``60,90,120``) or ``START:STOP:STEP``; STOP is
included when it falls on the grid within rounding (relative 1e-9 of STEP), so ``50:160:5`` gives
23 values and ``22:267:10.208333333333334`` gives the paper's 25 WOB values.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_AXIS_POINTS", "MAX_GRID_POINTS", "GridError", "arange_inclusive", "parse_axis",
           "validate_axis"]

MAX_AXIS_POINTS = 10_000
MAX_GRID_POINTS = 1_000_000
_ON_GRID_RTOL = 1e-9


class GridError(ValueError):
    """A grid specification is malformed or outside the allowed range."""


def arange_inclusive(start: float, stop: float, step: float, name: str = "axis") -> np.ndarray:
    """start, start + step, ... up to stop (included when on the grid within rounding), shape (n,)."""
    for label, v in (("start", start), ("stop", stop), ("step", step)):
        if not math.isfinite(v):
            raise GridError(f"{name}: {label} must be finite, got {v}")
    if step <= 0.0:
        raise GridError(f"{name}: step must be > 0, got {step:g}")
    if stop < start:
        raise GridError(f"{name}: stop ({stop:g}) must be >= start ({start:g})")
    span = (stop - start) / step
    n = math.floor(span + _ON_GRID_RTOL * max(1.0, span)) + 1
    if n > MAX_AXIS_POINTS:
        raise GridError(f"{name}: {n} values exceed the limit of {MAX_AXIS_POINTS}")
    values = start + step * np.arange(n, dtype=float)
    if abs(values[-1] - stop) <= _ON_GRID_RTOL * max(abs(step), abs(stop)) * 10:
        values[-1] = stop  # exact end point instead of start + k*step rounding noise
    return np.round(values, 12)


def validate_axis(values: np.ndarray, name: str, minimum: float, maximum: float,
                  min_inclusive: bool = False) -> np.ndarray:
    """Check an axis (finite, strictly increasing, within (minimum, maximum]); returns it as float."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise GridError(f"{name}: no values")
    if v.size > MAX_AXIS_POINTS:  # a LIST as well as START:STOP:STEP
        raise GridError(f"{name}: {v.size} values exceed the limit of {MAX_AXIS_POINTS}")
    if not np.all(np.isfinite(v)):
        raise GridError(f"{name}: values must be finite")
    if v.size > 1 and not np.all(np.diff(v) > 0):
        raise GridError(f"{name}: values must be strictly increasing")
    low_bad = v[0] < minimum if min_inclusive else v[0] <= minimum
    if low_bad or v[-1] > maximum:
        bound = "[" if min_inclusive else "("
        raise GridError(f"{name}: values must lie in {bound}{minimum:g}, {maximum:g}], "
                        f"got {v[0]:g}..{v[-1]:g}")
    return v


def parse_axis(text: str, name: str, minimum: float, maximum: float,
               min_inclusive: bool = False) -> np.ndarray:
    """Parse ``LIST`` (comma-separated) or ``START:STOP:STEP``; raises GridError with a message."""
    s = str(text).strip()
    if not s:
        raise GridError(f"{name}: empty grid specification")
    try:
        if ":" in s:
            parts = s.split(":")
            if len(parts) != 3:
                raise GridError(f"{name}: expected START:STOP:STEP, got {text!r}")
            start, stop, step = (float(p) for p in parts)
            values = arange_inclusive(start, stop, step, name)
        else:
            values = np.array([float(p) for p in s.split(",")], dtype=float)
    except ValueError as e:
        if isinstance(e, GridError):
            raise
        raise GridError(f"{name}: cannot parse {text!r} as LIST or START:STOP:STEP of numbers") from None
    return validate_axis(values, name, minimum, maximum, min_inclusive)
