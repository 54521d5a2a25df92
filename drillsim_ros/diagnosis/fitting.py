"""Nonlinear least-squares fits of the bit/rock laws on the slip phases, with the measurement model.

Laws are evaluated only through ``drillsim_ros.model.laws`` objects' ``torque()`` (the project's
single law implementation; speed RPM / acceleration rad/s^2 conversions live there).

Prediction of the measured torque for a model (``ModelSpec``):

    P = S_W[ A + b0 B ],   B = L_tau[ T_law(w, a, W; b0 = 1) ]  on slip samples, 0 elsewhere,
                           A = measured torque outside slip (stick), lag initial-state response inside,

with S_W the centred W-sample moving average estimated from the data (cycles.py): smoothing the
prediction like the data removes the curvature bias that the chain adds away from the transitions
(1/2 T'' var(w) over the window); the transitions themselves are excluded (the guard).
L_tau is the first-order sensor lag (``sensor_lag``; identity otherwise), started from the measured
torque at each slip onset. b0 enters linearly and is solved in closed form (variable projection):
one b0 for the record, or one per cycle (``rock_variability``). b1 is held at the paper's 938:
on slip samples tanh(b1 x) = 1 to machine precision, so it is not identifiable there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from drillsim_ros.model.laws import PAPER, WOB_REF_N, BitRockLaw, FlexibleLaw, HystereticLaw, ReversibleLaw

from .cycles import Segmentation, _runs
from .io import Record
from .synthetic import centred_smooth

__all__ = ["CAUSES", "Data", "Fit", "ModelSpec", "fit_model", "heldout_errors", "law_of", "prepare"]

CAUSES = ("shape", "hysteresis", "sensor_lag", "rock_variability")
B1_FIXED = PAPER["b1"]
# Weight of the breakaway-peak rows relative to a slip sample: small, so the peaks only pin the
# directions the slip samples leave flat (the law below the fitted speeds) and cannot bend the
# slip fit (a smoothed or lagged peak is biased by a few per cent).
PEAK_WEIGHT = 0.05


@dataclass(frozen=True)
class ModelSpec:
    """Which causes the model includes (a subset of CAUSES)."""

    causes: frozenset[str] = frozenset()

    def with_(self, cause: str) -> ModelSpec:
        return ModelSpec(self.causes | {cause})

    def without(self, cause: str) -> ModelSpec:
        return ModelSpec(self.causes - {cause})

    @property
    def law_name(self) -> str:
        base = "eq12" if "shape" in self.causes else "eq11"
        return base + ("+eq13" if "hysteresis" in self.causes else "")

    @property
    def label(self) -> str:
        return "+".join(["baseline", *[c for c in CAUSES if c in self.causes]])

    def names(self) -> list[str]:
        """Names of the nonlinear parameters, in vector order."""
        n = ["log_b2", "log_b3"]
        if "shape" in self.causes:
            n += ["b4", "log_b5_minus_b4"]
        if "hysteresis" in self.causes:
            n += ["beta1", "log_beta2"]
        if "sensor_lag" in self.causes:
            n += ["log_tau_s"]
        return n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [np.log(1e-6), np.log(1e-7)], [np.log(1e3), np.log(1e3)]
        if "shape" in self.causes:
            lo += [0.05, np.log(0.02)]
            hi += [3.0, np.log(4.0)]
        if "hysteresis" in self.causes:
            lo += [0.0, np.log(0.05)]
            hi += [0.95, np.log(1e3)]
        if "sensor_lag" in self.causes:
            lo += [np.log(1e-3)]
            hi += [np.log(5.0)]
        return np.asarray(lo), np.asarray(hi)


@dataclass
class Data:
    """Working set of a record for fitting (arrays of shape (n,)); cycles renumbered 0..k-1."""

    w: np.ndarray
    w_model: np.ndarray
    a: np.ndarray
    wob: np.ndarray
    T: np.ndarray
    t: np.ndarray
    cycle: np.ndarray
    slip: np.ndarray
    fit: np.ndarray
    half: np.ndarray
    runs: tuple[np.ndarray, np.ndarray]
    window: int
    dt: float
    n_cycles: int
    wob_known: bool
    peak_t: np.ndarray  # (k,) measured torque peak at each breakaway [N m]
    peak_nb_t: np.ndarray  # (k, L) measured torque around each breakaway (NaN padded) [N m]
    peak_nb_dt: np.ndarray  # (k, L) its slope [N m/s] (inverse of a sensor lag: T + tau dT/dt)
    peak_wob: np.ndarray  # (k,) WOB at breakaway [N]
    peak_wgrid: np.ndarray  # speeds [rad/s] over which the law's breakaway peak is sought
    dtorque: np.ndarray | None = None  # (n,) measured torque slope [N m/s] (Savitzky-Golay)

    def slip_idx(self) -> np.ndarray:
        return np.nonzero(self.slip)[0]


def prepare(
    rec: Record, seg: Segmentation, max_cycles: int | None = None, wob_n: float | None = None
) -> tuple[Data, np.ndarray]:
    """Working set from the complete cycles (at most ``max_cycles``, evenly spread).

    Returns (data, ids of the cycles used).
    """
    k = seg.n_cycles
    used = np.arange(k)
    if max_cycles is not None and k > max_cycles:
        used = np.unique(np.round(np.linspace(0, k - 1, max_cycles)).astype(int))
    idx = np.concatenate([np.arange(seg.onsets[c], seg.onsets[c + 1]) for c in used])
    cyc = np.searchsorted(used, seg.cycle[idx])
    if rec.wob_n is not None:
        wob = rec.wob_n[idx]
    else:
        wob = np.full(idx.size, float(wob_n) if wob_n else WOB_REF_N)
    slip = seg.slip[idx]
    # interleaved blocks (2 W + 10 samples) for the per-cycle b0 estimate of held-out cycles
    blk = 2 * seg.window + 10
    half = ((np.arange(idx.size) // blk) % 2).astype(bool)
    peak_T, nb_T, nb_dT, peak_wob = breakaway_peaks(rec, seg, used, wob)
    wgrid = np.geomspace(1e-4, max(0.3 * seg.omega_ref_rad_s, 1e-3), 80)
    d = Data(
        rec.bit_speed_rad_s[idx],
        unsmoothed_speed(rec.bit_speed_rad_s, seg.window, rec.dt_s)[idx],
        seg.accel_rad_s2[idx],
        wob,
        rec.bit_torque_nm[idx],
        rec.time_s[idx],
        cyc,
        slip,
        seg.fit[idx],
        half,
        _runs(slip),
        seg.window,
        rec.dt_s,
        int(used.size),
        rec.wob_n is not None or bool(wob_n),
        peak_T,
        nb_T,
        nb_dT,
        peak_wob,
        wgrid,
    )
    from scipy.signal import savgol_filter

    nsg = max(5, 2 * seg.window + 3) | 1
    tq = rec.bit_torque_nm
    d.dtorque = (
        savgol_filter(tq, nsg, 2, deriv=1, delta=rec.dt_s) if tq.size > nsg else np.gradient(tq, rec.dt_s)
    )[idx]
    return d, used


def breakaway_peaks(
    rec: Record, seg: Segmentation, used: np.ndarray, wob_ws: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Measured torque peak at each cycle's breakaway (stick -> slip), its slope, and the WOB there.

    The slip samples near the breakaway are excluded from the fit (the chain mixes stick and slip
    there), but the peak itself - the static torque the bit must exceed to break free - pins the
    low-speed part of the law (the fraction term's rising branch and peak, below the fitted speeds),
    which the slip samples alone leave undetermined and which sets the simulated stick-slip.
    Smoothing lowers a sharp peak slightly (of order the ramp times W dt / 4).
    """
    from scipy.signal import savgol_filter

    T = rec.bit_torque_nm
    n = max(5, 2 * seg.window + 3) | 1
    dT = savgol_filter(T, n, 2, deriv=1, delta=rec.dt_s) if T.size > n else np.gradient(T, rec.dt_s)
    reach = seg.guard + 2 * seg.window + 2
    pk, pw = [], []
    L = 2 * reach
    nbT = np.full((used.size, L), np.nan)
    nbD = np.full((used.size, L), np.nan)
    for j, c in enumerate(used):
        lo, hi = seg.onsets[c], seg.onsets[c + 1]
        sl = np.nonzero(seg.slip[lo:hi])[0]
        s0 = lo + (sl[0] if sl.size else 0)
        a, b = max(lo, s0 - reach), min(hi, s0 + reach)
        i = a + int(np.argmax(T[a:b]))
        pk.append(T[i])
        nbT[j, : b - a] = T[a:b]
        nbD[j, : b - a] = dT[a:b]
        pw.append(float(np.mean(rec.wob_n[a:b])) if rec.wob_n is not None else float(wob_ws[0]))
    return np.asarray(pk), nbT, nbD, np.asarray(pw)


