"""Signal analysis of bit-speed records: stick-slip severity and stick-slip frequency (Sec. 4)."""

from __future__ import annotations

import numpy as np

__all__ = ["severity", "stick_onsets", "stick_slip_frequency"]


def severity(bit_speed_rad_s: np.ndarray, top_speed_rad_s: float | np.ndarray) -> np.ndarray:
    """SS = (w_max - w_min) / (2 Omega) along axis 0 (Sec. 4). Shape: input without axis 0.

    ``top_speed_rad_s``: the top-drive speed over the same window, shape like ``bit_speed_rad_s``
    (Omega = its MEAN along axis 0, so a controller that modulates the speed is scored by the
    speed it drove), or Omega itself (a scalar, or an array of shape ``bit_speed.shape[1:]``).
    """
    w = np.asarray(bit_speed_rad_s, float)
    om = np.asarray(top_speed_rad_s, float)
    if om.ndim > 0 and om.ndim == w.ndim and om.shape[0] == w.shape[0]:
        om = om.mean(axis=0)
    return (w.max(axis=0) - w.min(axis=0)) / (2.0 * np.abs(om))


def stick_onsets(bit_speed_rad_s: np.ndarray, omega_ref_rad_s: float, stick_fraction: float = 0.05,
                 rearm_fraction: float = 0.5) -> np.ndarray:
    """Sample indices where the bit enters a stick phase, shape (k,).

    A Schmitt trigger: a stick starts when the speed falls below ``stick_fraction * Omega`` and
    the detector re-arms only once the speed has risen above ``rearm_fraction * Omega``, so noise
    and the chatter of a sticking bit do not count as extra cycles.
    """
    w = np.asarray(bit_speed_rad_s, float).ravel()
    low = stick_fraction * abs(omega_ref_rad_s)
    high = rearm_fraction * abs(omega_ref_rad_s)
    below = w < low
    above = w > high
    # state machine, vectorised: last "event" (below or above) seen before each sample
    marks = np.where(below, -1, np.where(above, 1, 0))
    idx = np.nonzero(marks)[0]
    if idx.size == 0:
        return np.zeros(0, dtype=np.int64)
    seq = marks[idx]
    change = np.nonzero(np.diff(seq) != 0)[0] + 1
    starts = np.concatenate(([0], change))
    onsets = idx[starts][seq[starts] == -1]
    if seq[0] == -1:  # record starts in stick: not a detected onset
        onsets = onsets[1:]
    return onsets.astype(np.int64)


def stick_slip_frequency(time_s: np.ndarray, bit_speed_rad_s: np.ndarray, omega_ref_rad_s: float,
                         stick_fraction: float = 0.05, rearm_fraction: float = 0.5) -> float:
    """Stick-slip frequency [Hz] = (cycles) / (time between first and last stick onset).

    Needs at least three stick onsets (two full cycles); returns NaN otherwise.
    """
    t = np.asarray(time_s, float).ravel()
    on = stick_onsets(bit_speed_rad_s, omega_ref_rad_s, stick_fraction, rearm_fraction)
    if on.size < 3:
        return float("nan")
    return float((on.size - 1) / (t[on[-1]] - t[on[0]]))
