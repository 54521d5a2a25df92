"""Scorecard output: per-phase numbers of a run, ``report.md`` with a comparison table, PNG figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .data import RunData, segments
from .metrics import SS_WINDOW_S, SUPPRESS_SS, SUPPRESS_WINDOW_S, phase_metrics, sliding_severity

__all__ = ["score", "write_comparison_figure", "write_figure", "write_markdown"]


def score(run: RunData) -> list[dict[str, Any]]:
    """Per-phase scorecard entries of a recording (metrics.phase_metrics for each data.segments).

    A scenario phase that no later phase/reset/end event closes (the run stopped inside it: timeout,
    crash, Ctrl-C) gets ``complete: false`` and no SS or time to suppress: a number over a fraction
    of the phase would read as the controller's result. Phases of a plain recording are complete.
    """
    marks = [float(ts) for ev in run.events if ev.get("event") in ("phase", "reset", "end")
             and isinstance(ts := ev.get("sim_time_s"), (int, float)) and math.isfinite(ts)]
    scenario = any(ev.get("event") == "phase" for ev in run.events)
    out = []
    for seg in segments(run):
        ph = phase_metrics(seg, run.time_s, run.bit_speed_rad_s, run.top_speed_rad_s,
                           run.surface_torque_nm, run.speed_reference_rad_s, run.bit_torque_nm)
        ph["complete"] = not scenario or any(ts > seg.start_s + 1e-9 for ts in marks)
        if not ph["complete"]:
            ph.update(ss=None, time_to_suppress_s=None)
        out.append(ph)
    return out


def _shade(ax, run: RunData) -> None:
    for seg in segments(run):
        if seg.controller_on:
            ax.axvspan(seg.start_s, seg.end_s, color="tab:green", alpha=0.08, lw=0)
        ax.axvline(seg.start_s, color="0.5", lw=0.6, ls=":")


def write_figure(run: RunData, path: Path, title: str) -> Path:
    """Bit / top-drive speed with the reference, surface torque, sliding SS; phases marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True, constrained_layout=True)
    t = run.time_s
    axs[0].plot(t, run.bit_speed_rad_s, lw=0.7, label="bit")
    axs[0].plot(t, run.top_speed_rad_s, lw=0.9, label="top drive")
    if run.speed_reference_rad_s is not None:
        axs[0].plot(t, run.speed_reference_rad_s, "k--", lw=0.8, label="reference")
    axs[0].set_ylabel("speed [rad/s]")
    axs[0].legend(loc="upper right", fontsize=8, ncol=3)
    axs[1].plot(t, run.surface_torque_nm / 1e3, lw=0.7, color="tab:red")
    axs[1].set_ylabel("surface torque [kN m]")
    te, ss = sliding_severity(t, run.bit_speed_rad_s, run.top_speed_rad_s, SUPPRESS_WINDOW_S)
    axs[2].plot(te, ss, lw=0.9, color="tab:purple")
    axs[2].axhline(SUPPRESS_SS, color="k", lw=0.7, ls="--")
    axs[2].set_ylabel(f"SS ({SUPPRESS_WINDOW_S:g} s window)")
    axs[2].set_xlabel("sim time [s]")
    for ax in axs:
        _shade(ax, run)
        ax.grid(alpha=0.3)
    for seg in segments(run):
        axs[0].annotate(seg.name, (seg.start_s, 1.0), xycoords=("data", "axes fraction"), fontsize=8,
                        va="bottom", ha="left")
    axs[0].set_title(title + "\n", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_comparison_figure(runs: list[tuple[str, RunData]], path: Path) -> Path:
    """Bit speed of each run (stacked) and their sliding SS overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(runs)
    fig, axs = plt.subplots(n + 1, 1, figsize=(10, 2.0 * n + 2.5), sharex=True, constrained_layout=True)
    for k, (ax, (label, run)) in enumerate(zip(axs[:-1], runs)):
        ax.plot(run.time_s, run.bit_speed_rad_s, lw=0.6, label="bit")
        ax.plot(run.time_s, run.top_speed_rad_s, lw=0.7, label="top drive")
        if k == 0:
            ax.legend(loc="upper right", fontsize=7, ncol=2)
        ax.set_ylabel("[rad/s]")
        ax.set_title(label, fontsize=9, loc="left")
        _shade(ax, run)
    for label, run in runs:
        te, ss = sliding_severity(run.time_s, run.bit_speed_rad_s, run.top_speed_rad_s, SUPPRESS_WINDOW_S)
        axs[-1].plot(te, ss, lw=0.9, label=label)
    axs[-1].axhline(SUPPRESS_SS, color="k", lw=0.7, ls="--")
    axs[-1].set_ylabel(f"SS ({SUPPRESS_WINDOW_S:g} s)")
    axs[-1].set_xlabel("sim time [s]")
    axs[-1].legend(fontsize=7)
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, bool):
        return "on" if x else "off"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"
    return str(x)


PHASE_COLUMNS = (("phase", "name"), ("control", "controller_on"), ("duration [s]", "duration_s"),
                 ("SS", "ss"), ("suppressed after [s]", "time_to_suppress_s"),
                 ("stick fraction", "stick_fraction"), ("peak T_surf [kN m]", "peak_surface_torque_nm"),
                 ("RMS T_surf [kN m]", "rms_surface_torque_nm"),
                 ("std T_surf [kN m]", "surface_torque_std_nm"),
                 ("max abs(Ω_top − Ω_ref) [rad/s]", "top_speed_excursion_rad_s"),
                 ("effort RMS [rad/s]", "control_effort_rms_rad_s"),
                 ("mean bit speed [rad/s]", "mean_bit_speed_rad_s"))


def _cell(ph: dict, key: str) -> str:
    v = ph.get(key)
    if key.endswith("_nm") and isinstance(v, float):
        return _fmt(v / 1e3)
    return _fmt(v)


def write_markdown(path: Path, title: str, scenario: str | None, runs: list[dict], figures: dict[str, str],
                   intro: str = "") -> Path:
    """``report.md``: definitions, a comparison table (SS and time to suppress per phase and run) when
    there are several runs, then each run's phase table and figure."""
    lines = [f"# {title}", ""]
    if scenario:
        lines += [f"Scenario: `{scenario}`", ""]
    if intro:
        lines += [intro, ""]
    lines += [f"SS = (max − min bit speed) / (2 × mean top-drive speed) over the last {SS_WINDOW_S:g} s of "
              f"each phase (paper Sec. 4); 'suppressed after' = time from the phase start to the end of "
              f"the first {SUPPRESS_WINDOW_S:g} s window with SS < {SUPPRESS_SS:g} after which it stays "
              f"below; effort = RMS(Ω_top − Ω_ref). Definitions: docs/controllers.md.", ""]
    names = [ph["name"] for ph in runs[0]["phases"]] if runs and runs[0].get("phases") else []
    if len(runs) > 1 and names:
        lines += ["## Comparison", "",
                  "| controller | ok | " + " | ".join(f"SS {n}" for n in names) + " | "
                  + " | ".join(f"suppressed {n} [s]" for n in names) + " | peak T_surf [kN m] | wall [s] |",
                  "|" + "---|" * (2 * len(names) + 4)]
        for r in runs:
            by = {ph["name"]: ph for ph in r.get("phases", [])}
            peak = max((ph.get("peak_surface_torque_nm") or 0.0 for ph in r.get("phases", [])), default=None)
            lines.append(f"| `{r.get('controller') or r.get('mcap')}` | {'yes' if r.get('ok') else 'NO'} | "
                         + " | ".join(_fmt(by.get(n, {}).get("ss")) for n in names) + " | "
                         + " | ".join(_fmt(by.get(n, {}).get("time_to_suppress_s")) for n in names)
                         + f" | {_fmt(peak / 1e3 if peak else None)} | {_fmt(r.get('wall_s'))} |")
        lines.append("")
    for i, r in enumerate(runs):
        label = r.get("controller") or Path(str(r.get("mcap"))).name
        lines += [f"## Run {i + 1}: `{label}`", ""]
        facts = [f"ok: {'yes' if r.get('ok') else 'NO'}"]
        if r.get("error"):
            facts.append(f"error: {r['error']}")
        for k in ("lockstep_timeouts", "wall_s", "sim_time_s", "real_time_factor", "mcap"):
            if r.get(k) is not None:
                facts.append(f"{k}: {_fmt(r[k]) if not isinstance(r[k], str) else r[k]}")
        lines += ["; ".join(facts), ""]
        if r.get("phases"):
            lines += ["| " + " | ".join(h for h, _ in PHASE_COLUMNS) + " |",
                      "|" + "---|" * len(PHASE_COLUMNS)]
            for ph in r["phases"]:
                lines.append("| " + " | ".join(_cell(ph, k) for _, k in PHASE_COLUMNS) + " |")
            lines.append("")
        fig = figures.get(str(i))
        if fig:
            lines += [f"![run {i + 1}]({fig})", ""]
    if figures.get("comparison"):
        lines += ["## All runs", "", f"![comparison]({figures['comparison']})", ""]
    path.write_text("\n".join(lines))
    return path