def unsmoothed_speed(w: np.ndarray, window: int, dt: float) -> np.ndarray:
    """First-order inverse of the chain's smoothing for the law's speed input [rad/s].

    Block averaging plus a W-sample centred box have variance W^2/12 samples^2, so the measured
    speed is w + (W^2 dt^2 / 24) w'' to second order; the law is evaluated at w - (W^2 dt^2/24) w''
    (w'' by a cubic Savitzky-Golay filter over 2W + 3 samples) and its output smoothed like the data.
    Without this, S[T(w)] - T(S[w]) ~ T'(w) w'' W^2 dt^2 / 24 is a loop drawn by the chain alone
    wherever the law is steep and the speed curves (early slip).
    """
    if window <= 1:
        return np.asarray(w, float)
    from scipy.signal import savgol_filter

    n = 2 * window + 3
    if n >= w.size:
        return np.asarray(w, float)
    w2 = savgol_filter(w, n | 1, 3, deriv=2, delta=dt)
    return w - (window * window * dt * dt / 24.0) * w2


def unpack(spec: ModelSpec, x: np.ndarray) -> dict[str, float]:
    """Law parameters (paper units) from the nonlinear vector (b0 excluded)."""
    p = {"b1": B1_FIXED, "b2": float(np.exp(x[0])), "b3": float(np.exp(x[1])), "b4": 1.0, "b5": 2.0}
    i = 2
    if "shape" in spec.causes:
        p["b4"] = float(x[i])
        p["b5"] = float(x[i] + np.exp(x[i + 1]))
        i += 2
    if "hysteresis" in spec.causes:
        p["beta1"] = float(x[i])
        p["beta2"] = float(np.exp(x[i + 1]))
        i += 2
    if "sensor_lag" in spec.causes:
        p["tau_s"] = float(np.exp(x[i]))
    return p


