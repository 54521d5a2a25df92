"""Stick-slip cycle segmentation and the measurement-chain guard.

A cycle runs from one stick onset (``drillsim_ros.model.analysis.stick_onsets``) to the next.
Inside it, *slip* samples are those with bit speed above ``stick_fraction * Omega``; the law is
fitted only there. Samples within ``guard`` samples of a stick/slip transition are excluded from
fitting and scoring: block averaging plus centred smoothing mixes stick and slip values there and
draws loops in the torque-speed plane that no bit/rock effect causes. The guard is derived from
the smoothing window, which is estimated from the data (:func:`estimate_smoothing_window`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from drillsim_ros.model.analysis import stick_onsets

from .io import DiagnosisInputError, Record

__all__ = ["MIN_CYCLES", "Segmentation", "estimate_smoothing_window", "segment"]

MIN_CYCLES = 8  # one-sided paired signed-rank test on k cycles reaches p < 0.01 only for k >= 8
STICK_FRACTION = 0.05
REARM_FRACTION = 0.5


@dataclass
class Segmentation:
    """Cycle structure of a record (arrays of shape (n,) unless stated).

    onsets: stick-onset sample indices, shape (k + 1,) for k complete cycles;
    cycle: cycle number per sample, -1 outside complete cycles; slip: bit speed above the stick
    threshold; fit: slip samples away from transitions (used to fit and score);
    omega_ref_rad_s: reference speed (mean surface speed, or mean bit speed when unknown);
    window: estimated centred-smoothing window [samples]; guard: excluded samples each side of a
    transition; accel_rad_s2: bit acceleration estimated from the measured speed;
    accel_noise_rad_s2: its noise (spread in stick phases), samples with |a| below twice it are not fitted.
    """

    onsets: np.ndarray
    cycle: np.ndarray
    slip: np.ndarray
    fit: np.ndarray
    omega_ref_rad_s: float
    window: int
    window_evidence: float
    guard: int
    accel_rad_s2: np.ndarray
    accel_noise_rad_s2: float = 0.0

    @property
    def n_cycles(self) -> int:
        return int(self.onsets.size - 1)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the True runs of ``mask``."""
    m = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(m)
    return np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]


