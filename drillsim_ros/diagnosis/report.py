"""``--report DIR``: report.md plus PNG figures of a diagnosis.

Figures: torque vs speed with the data split by acceleration sign and the baseline/extended
predictions over it; residuals vs speed, vs acceleration and vs cycle (baseline and final);
simulated vs measured bit speed (when the simulation level ran).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .fitting import predict
from .pipeline import Diagnosis

__all__ = ["write_report"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _thin(n: int, cap: int = 20000) -> np.ndarray:
    return np.arange(0, n, max(1, n // cap))


def write_report(dg: Diagnosis, out: Path) -> list[Path]:
    """Write report.md and the PNGs into ``out``; returns the written paths."""
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    d, sel, res = dg.data, dg.selection, dg.result
    base_p = predict(sel.baseline.fit, d)
    fin_p = predict(sel.final.fit, d)
    m = d.fit
    files: list[Path] = []

    # 1. torque vs speed, split by acceleration sign, with both models' predictions
    fig, ax = plt.subplots(figsize=(8, 5.5))
    idx = np.nonzero(m)[0]
    idx = idx[_thin(idx.size)]
    up, dn = idx[d.a[idx] > 0], idx[d.a[idx] < 0]
    ax.plot(d.w[up], d.T[up], ".", ms=2, color="tab:blue", alpha=0.35, label="measured, accelerating")
    ax.plot(d.w[dn], d.T[dn], ".", ms=2, color="tab:green", alpha=0.35, label="measured, decelerating")
    ax.plot(d.w[idx], base_p[idx], ".", ms=1.5, color="tab:red", alpha=0.6, label="baseline Eq. 11 (fitted)")
    if sel.final.spec.causes:
        ax.plot(
            d.w[idx], fin_p[idx], ".", ms=1.5, color="k", alpha=0.6, label=f"extended: {res['final']['law']}"
        )
    ax.set_xlabel("bit speed [rad/s]")
    ax.set_ylabel("bit torque [N m]")
    ax.set_title("Torque vs bit speed on the fitted slip samples (transitions excluded)")
    ax.legend(markerscale=6, fontsize=8)
    ax.grid(alpha=0.3)
    p = out / "torque_vs_speed.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p)

    # 2. residuals vs speed, acceleration, cycle
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.2), sharey=True)
    rb, rf = d.T - base_p, d.T - fin_p
    for lab, r, col in (("baseline", rb, "tab:red"), ("final", rf, "k")):
        axs[0].plot(d.w[idx], r[idx], ".", ms=1.5, alpha=0.4, color=col, label=lab)
        axs[1].plot(d.a[idx], r[idx], ".", ms=1.5, alpha=0.4, color=col, label=lab)
        c_rms = np.sqrt(
            np.bincount(d.cycle[m], r[m] ** 2, minlength=d.n_cycles)
            / np.maximum(np.bincount(d.cycle[m], minlength=d.n_cycles), 1)
        )
        axs[2].plot(np.arange(d.n_cycles), c_rms, "o-", ms=3, color=col, label=f"{lab} (cycle RMS)")
        cm = np.bincount(d.cycle[m], r[m], minlength=d.n_cycles) / np.maximum(
            np.bincount(d.cycle[m], minlength=d.n_cycles), 1
        )
        axs[2].plot(np.arange(d.n_cycles), cm, "x--", ms=3, color=col, alpha=0.6, label=f"{lab} (cycle mean)")
    axs[0].set_xlabel("bit speed [rad/s]")
    axs[1].set_xlabel("bit acceleration [rad/s^2]")
    axs[2].set_xlabel("cycle")
    axs[0].set_ylabel("residual torque [N m]")
    for a in axs:
        a.grid(alpha=0.3)
        a.axhline(0, color="0.5", lw=0.8)
    axs[2].legend(fontsize=7)
    axs[0].legend(markerscale=6, fontsize=8)
    fig.suptitle("Residuals (measured - predicted) of the baseline and the final model")
    fig.tight_layout()
    p = out / "residuals.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p)

    # 3. simulated vs measured bit speed
    if dg.sim_traces is not None and res.get("simulation"):
        tr = dg.sim_traces
        fig, ax = plt.subplots(figsize=(10, 4))
        span = min(tr.time_s[-1], 60.0)
        k = tr.time_s <= span
        for name, col in (("measured", "0.3"), ("baseline", "tab:red"), ("extended", "k")):
            if name in tr.bit_speed_rad_s:
                ax.plot(tr.time_s[k], tr.bit_speed_rad_s[name][k], color=col, lw=1.0, label=name)
        ax.set_xlabel("time [s] (simulation started from rest 30 s earlier)")
        ax.set_ylabel("bit speed [rad/s]")
        ax.set_title("Simulated (measured surface speed and WOB) vs measured bit speed")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / "bit_speed_sim_vs_measured.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)

    # report.md
    L = [
        "# Diagnosis report",
        "",
        f"Input: `{res['input']['source']}` — {res['input']['samples']} samples, "
        f"{res['input']['duration_s']:.1f} s at {res['input']['rate_hz']:.4g} Hz, {res['input']['cycles']} "
        f"stick-slip cycles ({res['input']['cycles_used']} used), "
        f"{res['input']['fit_samples']} slip samples fitted.",
        f"Measurement chain: estimated centred smoothing window {res['input']['smoothing_window_samples']} "
        f"samples; {res['input']['transition_guard_samples']} samples excluded each side of every stick/slip "
        "transition; the model prediction is smoothed like the data.",
        "",
        "## Criterion",
        "",
        res["criterion"] + ".",
        "",
        "## Baseline (Eq. 11)",
        "",
        f"Held-out RMSE {res['baseline']['heldout_rmse_nm']:.4g} "
        f"N m (in-sample {res['baseline']['rmse_nm']:.4g}). "
        "Parameters (speed in RPM inside the law, b0 in N m at 245 kN): "
        + ", ".join(f"{k} = {v:.4g}" for k, v in res["baseline"]["params"].items()),
        "",
        "## Causes",
        "",
    ]
    if res["findings"]:
        L += findings_table(res["findings"])
        L.append("")
        for f in res["findings"]:
            L.append(f"- **{f['cause']}**: {f['evidence']}.")
    else:
        L.append("No candidate cause is supported: **the baseline explains this record**.")
    L += ["", "Rejected:", ""] + [f"- **{r['cause']}**: {r['why']}" for r in res["rejected"]]
    L += [
        "",
        "## Final model",
        "",
        f"`{res['final']['law']}`, held-out RMSE {res['final']['heldout_rmse_nm']:.4g} N m: "
        + ", ".join(f"{k} = {v:.4g}" for k, v in res["final"]["params"].items() if v is not None),
        "",
        "## Simulation level",
        "",
    ]
    sim = res.get("simulation")
    if sim:
        L += [
            "| | stick-slip [Hz] | SS | bit speed mean / std / max [rad/s] | stick fraction |",
            "|---|---|---|---|---|",
        ]
        for k in ("measured", "baseline", "extended"):
            s = sim[k]
            f = s.get("stick_slip_hz")
            L.append(
                f"| {k} | {(f'{f:.4f}') if f else 'none'} | {s.get('ss', float('nan')):.3f} | "
                f"{s.get('bit_speed_mean_rad_s', float('nan')):.3g} "
                f"/ {s.get('bit_speed_std_rad_s', float('nan')):.3g}"
                f" / {s.get('bit_speed_max_rad_s', float('nan')):.3g} "
                f"| {s.get('stick_fraction', float('nan')):.3f} |"
            )
        if sim.get("note"):
            L += ["", sim["note"] + "."]
    else:
        L.append(f"Skipped: {res.get('simulation_skipped')}.")
    L += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in files]
    if res.get("notes"):
        L += ["", "## Notes", ""] + [f"- {n}" for n in res["notes"]]
    L += [
        "",
        "<details><summary>JSON</summary>",
        "",
        "```json",
        json.dumps(
            {k: v for k, v in res.items() if k != "selection_rounds"}, indent=1, default=lambda o: None
        ),
        "```",
        "</details>",
        "",
    ]
    p = out / "report.md"
    p.write_text("\n".join(L))
    files.append(p)
    return files


def findings_table(findings: list[dict]) -> list[str]:
    """Markdown table rows of the supported causes (the JSON ``findings`` list)."""
    rows = ["| cause | parameters | held-out RMSE before → after [N m] | gain | Wilcoxon p |",
            "|---|---|---|---|---|"]
    for f in findings:
        ps = ", ".join(f"{k} = {v:.3g}" for k, v in f["params"].items() if v is not None)
        rows.append(f"| {f['cause']} | {ps} | {f['heldout_rmse_before_nm']:.4g} → "
                    f"{f['heldout_rmse_after_nm']:.4g} | {f['gain_pct']:.1f} % | "
                    f"{f['statistic']['p_value']:.2g} |")
    return rows
