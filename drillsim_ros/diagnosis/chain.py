"""The measurement chain: what happens to the bit's true speed and torque before they are recorded.

One model, used both by the synthetic generator (to make records) and by the fitter (to pass a
law's prediction through the same chain before it is compared with the data):

    measured torque = S_W[ block_k[ L_tau[ D_d[ true torque ] ] ] + noise ]
    measured speed  = S_W[ block_k[ true speed ] + noise ]

D_d: pure delay of the torque channel by ``delay_s`` (DAQ channels misaligned by a fixed time);
L_tau: first-order lag tau dy/dt = u - y (a sensor/anti-alias filter); block_k: averages of k
consecutive samples (down-sampling, as the paper's 10 kHz -> 50 Hz sub, Sec. 1); S_W: centred
moving average of W samples (the "time-sliding window average" of Sec. 2.2). Both the lag and the
delay are linear and time invariant, so the law's unknown scale b0 stays a linear parameter after
the chain (fitting.py solves it in closed form).

:func:`estimate_smoothing_window` estimates W from the data (the noise spectrum after a W-box has
nulls at multiples of rate/W) and reports W = 1 when the record shows no such nulls (e.g. a raw
simulator recording with no noise).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter, savgol_filter, welch

__all__ = [
    "MeasurementChain",
    "block_average",
    "centred_smooth",
    "delay",
    "estimate_smoothing_window",
    "first_order_lag",
    "runs",
    "unsmoothed_speed",
]


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the True runs of ``mask`` (two int arrays)."""
    m = np.concatenate(([False], np.asarray(mask, bool), [False])).astype(np.int8)
    d = np.diff(m)
    return np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]


