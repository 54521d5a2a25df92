"""Monte Carlo stability maps: P(stick-slip) per grid point under random rock (stochastic bit/rock).

Random rock. The rock strength scales b0 of the law (Eq. 11/12) by a factor f(t) > 0 that is a
stationary **log-normal** process with mean 1, coefficient of variation ``b0_cv`` and correlation
time ``b0_corr_s``: x = ln f is an Ornstein-Uhlenbeck process with mean mu = -s^2/2 and
stationary standard deviation s = sqrt(ln(1 + cv^2)) (so E f = 1, CV f = cv exactly), started in
its stationary law, discretised **exactly** on the hold grid t_k = k * hold:

    x_0 = mu + s z_0,   x_k = mu + a (x_{k-1} - mu) + s sqrt(1 - a^2) z_k,   a = exp(-hold / T)

with z_k iid N(0, 1). ``b0_corr_s = inf`` gives a constant random rock per run. The factor is
held constant over each hold (``Simulator.set_rock_factor``; the law sees WOB * f).

Hold length: hold = min(0.1 s, T / 20), a whole number of steps. The sequence x_k has exactly
the OU law at the hold times; holding it only drops the variation inside one hold, whose
standard deviation is s sqrt(1 - a^2) <= s sqrt(2 hold / T) <= 0.32 s, and 0.1 s is far shorter
than the stick-slip period (~8 s) and than the response time of the modes that matter (the first
modes, 0.13-1.4 Hz), so the string sees the process's low-frequency content unchanged.
``b0_corr_s`` must be >= 0.2 s (hold >= 0.01 s = 20 steps: the kernel call stays long against
Python's per-call cost).

Optional random beta1 (Eq. 13, hysteretic model): per **sample** j, beta1_j = beta1 * g_j with g
log-normal of mean 1 and CV ``beta1_cv``, clipped to [0, BETA1_MAX]. Law parameters are shared by
the P points of one Simulator, so the work is grouped by sample: one Simulator per (sample,
point chunk) with that sample's law and the grid points as its P points.

Reproducibility: the rock of (grid point i, sample j) comes from
``numpy.random.default_rng(SeedSequence([seed, i, j]))`` (i = rpm-major flat index), beta1 of
sample j from ``SeedSequence([seed, BETA1_STREAM, j])``: the numbers do not depend on how the
grid is chunked, on the executor or on the number of workers.

Per point: p = fraction of the valid samples with SS >= 0.5 (not stable, Sec. 4; SS = 0.5 exactly
has probability zero), Wilson 95 % interval [p_lo, p_hi], mean and 10/90 % quantiles of SS.
Samples that fail numerically (NaN/absurd SS) are excluded and counted; a point with no valid
sample is NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..model import rpm_to_rad_s
from .engine import (
    SS_STABLE_LIMIT,
    ChunkResult,
    SweepSpec,
    _finish,
    _simulate,
    _simulator,
)

__all__ = ["BETA1_MAX", "MC_CHUNK", "MonteCarloSpec", "aggregate", "rock_factors", "run_mc_unit",
           "sample_beta1", "wilson_interval"]

MC_CHUNK = 1024        # points per Simulator in a Monte Carlo work unit (fixed: results never depend on it)
BETA1_MAX = 0.99
BETA1_STREAM = 2**32 - 1  # stream tag for beta1; grid indices stay below 10^6
HOLD_MAX_S = 0.1
MIN_CORR_S = 0.2
MAX_SAMPLES = 100_000
MAX_RUNS = 50_000_000  # points x samples (the per-run SS is kept: 8 B each)
Z95 = 1.959963984540054


@dataclass(frozen=True)
class MonteCarloSpec:
    """Random rock (and beta1) of a Monte Carlo map; see the module docstring for the process."""

    n_samples: int = 100
    b0_cv: float = 0.1
    b0_corr_s: float = 5.0
    beta1_cv: float = 0.0
    seed: int = 0

    def validate(self, spec: SweepSpec | None = None) -> MonteCarloSpec:
        """Raise ValueError with a clear message if anything is out of range; returns self."""
        if not isinstance(self.n_samples, (int, np.integer)) or not 1 <= self.n_samples <= MAX_SAMPLES:
            raise ValueError(f"monte-carlo samples must be an integer in [1, {MAX_SAMPLES}], "
                             f"got {self.n_samples!r}")
        if not (math.isfinite(self.b0_cv) and 0.0 <= self.b0_cv <= 2.0):
            raise ValueError(f"b0_cv must be in [0, 2], got {self.b0_cv:g}")
        if not (self.b0_corr_s >= MIN_CORR_S):  # inf allowed: constant rock per run; NaN refused
            raise ValueError(f"b0_corr_s must be >= {MIN_CORR_S:g} s (or inf), got {self.b0_corr_s:g}")
        if not (math.isfinite(self.beta1_cv) and 0.0 <= self.beta1_cv <= 2.0):
            raise ValueError(f"beta1_cv must be in [0, 2], got {self.beta1_cv:g}")
        if not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an integer in [0, 2^63), got {self.seed!r}")
        if spec is not None and self.beta1_cv > 0.0 and spec.model != "hysteretic":
            raise ValueError("beta1_cv needs the hysteretic model (the reversible law has no beta1)")
        return self

    def hold_steps(self, dt_s: float) -> int:
        """Steps per piecewise-constant rock hold: min(0.1 s, T / 20), at least 1 step."""
        return max(1, round(min(HOLD_MAX_S, self.b0_corr_s / 20.0) / dt_s))

    def describe(self, dt_s: float) -> dict:
        d = asdict(self)
        d["b0_corr_s"] = self.b0_corr_s if math.isfinite(self.b0_corr_s) else "inf"
        d["process"] = "log-normal b0 factor (mean 1), Ornstein-Uhlenbeck in log space, exact discretisation"
        d["hold_s"] = self.hold_steps(dt_s) * dt_s
        d["streams"] = "SeedSequence([seed, point_index, sample_index]); beta1: [seed, 2^32-1, sample_index]"
        return d


def rock_factors(mc: MonteCarloSpec, point_index: np.ndarray, sample: int, n_holds: int,
                 hold_s: float) -> np.ndarray:
    """Rock factor f of each point on the holds t_k = k * hold_s, shape (len(point_index), n_holds)."""
    idx = np.asarray(point_index, dtype=np.int64).ravel()
    z = np.empty((idx.size, n_holds))
    for r, i in enumerate(idx):
        rng = np.random.default_rng(np.random.SeedSequence([mc.seed, int(i), int(sample)]))
        z[r] = rng.standard_normal(n_holds)
    s = math.sqrt(math.log1p(mc.b0_cv**2))
    mu = -0.5 * s * s
    a = math.exp(-hold_s / mc.b0_corr_s) if math.isfinite(mc.b0_corr_s) else 1.0
    b = s * math.sqrt(max(0.0, 1.0 - a * a))
    x = np.empty_like(z)
    x[:, 0] = mu + s * z[:, 0]
    for k in range(1, n_holds):
        x[:, k] = mu + a * (x[:, k - 1] - mu) + b * z[:, k]
    return np.exp(x)


def sample_beta1(spec: SweepSpec, mc: MonteCarloSpec, sample: int) -> float:
    """beta1 of sample ``sample`` (the spec's beta1 when beta1_cv = 0)."""
    if mc.beta1_cv == 0.0 or spec.model != "hysteretic":
        return spec.beta1
    s = math.sqrt(math.log1p(mc.beta1_cv**2))
    z = np.random.default_rng(np.random.SeedSequence([mc.seed, BETA1_STREAM, int(sample)])).standard_normal()
    return float(min(max(spec.beta1 * math.exp(s * z - 0.5 * s * s), 0.0), BETA1_MAX))


def run_mc_unit(spec: SweepSpec, mc: MonteCarloSpec, rpm: np.ndarray, wob_kn: np.ndarray, first_index: int,
                sample: int, cancel: Callable[[], bool] | None = None) -> ChunkResult:
    """Sample ``sample`` of the points first_index.. (rpm[i] RPM, wob_kn[i] kN, shapes (n,)).

    One Simulator(n_points=n) with this sample's law; the rock factor follows each point's own
    stream. Same SS/status conventions as ``engine.run_chunk``.
    """
    rpm = np.ascontiguousarray(rpm, dtype=float).ravel()
    wob_n = np.ascontiguousarray(wob_kn, dtype=float).ravel() * 1e3
    n = rpm.size
    law = spec.law()
    if spec.model == "hysteretic":
        from ..model import make_law

        law = make_law("hysteretic", beta1=sample_beta1(spec, mc, sample), beta2=spec.beta2)
    sim = _simulator(spec, n, False, law=law)
    hold = mc.hold_steps(spec.dt_s)
    n_holds = -(-spec.total_steps // hold)
    f = rock_factors(mc, np.arange(first_index, first_index + n), sample, n_holds, hold * spec.dt_s)
    omega = np.asarray(rpm_to_rad_s(rpm), dtype=float)
    sim.set_rock_factor(f[:, 0])
    sim.reset(omega, wob_n)
    ss, ss1, ss2 = _simulate(sim, spec, omega, cancel, factors=lambda k: f[:, k], hold_steps=hold)
    return _finish(sim, ss, ss1, ss2, int(n) * spec.total_steps)


def wilson_interval(k: np.ndarray, n: np.ndarray, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion k/n (95 % for the default z); NaN where n = 0."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        den = 1.0 + z * z / n
        mid = (p + z * z / (2.0 * n)) / den
        half = z * np.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / den
    return np.clip(mid - half, 0.0, 1.0), np.clip(mid + half, 0.0, 1.0)


def aggregate(ss: np.ndarray) -> dict[str, np.ndarray]:
    """Per-point statistics of the per-run SS, shape (n_points, n_samples) with NaN = failed run.

    Returns arrays of shape (n_points,): p_stick_slip, p_lo, p_hi, ss_mean, ss_p10, ss_p90,
    n_valid. A point without a valid run is NaN in every statistic.
    """
    ss = np.asarray(ss, dtype=float)
    valid = np.isfinite(ss)
    n = valid.sum(axis=1)
    with np.errstate(invalid="ignore"):
        k = np.sum(valid & (ss >= SS_STABLE_LIMIT), axis=1)
    lo, hi = wilson_interval(k, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    mean = np.full(ss.shape[0], np.nan)
    p10, p90 = mean.copy(), mean.copy()
    full = n == ss.shape[1]  # rows without a failed run: vectorised
    if full.any():
        mean[full] = ss[full].mean(axis=1)
        p10[full], p90[full] = np.quantile(ss[full], [0.1, 0.9], axis=1)
    for i in np.nonzero((n > 0) & ~full)[0]:
        v = ss[i, valid[i]]
        mean[i] = v.mean()
        p10[i], p90[i] = np.quantile(v, [0.1, 0.9])
    return {"p_stick_slip": p, "p_lo": lo, "p_hi": hi, "ss_mean": mean, "ss_p10": p10, "ss_p90": p90,
            "n_valid": n}
