"""``diagnose``: measured record -> baseline fit, supported causes, extended model, simulation level.

The JSON contract (issue 5) is built here; see docs/diagnosis.md for the method.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drillsim_ros.model import load_string_config
from drillsim_ros.model.config import ConfigError

from .causes import ALPHA, N_FOLDS, Selection, select_causes
from .cycles import MIN_CYCLES, Segmentation, segment
from .fitting import CAUSES, Data, Fit, ModelSpec, components, law_of, predict, prepare
from .io import DiagnosisInputError, Record

__all__ = ["DiagnoseOptions", "Diagnosis", "diagnose"]


@dataclass
class DiagnoseOptions:
    """Options of one diagnosis run (SI units)."""

    surface_speed_rad_s: float | None = None
    wob_n: float | None = None
    string_config: str | Path | None = None
    simulate: bool = True
    alpha: float = ALPHA
    min_gain_pct: float = 0.5
    max_cycles: int | None = 40
    max_rate_hz: float = 250.0
    min_cycles: int = MIN_CYCLES
    candidates: tuple[str, ...] = CAUSES


@dataclass
class Diagnosis:
    """Everything a report needs: the JSON dict plus the fitted objects."""

    result: dict
    record: Record
    seg: Segmentation
    data: Data
    selection: Selection
    sim_traces: object | None = None
    notes: list[str] = field(default_factory=list)


def _f(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def law_params(fit: Fit, b0: float | None = None) -> dict[str, float]:
    """Law parameters in the paper's units (speed RPM, acceleration rad/s^2; b0 [N m] at 245 kN)."""
    p = {"b0": float(fit.b0 if b0 is None else b0)}
    p.update({k: float(v) for k, v in fit.params.items() if k in ("b1", "b2", "b3")})
    if "shape" in fit.spec.causes:
        p.update(b4=fit.params["b4"], b5=fit.params["b5"])
    if "hysteresis" in fit.spec.causes:
        p.update(beta1=fit.params["beta1"], beta2=fit.params["beta2"])
    return p


def b0_variability(fit: Fit, d: Data) -> dict[str, float]:
    """Per-cycle b0 spread, corrected for estimation noise: cv^2 = (var(b0_c) - mean se_c^2) / mean^2."""
    A, B = components(fit.spec, fit.x, d)
    m = d.fit
    b0c = fit.b0_cycles
    r = d.T - A - b0c[d.cycle] * B
    s2 = float(np.mean(r[m] ** 2)) * max(d.window, 1)  # residuals correlated over ~W samples
    den = np.bincount(d.cycle[m], B[m] * B[m], minlength=d.n_cycles)
    ok = den > 0
    se2 = s2 / den[ok]
    v = float(np.var(b0c[ok], ddof=1)) if ok.sum() > 1 else 0.0
    mean = float(np.mean(b0c[ok]))
    cv = math.sqrt(max(v - float(np.mean(se2)), 0.0)) / mean if mean > 0 else math.nan
    return {
        "b0_cv": cv,
        "b0_mean": mean,
        "b0_min": float(b0c[ok].min()),
        "b0_max": float(b0c[ok].max()),
        "b0_cv_raw": math.sqrt(v) / mean if mean > 0 else math.nan,
    }


def loop_width_nm(d: Data, resid: np.ndarray) -> float:
    """Mean (accelerating - decelerating) residual at equal speed (10 speed bins) [N m]."""
    m = d.fit
    q = np.quantile(d.w[m], np.linspace(0, 1, 11))
    diffs, wts = [], []
    for lo, hi in itertools.pairwise(q):
        b = m & (d.w >= lo) & (d.w <= hi)
        up, dn = b & (d.a > 0), b & (d.a < 0)
        if up.sum() >= 5 and dn.sum() >= 5:
            diffs.append(resid[up].mean() - resid[dn].mean())
            wts.append(b.sum())
    return float(np.average(diffs, weights=wts)) if diffs else 0.0


def _cause_params(cause: str, fit: Fit, d: Data) -> dict[str, float]:
    if cause == "shape":
        return {"b4": fit.params["b4"], "b5": fit.params["b5"]}
    if cause == "hysteresis":
        return {"beta1": fit.params["beta1"], "beta2": fit.params["beta2"]}
    if cause == "sensor_lag":
        return {"tau_s": fit.params["tau_s"]}
    return b0_variability(fit, d)