def block_average(x: np.ndarray, k: int) -> np.ndarray:
    """Means of consecutive blocks of k samples along axis 0 (trailing partial block dropped)."""
    if k <= 1:
        return np.asarray(x, float)
    n = (x.shape[0] // k) * k
    return x[:n].reshape(n // k, k, *x.shape[1:]).mean(axis=1)


@functools.lru_cache(maxsize=32)
def _window_index(n: int, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    i = np.arange(n)
    lo = np.clip(i - (window - 1) // 2, 0, n)
    hi = np.clip(i + window // 2 + 1, 0, n)
    return lo, hi, 1.0 / (hi - lo)


def centred_smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (odd or even; shrinking at the ends)."""
    x = np.asarray(x, float)
    if window <= 1:
        return x.copy()
    c = np.empty(x.size + 1)
    c[0] = 0.0
    np.cumsum(x, out=c[1:])
    lo, hi, inv = _window_index(x.size, int(window))
    return (c[hi] - c[lo]) * inv


def first_order_lag(u: np.ndarray, tau_s: float, dt_s: float, y0: float | None = None,
                    trapezoidal: bool = True) -> np.ndarray:
    """First-order lag tau dy/dt = u - y of samples ``u`` [any unit], shape (n,).

    ``trapezoidal``: the input is the average over each sample interval (bilinear-like, for block
    averaged data); otherwise zero-order hold (exact for a signal held over each step). Starts at
    steady state ``y0`` (default u[0]).
    """
    u = np.asarray(u, float)
    if tau_s <= 0.0 or u.size == 0:
        return u.copy()
    a = float(np.exp(-dt_s / tau_s))
    y0 = float(u[0]) if y0 is None else float(y0)
    if trapezoidal:
        b = 0.5 * (1.0 - a)
        # state for y[-1] = y0, u[-1] = u[0]: z = a y0 + b u0, so y[0] = b u0 + z
        y, _ = lfilter([b, b], [1.0, -a], u, zi=[a * y0 + b * u[0]])
        return y
    y, _ = lfilter([1.0 - a], [1.0, -a], u, zi=[a * y0])
    return y


def delay(x: np.ndarray, delay_s: float, dt_s: float) -> np.ndarray:
    """x(t - delay_s) by linear interpolation on the uniform grid (held at the start), shape (n,)."""
    x = np.asarray(x, float)
    if delay_s == 0.0 or x.size == 0:
        return x.copy()
    s = delay_s / dt_s
    k = int(np.floor(s))
    f = s - k
    n = x.size
    # y[i] = (1 - f) x[i - k] + f x[i - k - 1], indices clipped to [0, n - 1]
    def shifted(j: int) -> np.ndarray:
        if j >= 0:
            j = min(j, n)
            return np.concatenate((np.full(j, x[0]), x[: n - j]))
        j = min(-j, n)
        return np.concatenate((x[j:], np.full(j, x[-1])))

    y = shifted(k)
    if f > 0.0:
        y = (1.0 - f) * y + f * shifted(k + 1)
    return y


@dataclass(frozen=True)
class MeasurementChain:
    """Chain parameters: torque-channel delay [s] and lag [s], block size, centred window [samples]."""

    delay_s: float = 0.0
    tau_s: float = 0.0
    block: int = 1
    window: int = 1

    def torque_sensor(self, torque_nm: np.ndarray, dt_s: float, trapezoidal: bool = False) -> np.ndarray:
        """D_d then L_tau at the sampling step ``dt_s`` (before block averaging)."""
        y = delay(torque_nm, self.delay_s, dt_s) if self.delay_s else np.asarray(torque_nm, float)
        return first_order_lag(y, self.tau_s, dt_s, trapezoidal=trapezoidal) if self.tau_s else y

    def record(self, x: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """block_k, + noise (at the output rate), S_W: a sensor's output at the recorded rate."""
        y = block_average(np.asarray(x, float), self.block)
        if noise is not None:
            y = y + noise[: y.size]
        return centred_smooth(y, self.window)


def unsmoothed_speed(w: np.ndarray, window: int, dt: float) -> np.ndarray:
    """First-order inverse of the chain's smoothing for the law's speed input [rad/s].

    A W-sample centred box (plus the block average) has variance ~W^2/12 samples^2, so the
    measured speed is w + (W^2 dt^2 / 24) w'' to second order; the law is evaluated at
    w - (W^2 dt^2/24) w'' (w'' by a cubic Savitzky-Golay filter over 2W + 3 samples) and its output
    smoothed like the data. Without this, S[T(w)] - T(S[w]) ~ T'(w) w'' W^2 dt^2 / 24 is a loop drawn
    by the chain alone wherever the law is steep and the speed curves (early slip).
    """
    if window <= 1:
        return np.asarray(w, float)
    n = 2 * window + 3
    if n >= w.size:
        return np.asarray(w, float)
    w2 = savgol_filter(w, n | 1, 3, deriv=2, delta=dt)
    return w - (window * window * dt * dt / 24.0) * w2


MAX_LOG_MISFIT = 4.0  # mean squared log-PSD misfit above which the spectrum is not filtered noise
NOTCH_DEPTH = 4.0  # a box filter's spectral null must be >= 4x (6 dB) below its side lobes


def estimate_smoothing_window(
    x: np.ndarray, mask: np.ndarray, rate_hz: float, max_window: int = 15
) -> tuple[int, float]:
    """Width W [samples] of a centred moving average applied to noisy data, from the noise spectrum.

    A W-sample box has spectral nulls at multiples of rate/W: the power spectrum of the first
    difference of the record (which suppresses the slow stick-slip signal) over the smooth parts
    ``mask`` (transitions excluded) is matched, above 3 Hz, against
    c |sin(pi f W / fs) / (W sin(pi f / fs))|^2 sin^2(pi f / fs) + floor for W = 1..max_window.
    A W >= 3 is accepted only when the data show its nulls (the spectrum at the nulls at least
    NOTCH_DEPTH below the side lobes between them), and only when some W fits the spectrum at all
    (misfit <= MAX_LOG_MISFIT); a smooth signal without noise has neither and gives W = 1.
    Returns (W, relative misfit improvement of W over W = 1, in [0, 1]).
    """
    nper = 64
    starts, ends = runs(mask)
    psd = np.zeros(nper // 2 + 1)
    nseg = 0
    f = None
    for s, e in zip(starts, ends):
        if e - s < nper + 1:
            continue
        f, pxx = welch(np.diff(x[s:e]), fs=rate_hz, nperseg=nper, detrend="linear")
        psd += pxx * (e - s)
        nseg += e - s
    if nseg == 0 or f is None:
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
    if errs_a.min() > MAX_LOG_MISFIT:  # no box-filtered noise floor: a smooth, noise-free signal
        return 1, 0.0
    order = np.argsort(errs_a, kind="stable")
    for j in order:
        W = int(j + 1)
        if W == 1:
            return 1, 0.0
        if W >= 3 and not _has_nulls(f, psd, rate_hz, W):
            continue
        return W, float(1.0 - errs_a[W - 1] / max(errs_a[0], 1e-300))
    return 1, 0.0


def _has_nulls(f: np.ndarray, psd: np.ndarray, rate_hz: float, W: int) -> bool:
    """True when the PSD is NOTCH_DEPTH lower at the box's nulls k fs/W than at the lobes beside them."""
    ratios = []
    lo_f, hi_f = f[1], 0.49 * rate_hz
    for k in range(1, W // 2 + 1):
        fn = k * rate_hz / W
        if fn >= hi_f:
            break
        lobes = [fl for fl in ((k - 0.5) * rate_hz / W, (k + 0.5) * rate_hz / W) if lo_f <= fl < hi_f]
        if not lobes:
            continue
        pn = float(np.interp(fn, f, psd)) + 1e-300
        pl = float(np.mean([np.interp(fl, f, psd) for fl in lobes])) + 1e-300
        ratios.append(np.log(pl / pn))
    return bool(ratios) and float(np.exp(np.mean(ratios))) >= NOTCH_DEPTH
