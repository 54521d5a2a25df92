"""Candidate causes, held-out scoring and the decision (which causes the record supports).

Criterion (stated, generator-independent): cycle-blocked K-fold cross-validation (K = 5
contiguous blocks of whole stick-slip cycles; every cycle is held out exactly once, scored with a
fit that never saw it). A cause is *supported* when adding it to the current model lowers the
held-out squared error cycle by cycle consistently: one-sided Wilcoxon signed-rank test on the
per-cycle differences of held-out MSE, p < alpha / m (Bonferroni over the m candidates tried in
that round, alpha = 0.01), and the pooled held-out RMSE falls by at least ``min_gain_pct``
(a practical-relevance margin, default 0.5 %). Forward selection adds the supported cause with the
largest held-out gain, then retries the rest; a backward pass drops any cause whose removal from
the final model is no longer significant (same test), which is how look-alikes (a sensor lag vs
hysteresis: both draw an acceleration-ordered loop) are told apart: the wrong one stops paying
once the right one is in. The measurement chain is in every model (cycles.py, fitting.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import wilcoxon

from .cycles import Segmentation
from .fitting import CAUSES, Data, Fit, ModelSpec, fit_model, heldout_errors

__all__ = ["ALPHA", "Evaluation", "Selection", "evaluate_models", "select_causes"]

ALPHA = 0.01
N_FOLDS = 5


@dataclass
class Evaluation:
    """A model fitted on all cycles plus its cycle-blocked held-out errors (per cycle, shape (k,))."""

    spec: ModelSpec
    fit: Fit
    sse: np.ndarray
    cnt: np.ndarray

    @property
    def cycle_mse(self) -> np.ndarray:
        return self.sse / np.maximum(self.cnt, 1)

    @property
    def heldout_rmse_nm(self) -> float:
        return float(np.sqrt(self.sse.sum() / max(self.cnt.sum(), 1)))


def folds(k: int, n_folds: int = N_FOLDS) -> list[np.ndarray]:
    """Contiguous blocks of cycle indices."""
    return [b for b in np.array_split(np.arange(k), min(n_folds, k)) if b.size]


class Evaluator:
    """Fits and held-out scores, cached per model."""

    def __init__(self, d: Data) -> None:
        self.d = d
        self.folds = folds(d.n_cycles)
        self.cache: dict[frozenset[str], Evaluation] = {}

    def parent_of(self, spec: ModelSpec) -> Evaluation | None:
        best = None
        for c, ev in self.cache.items():
            if c < spec.causes and (best is None or len(c) > len(best.spec.causes)):
                best = ev
        return best

    def __call__(self, spec: ModelSpec) -> Evaluation:
        if spec.causes in self.cache:
            return self.cache[spec.causes]
        d = self.d
        parent = self.parent_of(spec)
        full = fit_model(spec, d, d.fit, parent=parent.fit if parent else None)
        sse = np.zeros(d.n_cycles)
        cnt = np.zeros(d.n_cycles)
        for test in self.folds:
            train = d.fit & ~np.isin(d.cycle, test)
            f = fit_model(spec, d, train, x0=full.x, max_nfev=40)
            s, c = heldout_errors(f, d, test)
            sse += s
            cnt += c
        ev = Evaluation(spec, full, sse, cnt)
        self.cache[spec.causes] = ev
        return ev


@dataclass
class Comparison:
    """Held-out comparison of model ``after`` against ``before`` (adds or removes one cause)."""

    cause: str
    before: Evaluation
    after: Evaluation
    p_value: float
    gain_pct: float
    improved_cycles: int
    n_cycles: int

    def statistic(self, alpha_eff: float) -> dict:
        d = self.before.cycle_mse - self.after.cycle_mse
        rel = d / np.maximum(self.before.cycle_mse, 1e-300)
        return {
            "test": "one-sided Wilcoxon signed-rank, per-cycle held-out MSE before - after",
            "p_value": self.p_value,
            "alpha": alpha_eff,
            "n_cycles": self.n_cycles,
            "cycles_improved": self.improved_cycles,
            "median_cycle_gain_pct": float(100.0 * np.median(rel)),
            "heldout_rmse_gain_pct": self.gain_pct,
        }


def compare(cause: str, before: Evaluation, after: Evaluation) -> Comparison:
    valid = (before.cnt > 0) & (after.cnt > 0)
    dd = (before.cycle_mse - after.cycle_mse)[valid]
    if dd.size < 2 or np.all(dd == 0):
        p = 1.0
    else:
        p = float(wilcoxon(dd, alternative="greater", zero_method="zsplit").pvalue)
    gain = (
        100.0 * (1.0 - after.heldout_rmse_nm / before.heldout_rmse_nm) if before.heldout_rmse_nm > 0 else 0.0
    )
    return Comparison(cause, before, after, p, float(gain), int((dd > 0).sum()), int(dd.size))


@dataclass
class Selection:
    """Outcome of the decision."""

    baseline: Evaluation
    final: Evaluation
    chain: list[Comparison]  # forward chain of the supported causes, largest gain first
    drop_one: dict[str, Comparison]  # final vs final minus the cause
    rejected: list[dict]
    rounds: list[list[dict]] = field(default_factory=list)
    alpha: float = ALPHA
    min_gain_pct: float = 0.5
    evaluator: Evaluator | None = None


def _supported(c: Comparison, alpha_eff: float, min_gain_pct: float) -> bool:
    return c.p_value < alpha_eff and c.gain_pct >= min_gain_pct


def _failed(cm: Comparison, a_eff: float, min_gain_pct: float) -> str:
    parts = []
    if not cm.p_value < a_eff:
        parts.append(f"not significant (needs p < {a_eff:.3g})")
    if not cm.gain_pct >= min_gain_pct:
        parts.append(f"gain below the {min_gain_pct:g} % relevance margin")
    return " and ".join(parts) or "not selected"


def select_causes(
    d: Data,
    seg: Segmentation | None = None,
    candidates: tuple[str, ...] = CAUSES,
    alpha: float = ALPHA,
    min_gain_pct: float = 0.5,
) -> Selection:
    """Forward selection + backward check of the causes on held-out cycles (module docstring)."""
    ev = Evaluator(d)
    base = ev(ModelSpec())
    current = base
    remaining = list(candidates)
    rounds: list[list[dict]] = []
    first_try: dict[str, Comparison] = {}
    tried_alpha: dict[str, float] = {}
    while remaining:
        comps = [compare(c, current, ev(current.spec.with_(c))) for c in remaining]
        a_eff = alpha / len(comps)
        rounds.append(
            [
                {
                    "model": current.spec.label,
                    "cause": c.cause,
                    "p_value": c.p_value,
                    "gain_pct": c.gain_pct,
                    "supported": _supported(c, a_eff, min_gain_pct),
                }
                for c in comps
            ]
        )
        for c in comps:
            first_try[c.cause] = c  # the last round in which the cause was tried
            tried_alpha[c.cause] = a_eff
        ok = [c for c in comps if _supported(c, a_eff, min_gain_pct)]
        if not ok:
            break
        best = max(ok, key=lambda c: c.gain_pct)
        current = best.after
        remaining.remove(best.cause)
    # backward: drop causes that the others make redundant
    selected = set(current.spec.causes)
    dropped: dict[str, Comparison] = {}
    while selected:
        drops = {
            c: compare(c, ev(ModelSpec(frozenset(selected - {c}))), ev(ModelSpec(frozenset(selected))))
            for c in selected
        }
        a_eff = alpha / len(drops)
        weak = [c for c, cm in drops.items() if not _supported(cm, a_eff, min_gain_pct)]
        if not weak:
            break
        worst = min(weak, key=lambda c: drops[c].gain_pct)
        dropped[worst] = drops[worst]
        selected.discard(worst)
    final = ev(ModelSpec(frozenset(selected)))
    drop_one = {c: compare(c, ev(ModelSpec(frozenset(selected - {c}))), final) for c in selected}
    # forward chain over the final set, greedy by gain
    chain: list[Comparison] = []
    cur = base
    left = set(selected)
    while left:
        comps = [compare(c, cur, ev(cur.spec.with_(c))) for c in left]
        best = max(comps, key=lambda c: c.gain_pct)
        chain.append(best)
        cur = best.after
        left.discard(best.cause)
    rejected = []
    for c in candidates:
        if c in selected:
            continue
        if c in dropped:
            cm = dropped[c]
            others = ", ".join(sorted(selected)) or "the baseline"
            rejected.append(
                {
                    "cause": c,
                    "why": (
                        "it improved the held-out fit on its own, "
                        f"but with {others} in the model removing it "
                        f"changes the held-out RMSE by only {cm.gain_pct:.2f} "
                        f"% (Wilcoxon p = {cm.p_value:.3g}): "
                        f"the effect it captured is explained better by {others}"
                    ),
                }
            )
            continue
        cm = first_try.get(c)
        if cm is None:
            continue
        if c in ("hysteresis", "sensor_lag"):
            rival = "sensor_lag" if c == "hysteresis" else "hysteresis"
            extra = ""
            if rival in selected:
                extra = (
                    f"; the acceleration-ordered loop is explained by {rival}, whose model "
                    "predicts it better on held-out cycles"
                )
        else:
            extra = ""
        rejected.append(
            {
                "cause": c,
                "why": (
                    f"adding it to {cm.before.spec.label} changes the held-out RMSE by {cm.gain_pct:.2f} % "
                    f"({cm.improved_cycles}/{cm.n_cycles} cycles better, Wilcoxon p = {cm.p_value:.3g}); "
                    + _failed(cm, tried_alpha.get(c, alpha), min_gain_pct)
                    + extra
                ),
            }
        )
    return Selection(base, final, chain, drop_one, rejected, rounds, alpha, min_gain_pct, ev)


def evaluate_models(d: Data, specs: list[ModelSpec]) -> list[Evaluation]:
    """Held-out evaluation of arbitrary models (for reports and tests)."""
    ev = Evaluator(d)
    return [ev(s) for s in specs]