def estimate_smoothing_window(
    x: np.ndarray, mask: np.ndarray, rate_hz: float, max_window: int = 15
) -> tuple[int, float]:
    """Width W [samples] of a centred moving average applied to noisy data, from the noise spectrum.

    A W-sample box has spectral nulls at multiples of rate/W: the power spectrum of the first
    difference of the record (which suppresses the slow stick-slip signal) over the smooth parts
    ``mask`` (transitions excluded) is matched, above 3 Hz, against
    c |sin(pi f W / fs) / (W sin(pi f / fs))|^2 sin^2(pi f / fs) + floor for W = 1..max_window.
    Returns (W, relative misfit improvement of W over W = 1, in [0, 1]).
    """
    from scipy.signal import welch

    nper = 64
    starts, ends = _runs(mask)
    psd = np.zeros(nper // 2 + 1)
    nseg = 0
    for s, e in zip(starts, ends):
        if e - s < nper + 1:
            continue
        f, pxx = welch(np.diff(x[s:e]), fs=rate_hz, nperseg=nper, detrend="linear")
        psd += pxx * (e - s)
        nseg += e - s
    if nseg == 0:
        return 1, 0.0
    band = (f > min(3.0, 0.1 * rate_hz)) & (f < 0.49 * rate_hz)
    if band.sum() < 5:
        return 1, 0.0
    lp = np.log(psd[band] + 1e-300)
    ff = f[band] / rate_hz
    errs = []
    for W in range(1, max_window + 1):
        h = np.sin(np.pi * ff * W) / (W * np.sin(np.pi * ff))
        m = h * h * np.sin(np.pi * ff) ** 2
        m = np.log(m + 1e-4 * m.max())
        c = np.mean(lp - m)
        errs.append(float(np.mean((lp - m - c) ** 2)))
    errs_a = np.asarray(errs)
    W = int(np.argmin(errs_a) + 1)
    return W, float(1.0 - errs_a[W - 1] / max(errs_a[0], 1e-300))


def acceleration(w: np.ndarray, dt: float) -> np.ndarray:
    """Bit acceleration [rad/s^2] by a quadratic Savitzky-Golay derivative over ~40 ms (>= 3 samples)."""
    n = max(3, round(0.04 / dt) | 1)
    if n >= w.size:
        return np.gradient(w, dt)
    return savgol_filter(w, n, 2, deriv=1, delta=dt)


def segment(rec: Record, omega_ref_rad_s: float | None = None, min_cycles: int = MIN_CYCLES) -> Segmentation:
    """Split ``rec`` into stick-slip cycles; raise DiagnosisInputError when too few are found."""
    w = rec.bit_speed_rad_s
    if omega_ref_rad_s is None:
        if rec.surface_speed_rad_s is not None:
            omega_ref_rad_s = float(np.mean(rec.surface_speed_rad_s))
        else:
            omega_ref_rad_s = float(np.mean(w))
    if not omega_ref_rad_s > 0:
        raise DiagnosisInputError(
            f"{rec.source}: mean speed {omega_ref_rad_s:.3g} rad/s is not positive; "
            "the diagnosis needs forward rotation with stick-slip"
        )
    on = stick_onsets(w, omega_ref_rad_s, STICK_FRACTION, REARM_FRACTION)
    k = on.size - 1
    if k < min_cycles:
        raise DiagnosisInputError(
            f"{rec.source}: found {max(k, 0)} complete stick-slip cycle(s) (stick = bit speed below "
            f"{STICK_FRACTION:g} x {omega_ref_rad_s:.3g} rad/s); need at least {min_cycles} for "
            "held-out cycle scoring. Use a longer record or one with stick-slip."
        )
    n = rec.n
    cycle = np.full(n, -1, dtype=np.int64)
    for c in range(k):
        cycle[on[c] : on[c + 1]] = c
    slip = (w > STICK_FRACTION * omega_ref_rad_s) & (cycle >= 0)
    stick = (w <= STICK_FRACTION * omega_ref_rad_s) & (cycle >= 0)
    # smoothing window from the noise in the smooth parts of the record (transitions excluded)
    smooth_parts = np.zeros(n, dtype=bool)
    for m in (slip, stick):
        s0, e0 = _runs(m)
        for s, e in zip(s0, e0):
            smooth_parts[s + 15 : e - 15] = True
    wt, rt = estimate_smoothing_window(rec.bit_torque_nm, smooth_parts, rec.rate_hz)
    ws, rs = estimate_smoothing_window(w, smooth_parts, rec.rate_hz)
    window, evidence = (wt, rt) if rt >= rs else (ws, rs)
    guard = window + 2
    fit = slip.copy()
    starts, ends = _runs(slip)
    for s, e in zip(starts, ends):
        fit[s : min(e, s + guard)] = False
        fit[max(s, e - guard) : e] = False
    # acceleration resolution: in stick interiors the true acceleration is 0, so the spread of the
    # estimate there is its noise; where |a| < 2 sigma_a the sign of the acceleration is not resolved
    # and no acceleration-dependent law (Eq. 13) can be tested, so those samples are left out
    accel = acceleration(w, rec.dt_s)
    st_int = stick & smooth_parts
    if st_int.sum() >= 20:
        a0 = accel[st_int]
        sigma_a = float(1.4826 * np.median(np.abs(a0 - np.median(a0))))
    else:
        sigma_a = 0.0
    fit &= np.abs(accel) > 2.0 * sigma_a
    if not fit.any():
        raise DiagnosisInputError(
            f"{rec.source}: no slip samples left after excluding the stick/slip "
            f"transitions ({guard} samples each side)"
        )
    return Segmentation(
        on, cycle, slip, fit, float(omega_ref_rad_s), int(window), float(evidence), int(guard), accel, sigma_a
    )