def law_of(spec: ModelSpec, p: dict[str, float], b0: float = 1.0) -> BitRockLaw:
    """Law object for the parameters (the physics; tau_s is measurement, b0_cv not in the law)."""
    kw = {k: p[k] for k in ("b1", "b2", "b3")}
    if "hysteresis" in spec.causes and p.get("beta1", 0.0) > 0.0:
        return HystereticLaw(b0=b0, b4=p["b4"], b5=p["b5"], beta1=p["beta1"], beta2=p["beta2"], **kw)
    if "shape" in spec.causes:
        return FlexibleLaw(b0=b0, b4=p["b4"], b5=p["b5"], **kw)
    return ReversibleLaw(b0=b0, **kw)


def components(spec: ModelSpec, x: np.ndarray, d: Data) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) with predicted measured torque P = A + b0 B, arrays of shape (n,)."""
    p = unpack(spec, x)
    law = law_of(spec, p)
    si = d.slip_idx()
    u = np.zeros(d.w.size)
    u[si] = law.torque(d.w_model[si], d.a[si], d.wob[si])
    A = np.where(d.slip, 0.0, d.T)
    if "sensor_lag" in spec.causes:
        alpha = float(np.exp(-d.dt / p["tau_s"]))
        B = np.zeros_like(u)
        bq = 0.5 * (1.0 - alpha)  # trapezoidal input (the chain averages over each sample interval)
        tau = p["tau_s"]
        h = d.window + 1
        for s, e in zip(*d.runs):
            B[s:e], _ = lfilter([bq, bq], [1.0, -alpha], u[s:e], zi=[0.0])
            q = s - h
            if q >= 0 and d.cycle[q] == d.cycle[s] and not d.slip[q:s].any():
                # Lag state taken in the clean stick part before the breakaway (the smoothing mixes
                # the samples next to it): y[q] = T[q]; the sensor input up to the breakaway is the
                # stick ramp, i.e. the inverse lag T + tau dT/dt of the measured torque, extrapolated.
                k = np.arange(1, h)
                u_pre = d.T[q] + d.dtorque[q] * (tau + k * d.dt)
                u0 = d.T[q] + tau * d.dtorque[q]
                z = alpha * d.T[q] + bq * u0
                resp, _ = lfilter([bq, bq], [1.0, -alpha], np.concatenate([u_pre, np.zeros(e - s)]), zi=[z])
                A[s:e] = resp[h - 1 :]
            else:
                A[s:e] = d.T[s] * alpha ** np.arange(1, e - s + 1)
    else:
        B = u
    return centred_smooth(A, d.window), centred_smooth(B, d.window)


def _b0_global(A: np.ndarray, B: np.ndarray, T: np.ndarray, m: np.ndarray) -> float:
    bb = float(np.dot(B[m], B[m]))
    return float(np.dot(B[m], T[m] - A[m]) / bb) if bb > 0 else 0.0


def _b0_per_cycle(
    A: np.ndarray, B: np.ndarray, T: np.ndarray, m: np.ndarray, cyc: np.ndarray, k: int
) -> np.ndarray:
    c = cyc[m]
    num = np.bincount(c, B[m] * (T[m] - A[m]), minlength=k)
    den = np.bincount(c, B[m] * B[m], minlength=k)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def law_peak_unit(spec: ModelSpec, x: np.ndarray, d: Data) -> float:
    """Breakaway peak of the law with b0 = 1 at the reference WOB: max over low speeds, accelerating."""
    law = law_of(spec, unpack(spec, x))
    return float(np.max(law.torque(d.peak_wgrid, 1e3, law.wob_ref_n)))


def residuals(spec: ModelSpec, x: np.ndarray, d: Data, mask: np.ndarray, peaks: bool = True) -> np.ndarray:
    """Measured minus predicted torque [N m] on ``mask`` samples, b0 projected out.

    With ``peaks``, one extra row per training cycle: measured breakaway peak minus the law's peak
    (for a sensor lag, the measured peak corrected by tau dT/dt, the first-order inverse of the lag).
    """
    A, B = components(spec, x, d)
    if "rock_variability" in spec.causes:
        b0c = _b0_per_cycle(A, B, d.T, mask, d.cycle, d.n_cycles)
        r = (d.T - A - b0c[d.cycle] * B)[mask]
        b0p = b0c
    else:
        b0g = _b0_global(A, B, d.T, mask)
        r = (d.T - A - b0g * B)[mask]
        b0p = np.full(d.n_cycles, b0g)
    if not peaks:
        return r
    cyc = np.unique(d.cycle[mask])
    pk = d.peak_t[cyc]
    if "sensor_lag" in spec.causes:
        tau = unpack(spec, x)["tau_s"]
        pk = np.nanmax(d.peak_nb_t[cyc] + tau * d.peak_nb_dt[cyc], axis=1)
    pred = b0p[cyc] * law_peak_unit(spec, x, d) * d.peak_wob[cyc] / WOB_REF_N
    return np.concatenate([r, PEAK_WEIGHT * (pk - pred)])


@dataclass
class Fit:
    """A fitted model: nonlinear vector x, law parameters, b0 (global or per cycle)."""

    spec: ModelSpec
    x: np.ndarray
    params: dict[str, float]
    b0: float
    b0_cycles: np.ndarray | None
    rmse_nm: float
    n: int
    success: bool


def _basis_init(
    d: Data, mask: np.ndarray, exps: list[tuple[float, float]], b3s: np.ndarray
) -> tuple[float, float, float, float]:
    """Grid over (b4, b5, b3) with T ~ b0 u0 + c u1 solved linearly; returns best (b2, b3, b4, b5)."""
    w, a, f, T = d.w_model[mask], d.a[mask], d.wob[mask], d.T[mask]
    u0 = ReversibleLaw(b0=1.0, b2=0.0).torque(w, a, f)
    best = (np.inf, PAPER["b2"], PAPER["b3"], 1.0, 2.0)
    for b4, b5 in exps:
        for b3 in b3s:
            lawc = FlexibleLaw if (b4, b5) != (1.0, 2.0) else ReversibleLaw
            u1 = (
                lawc(b0=1.0, b2=1.0, b3=b3, **({} if lawc is ReversibleLaw else {"b4": b4, "b5": b5})).torque(
                    w, a, f
                )
                - u0
            )
            M = np.column_stack([u0, u1])
            coef, *_ = np.linalg.lstsq(M, T, rcond=None)
            if coef[0] <= 0 or coef[1] <= 0:
                continue
            r = float(np.sum((T - M @ coef) ** 2))
            lawp = lawc(
                b0=coef[0],
                b2=coef[1] / coef[0],
                b3=b3,
                **({} if lawc is ReversibleLaw else {"b4": b4, "b5": b5}),
            )
            pk = float(np.max(lawp.torque(d.peak_wgrid, 1e3, WOB_REF_N)))
            r += PEAK_WEIGHT**2 * float(np.sum((d.peak_t - pk * d.peak_wob / WOB_REF_N) ** 2))
            if r < best[0]:
                best = (r, coef[1] / coef[0], b3, b4, b5)
    return best[1], best[2], best[3], best[4]


def initial_x(spec: ModelSpec, d: Data, mask: np.ndarray, parent: Fit | None = None) -> np.ndarray:
    """Start vector: the parent fit's values plus a grid search for the added parameters."""
    if parent is not None:
        p = dict(parent.params)
    else:
        p = {}
    if "b2" not in p or ("shape" in spec.causes and "shape" not in (parent.spec.causes if parent else ())):
        if "shape" in spec.causes:
            exps = [(b4, b4 + dd) for b4 in (0.4, 0.6, 0.8, 1.0, 1.2) for dd in (0.2, 0.4, 0.7, 1.0, 1.5)]
        else:
            exps = [(1.0, 2.0)]
        b2, b3, b4, b5 = _basis_init(d, mask, exps, np.logspace(-5, 1, 13))
        p.update(b2=b2, b3=b3, b4=b4, b5=b5)
    x = [np.log(max(p["b2"], 1e-6)), np.log(max(p["b3"], 1e-7))]
    if "shape" in spec.causes:
        b4, b5 = p.get("b4", 1.0), p.get("b5", 2.0)
        x += [b4, np.log(max(b5 - b4, 0.03))]
    lo, hi = spec.bounds()
    cand: list[list[float]] = [[]]
    if "hysteresis" in spec.causes:
        if "beta1" in p:
            cand = [[p["beta1"], np.log(p["beta2"])]]
        else:
            cand = [[b1, np.log(b2)] for b1 in (0.05, 0.15, 0.3, 0.5) for b2 in (1.0, 3.0, 10.0, 30.0, 100.0)]
    if "sensor_lag" in spec.causes:
        taus = [p["tau_s"]] if "tau_s" in p else [0.02, 0.05, 0.1, 0.2, 0.4]
        cand = [[*c, np.log(t)] for c in cand for t in taus]
    best, best_cost = None, np.inf
    for c in cand:
        xc = np.clip(np.asarray(x + c, float), lo + 1e-9, hi - 1e-9)
        cost = float(np.sum(residuals(spec, xc, d, mask) ** 2))
        if cost < best_cost:
            best, best_cost = xc, cost
    return best