def _evidence(cause: str, sel: Selection, d: Data, base_resid: np.ndarray, ev_cache: dict) -> str:
    fin = sel.final
    f = fin.fit
    if cause == "shape":
        return (
            f"Eq. 11's fixed exponents (1, 2) misfit the speed dependence of the slip-phase torque; "
            f"Eq. 12 exponents b4 = {f.params['b4']:.3g}, b5 = "
            f"{f.params['b5']:.3g} fit held-out cycles better"
        )
    if cause == "hysteresis":
        loop = loop_width_nm(d, base_resid)
        s = (
            f"at equal bit speed the torque is {abs(loop):.3g} N m {'higher' if loop > 0 else 'lower'} "
            f"while the bit accelerates than while it decelerates (baseline residuals), saturating in the "
            f"acceleration and scaling with the fraction term as Eq. 13 (beta1 = {f.params['beta1']:.3g})"
        )
        rival = ev_cache.get("sensor_lag")
        if rival is not None:
            s += (
                f"; a torque-sensor lag predicting the loop from the speed history scores worse on held-out "
                f"cycles ({rival:.4g} vs {fin.heldout_rmse_nm:.4g} N m)"
            )
        return s
    if cause == "sensor_lag":
        s = (
            "the torque channel lags the speed channel by a "
            f"first-order lag tau = {f.params['tau_s']:.3g} s: "
            "filtering the law's torque through it reproduces the loop from the measured speed history "
            "(its width follows d(torque)/dt)"
        )
        rival = ev_cache.get("hysteresis")
        if rival is not None:
            s += (
                f"; an acceleration-dependent law (Eq. 13) scores worse on held-out cycles "
                f"({rival:.4g} vs {fin.heldout_rmse_nm:.4g} N m)"
            )
        return s
    v = b0_variability(f, d)
    return (
        f"b0 differs from cycle to cycle (coefficient of variation {v['b0_cv']:.3g} after removing "
        f"estimation noise; range {v['b0_min']:.4g}-{v['b0_max']:.4g} N m): a held-out cycle's own b0, "
        "estimated on half of its samples, predicts the other half better than one b0 for the record"
    )


def decimate(rec: Record, k: int) -> Record:
    """Block averages of k samples (time = block centre); shapes (n // k,)."""
    if k <= 1:
        return rec
    n = rec.n // k * k

    def b(x: np.ndarray | None) -> np.ndarray | None:
        return None if x is None else x[:n].reshape(-1, k).mean(axis=1)

    return Record(
        b(rec.time_s),
        b(rec.bit_speed_rad_s),
        b(rec.bit_torque_nm),
        b(rec.surface_speed_rad_s),
        b(rec.wob_n),
        source=rec.source,
        notes=list(rec.notes),
    )


def _constant_or_column(rec: Record, col: str, value: float | None) -> tuple[np.ndarray | None, str]:
    x = getattr(rec, col)
    if x is not None:
        return x, "measured"
    if value is not None:
        return np.full(rec.n, float(value)), "given"
    return None, "unknown"


