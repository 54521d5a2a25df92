"""Discrete filters for the reference controllers, designed and run with scipy.signal.

Continuous designs (Laplace domain) are discretised with the bilinear (Tustin) transform at the
control period (scipy.signal) and run as second-order sections, one sample per call: the
controllers are sample-by-sample by nature (one answer per state message).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

__all__ = ["SampleFilter", "bandpass_s", "highpass_s", "lead_s", "to_sos"]

Poly = tuple[np.ndarray, np.ndarray]  # (numerator, denominator) in descending powers of s


def bandpass_s(center_hz: float, bandwidth_ratio: float) -> Poly:
    """Second-order band-pass, unit gain and zero phase at ``center_hz`` [Hz].

    H(s) = (w0/Q) s / (s^2 + (w0/Q) s + w0^2), with the -3 dB edges at center / r and center * r
    (r = ``bandwidth_ratio`` > 1), i.e. 1/Q = r - 1/r.
    """
    if not (center_hz > 0 and bandwidth_ratio > 1.0):
        raise ValueError(f"need center_hz > 0 and bandwidth_ratio > 1, got {center_hz}, {bandwidth_ratio}")
    w0 = 2.0 * math.pi * center_hz
    bw = w0 * (bandwidth_ratio - 1.0 / bandwidth_ratio)
    return np.array([bw, 0.0]), np.array([1.0, bw, w0 * w0])


def highpass_s(cutoff_hz: float) -> Poly:
    """First-order high-pass s / (s + wc), ``cutoff_hz`` [Hz] > 0: removes the mean (drilling) torque."""
    if not cutoff_hz > 0:
        raise ValueError(f"need cutoff_hz > 0, got {cutoff_hz}")
    wc = 2.0 * math.pi * cutoff_hz
    return np.array([1.0, 0.0]), np.array([1.0, wc])


def lead_s(time_constant_s: float, alpha: float = 0.1) -> Poly:
    """Inverse of the first-order top-drive speed loop, (tau s + 1) / (alpha tau s + 1).

    The top drive follows its setpoint through 1 / (tau s + 1) (model/config.py TopDriveConfig), so
    the speed the controller asks for is reached with the lag removed up to ~1 / (alpha tau).
    ``time_constant_s`` = 0 gives H = 1.
    """
    if time_constant_s < 0 or not 0.0 < alpha < 1.0:
        raise ValueError(f"need time_constant_s >= 0 and 0 < alpha < 1, got {time_constant_s}, {alpha}")
    if time_constant_s == 0.0:
        return np.array([1.0]), np.array([1.0])
    return np.array([time_constant_s, 1.0]), np.array([alpha * time_constant_s, 1.0])


def to_sos(parts: list[Poly], gain: float, dt_s: float) -> np.ndarray:
    """Series connection ``gain * prod(parts)`` discretised by Tustin at ``dt_s`` [s]: sos, shape (n, 6)."""
    num, den = np.array([float(gain)]), np.array([1.0])
    for b, a in parts:
        num, den = np.polymul(num, b), np.polymul(den, a)
    bz, az = signal.bilinear(num, den, fs=1.0 / dt_s)
    return signal.tf2sos(bz, az)


class SampleFilter:
    """A discrete IIR filter (sos) advanced one sample per :meth:`step`.

    Designed and initialised with scipy; the per-sample step is the transposed direct form II
    recursion ``scipy.signal.sosfilt`` uses, written out (identical output, tested), because one
    ``sosfilt`` call per sample costs ~30-65 us of call overhead against ~1 us here, and a lock-step
    controller answers every 10 ms of sim time as fast as it can.

    ``reset(x0)`` puts it in the steady state for a constant input ``x0`` (so a filter with zero DC
    gain starts at 0 output, not with a start-up transient).
    """

    def __init__(self, sos: np.ndarray) -> None:
        self.sos = np.atleast_2d(np.asarray(sos, float))
        self._rows = [tuple(float(c) / float(r[3]) for c in r) for r in self.sos]  # a0 = 1
        self._zi0 = signal.sosfilt_zi(self.sos)  # steady state for a unit step input, shape (n, 2)
        self._z = [[0.0, 0.0] for _ in self._rows]
        self.dc_gain = float(np.prod(self.sos[:, :3].sum(axis=1) / self.sos[:, 3:].sum(axis=1)))

    def reset(self, x0: float = 0.0) -> None:
        self._z = [[float(a) * float(x0), float(b) * float(x0)] for a, b in self._zi0]

    def step(self, x: float) -> float:
        for (b0, b1, b2, _a0, a1, a2), z in zip(self._rows, self._z):
            y = b0 * x + z[0]
            z[0] = b1 * x - a1 * y + z[1]
            z[1] = b2 * x - a2 * y
            x = y
        return x

    def frequency_response(self, freq_hz: np.ndarray, dt_s: float) -> np.ndarray:
        """Complex response at ``freq_hz`` [Hz], shape like ``freq_hz``."""
        _, h = signal.sosfreqz(self.sos, worN=np.asarray(freq_hz, float), fs=1.0 / dt_s)
        return h