def fit_model(
    spec: ModelSpec,
    d: Data,
    mask: np.ndarray,
    x0: np.ndarray | None = None,
    parent: Fit | None = None,
    max_nfev: int = 200,
) -> Fit:
    """Least-squares fit of ``spec`` on the ``mask`` samples (Eq. 11/12/13 + measurement model)."""
    if x0 is None:
        x0 = initial_x(spec, d, mask, parent)
    lo, hi = spec.bounds()
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    # the smoothed residuals are correlated over ~W samples: every (W // 2)-th one carries the
    # information at a fraction of the cost (b0 and the scores still use every sample)
    sub = mask.copy()
    stride = max(1, d.window // 2)
    if stride > 1:
        keep = np.zeros_like(mask)
        keep[np.nonzero(mask)[0][::stride]] = True
        sub = keep
    try:
        res = least_squares(
            lambda x: residuals(spec, x, d, sub),
            x0,
            bounds=(lo, hi),
            method="trf",
            x_scale=1.0,
            max_nfev=max_nfev,
        )
        x, ok = res.x, bool(res.success)
    except ValueError:  # a law constraint hit at a trial point (should not happen with bounds)
        x, ok = x0, False
    A, B = components(spec, x, d)
    p = unpack(spec, x)
    if "rock_variability" in spec.causes:
        b0c = _b0_per_cycle(A, B, d.T, mask, d.cycle, d.n_cycles)
        present = np.bincount(d.cycle[mask], minlength=d.n_cycles) > 0
        b0 = float(np.mean(b0c[present]))
        r = (d.T - A - b0c[d.cycle] * B)[mask]
    else:
        b0c = None
        b0 = _b0_global(A, B, d.T, mask)
        r = (d.T - A - b0 * B)[mask]
    return Fit(spec, x, p, b0, b0c, float(np.sqrt(np.mean(r * r))), int(mask.sum()), ok)


def heldout_errors(f: Fit, d: Data, test_cycles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per held-out cycle (sum of squared errors [N^2 m^2], sample count) with the training fit ``f``.

    For ``rock_variability`` the held-out cycle's own b0 is estimated on interleaved blocks of that
    cycle and scored on the other blocks (both ways), so no sample is scored by a b0 it informed.
    """
    A, B = components(f.spec, f.x, d)
    k = d.n_cycles
    sse = np.zeros(k)
    cnt = np.zeros(k)
    test = d.fit & np.isin(d.cycle, test_cycles)
    if "rock_variability" in f.spec.causes:
        for h in (False, True):
            est = test & (d.half == h)
            sc = test & (d.half != h)
            b0c = _b0_per_cycle(A, B, d.T, est, d.cycle, k)
            b0c = np.where(b0c > 0, b0c, f.b0)
            r = (d.T - A - b0c[d.cycle] * B)[sc]
            sse += np.bincount(d.cycle[sc], r * r, minlength=k)
            cnt += np.bincount(d.cycle[sc], minlength=k)
    else:
        r = (d.T - A - f.b0 * B)[test]
        sse += np.bincount(d.cycle[test], r * r, minlength=k)
        cnt += np.bincount(d.cycle[test], minlength=k)
    return sse, cnt


def predict(f: Fit, d: Data) -> np.ndarray:
    """Predicted measured torque [N m] on every sample of the working set (shape (n,))."""
    A, B = components(f.spec, f.x, d)
    if f.b0_cycles is not None:
        return A + f.b0_cycles[d.cycle] * B
    return A + f.b0 * B