def diagnose(rec: Record, opts: DiagnoseOptions | None = None) -> Diagnosis:
    """Run the whole diagnosis of ``rec``; raises DiagnosisInputError on unusable input."""
    opts = opts or DiagnoseOptions()
    notes: list[str] = list(rec.notes)
    rate_in, n_in, dur_in = rec.rate_hz, rec.n, rec.duration_s
    if rate_in > opts.max_rate_hz:
        rec = decimate(rec, int(rate_in // (opts.max_rate_hz * 0.8)))
        notes.append(
            f"record block-averaged from {rate_in:.4g} Hz to {rec.rate_hz:.4g} Hz before the analysis "
            "(stick-slip content is below 20 Hz; the smoothing estimate sees the averaging)"
        )
    omega_in, omega_src = _constant_or_column(rec, "surface_speed_rad_s", opts.surface_speed_rad_s)
    wob_in, wob_src = _constant_or_column(rec, "wob_n", opts.wob_n)
    seg = segment(rec, float(np.mean(omega_in)) if omega_in is not None else None, opts.min_cycles)
    d, used = prepare(rec, seg, opts.max_cycles, opts.wob_n)
    if used.size < seg.n_cycles:
        notes.append(
            f"model selection used {used.size} of {seg.n_cycles} cycles, evenly spread "
            "(cycles are exchangeable; the held-out test already has ample power)"
        )
    if wob_src == "unknown":
        notes.append(
            "WOB unknown: the law is fitted at the reference 245 kN (b0 is the record's torque scale)"
        )
    sel = select_causes(d, seg, opts.candidates, opts.alpha, opts.min_gain_pct)
    base = sel.baseline
    base_resid = d.T - predict(base.fit, d)
    # rival scores for the look-alikes (hysteresis vs sensor lag), from the evaluator's cache
    rivals = {}
    for r, c in (("sensor_lag", "hysteresis"), ("hysteresis", "sensor_lag")):
        if c in sel.final.spec.causes and r not in sel.final.spec.causes:
            rivals[r] = sel.evaluator(ModelSpec((sel.final.spec.causes - {c}) | {r})).heldout_rmse_nm
    findings = []
    for cm in sel.chain:
        drop = sel.drop_one.get(cm.cause)
        stat = cm.statistic(sel.alpha / max(1, len(opts.candidates)))
        if drop is not None:
            stat["drop_one_p_value"] = drop.p_value
            stat["drop_one_gain_pct"] = drop.gain_pct
        findings.append(
            {
                "cause": cm.cause,
                "evidence": _evidence(cm.cause, sel, d, base_resid, rivals),
                "statistic": stat,
                "params": {k: _f(v) for k, v in _cause_params(cm.cause, sel.final.fit, d).items()},
                "heldout_rmse_before_nm": cm.before.heldout_rmse_nm,
                "heldout_rmse_after_nm": cm.after.heldout_rmse_nm,
                "gain_pct": cm.gain_pct,
            }
        )
    ffit = sel.final.fit
    fparams = law_params(ffit)
    if "sensor_lag" in ffit.spec.causes:
        fparams["tau_s"] = ffit.params["tau_s"]
    if "rock_variability" in ffit.spec.causes:
        fparams["b0_cv"] = _f(b0_variability(ffit, d)["b0_cv"])
    final_law = ffit.spec.law_name
    if "sensor_lag" in ffit.spec.causes:
        final_law += " + first-order torque-sensor lag"
    if "rock_variability" in ffit.spec.causes:
        final_law += " + per-cycle b0"
    result: dict = {
        "input": {
            "samples": n_in,
            "duration_s": dur_in,
            "rate_hz": rate_in,
            "analysis_rate_hz": rec.rate_hz,
            "cycles": seg.n_cycles,
            "cycles_used": int(used.size),
            "source": rec.source,
            "fit_samples": int(d.fit.sum()),
            "smoothing_window_samples": seg.window,
            "transition_guard_samples": seg.guard,
            "accel_noise_rad_s2": seg.accel_noise_rad_s2,
            "omega_ref_rad_s": seg.omega_ref_rad_s,
            "surface_speed": omega_src,
            "wob": wob_src,
        },
        "baseline": {
            "law": "eq11",
            "params": law_params(base.fit),
            "rmse_nm": base.fit.rmse_nm,
            "heldout_rmse_nm": base.heldout_rmse_nm,
        },
        "causes": [f["cause"] for f in findings],
        "findings": findings,
        "rejected": sel.rejected,
        "final": {
            "law": final_law,
            "params": fparams,
            "heldout_rmse_nm": sel.final.heldout_rmse_nm,
            "rmse_nm": ffit.rmse_nm,
        },
        "criterion": (
            f"cycle-blocked {N_FOLDS}-fold cross-validation; a cause is "
            f"supported when adding it lowers per-cycle held-out MSE (one-sided Wilcoxon signed-rank, "
            f"p < {sel.alpha:g}/m, m = candidates tried in the round) and pooled held-out RMSE "
            f"by >= {sel.min_gain_pct:g} %; forward selection, then a backward drop-one check"
        ),
        "selection_rounds": sel.rounds,
        "notes": notes,
        "simulation": None,
    }
    if not result["causes"]:
        result["summary"] = "the baseline (Eq. 11) explains this record: no candidate cause is supported"
    traces = None
    if not opts.simulate:
        result["simulation_skipped"] = "simulation disabled (--no-simulation)"
    elif omega_in is None or wob_in is None:
        missing = [
            n
            for n, x in (
                ("surface speed (--surface-speed-rad-s or column surface_speed_rad_s)", omega_in),
                ("WOB (--wob-n or column wob_n)", wob_in),
            )
            if x is None
        ]
        result["simulation_skipped"] = "needs " + " and ".join(missing)
    else:
        from .simulate import SimulationSkipped, applicability, bit_speed_stats, simulate_laws

        try:
            cfg = load_string_config(opts.string_config)
            app = applicability(rec, seg, cfg)
            ext_law = law_of(ffit.spec, ffit.params, ffit.b0)
            laws = {"baseline": law_of(base.fit.spec, base.fit.params, base.fit.b0), "extended": ext_law}
            stats, traces = simulate_laws(rec, cfg, laws, omega_in, wob_in, seg.omega_ref_rad_s)
            meas = bit_speed_stats(rec.time_s - rec.time_s[0], rec.bit_speed_rad_s, seg.omega_ref_rad_s)
            traces.bit_speed_rad_s["measured"] = rec.bit_speed_rad_s
            result["simulation"] = {
                "measured": meas,
                **stats,
                "string_check": app,
                "note": (
                    "extended = lag-free law (sensor lag is measurement, not physics)"
                    if "sensor_lag" in ffit.spec.causes
                    else ""
                ),
            }
        except SimulationSkipped as exc:
            result["simulation_skipped"] = str(exc)
        except ConfigError as exc:
            raise DiagnosisInputError(f"string config: {exc}") from None
    return Diagnosis(result, rec, seg, d, sel, traces, notes)
