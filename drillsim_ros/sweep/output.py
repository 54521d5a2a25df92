"""Files of a finished map: ``stability_map.csv``, ``summary.json`` and (last) ``stability_map.png``.

The CSV and JSON are written first; the PNG (matplotlib, imported only here) is drawn after
them and can be skipped (``png=False``), so a small job's numbers are on disk before plotting.
"""

from __future__ import annotations

import json
import math
import os
import platform
from pathlib import Path

import numpy as np

from .engine import SS_STABLE_LIMIT, STATUS_TEXT
from .executors import MonteCarloMap, StabilityMap

__all__ = ["CSV_NAME", "JSON_NAME", "MC_COLUMNS", "PNG_NAME", "mc_summary", "summary", "write_all",
           "write_csv", "write_mc_csv", "write_mc_png", "write_png"]

MC_COLUMNS = ("rpm", "wob_kn", "p_stick_slip", "p_lo", "p_hi", "ss_mean", "ss_p10", "ss_p90")

CSV_NAME, PNG_NAME, JSON_NAME = "stability_map.csv", "stability_map.png", "summary.json"


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_csv(m: StabilityMap, path: Path) -> None:
    """Columns rpm,wob_kn,ss; one row per point, rpm-major; failed points have ss = nan."""
    lines = ["rpm,wob_kn,ss"]
    for i, r in enumerate(m.rpm):
        for j, w in enumerate(m.wob_kn):
            s = m.ss[i, j]
            lines.append(f"{r:.10g},{w:.10g},{'nan' if not math.isfinite(s) else f'{s:.6f}'}")
    _atomic_write_text(path, "\n".join(lines) + "\n")


def _axis_edges(v: np.ndarray) -> np.ndarray:
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate(([2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]))


def write_png(m: StabilityMap, path: Path, title: str | None = None) -> None:
    """SS map over (surface speed [RPM], WOB [kN]) with the SS = 0.5 contour; NaN points hatched grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 5.0), dpi=110)
    data = np.ma.masked_invalid(m.ss.T)  # (n_wob, n_rpm): x = rpm, y = wob
    ax.set_facecolor("0.6")
    mesh = ax.pcolormesh(_axis_edges(m.rpm), _axis_edges(m.wob_kn), data, cmap="jet", shading="flat",
                         vmin=0.0, vmax=max(1.0, float(np.nanmax(m.ss)) if np.isfinite(m.ss).any() else 1.0))
    fig.colorbar(mesh, ax=ax, label="stick-slip severity SS [-]")
    if m.rpm.size > 1 and m.wob_kn.size > 1 and np.isfinite(m.ss).any():
        filled = np.where(np.isfinite(m.ss), m.ss, np.nanmax(m.ss)).T
        cs = ax.contour(m.rpm, m.wob_kn, filled, levels=[SS_STABLE_LIMIT], colors="white", linewidths=2)
        ax.clabel(cs, fmt="SS = 0.5", fontsize=8)
    bad = m.failed
    if bad.any():
        ii, jj = np.nonzero(bad)
        ax.plot(m.rpm[ii], m.wob_kn[jj], "kx", ms=6, label=f"numerical failure ({bad.sum()})")
        ax.legend(loc="lower left", fontsize=8)
    ax.set_xlabel("surface speed Ω [RPM]")
    ax.set_ylabel("weight on bit W [kN]")
    spec = m.spec
    ax.set_title(title or (f"SS map, {spec.model}" + (f" β1={spec.beta1:g}" if spec.model == "hysteretic"
                                                       else "") + f", {spec.sim_time_s:g} s per point"))
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def summary(m: StabilityMap) -> dict:
    """The summary.json contract: grid, model, wall_s, point_steps_per_s, failures, settling."""
    R, W = np.meshgrid(m.rpm, m.wob_kn, indexing="ij")
    failed = m.failed
    unsettled = m.unsettled
    finite = m.ss[np.isfinite(m.ss)]
    spec = m.spec
    hyst = spec.model == "hysteretic"
    with np.errstate(invalid="ignore"):
        flips = (m.ss_first >= SS_STABLE_LIMIT) != (m.ss_second >= SS_STABLE_LIMIT)
    return {
        "grid": {"rpm": m.rpm.tolist(), "wob_kn": m.wob_kn.tolist(), "n_rpm": int(m.rpm.size),
                 "n_wob": int(m.wob_kn.size), "n_points": int(m.n_points), "layout": "rpm-major"},
        "model": {"name": spec.model, "law": spec.law().name, "beta1": spec.beta1 if hyst else None,
                  "beta2": spec.beta2 if hyst else None, "params": spec.law().params()},
        "sim_time_s": spec.sim_time_s,
        "settle_time_s": spec.settle_time_s,
        "dt_s": spec.dt_s,
        "scheme": spec.scheme,
        "string_config": spec.string_config,
        "wall_s": round(m.wall_s, 9),
        "point_steps": int(m.point_steps),
        "point_steps_per_s": m.point_steps_per_s,
        "ns_per_point_step_wall": 1e9 / m.point_steps_per_s if m.point_steps_per_s > 0 else None,
        "executor": m.executor, "workers": m.workers, "chunks": m.chunks,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "ss_stable_limit": SS_STABLE_LIMIT,
        "n_stable": int(np.sum(finite < SS_STABLE_LIMIT)),
        "n_unstable": int(np.sum(finite >= SS_STABLE_LIMIT)),
        "ss_max": float(finite.max()) if finite.size else None,
        "n_failed": int(failed.sum()),
        "failed": [{"rpm": float(R[i, j]), "wob_kn": float(W[i, j]), "status": int(m.status[i, j]),
                    "reason": STATUS_TEXT.get(int(m.status[i, j]), "unknown")}
                   for i, j in np.argwhere(failed)],
        "n_unsettled": int(unsettled.sum()),
        "n_unsettled_classification_changed": int(np.sum(unsettled & flips)),
        "unsettled": [{"rpm": float(R[i, j]), "wob_kn": float(W[i, j]),
                       "ss_first_half": float(m.ss_first[i, j]), "ss_second_half": float(m.ss_second[i, j])}
                      for i, j in np.argwhere(unsettled)],
    }


def _fmt(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.6f}"


def write_mc_csv(m: MonteCarloMap, path: Path) -> None:
    """Columns MC_COLUMNS, one row per point, rpm-major; a point without a valid run is nan."""
    st = m.stats()
    lines = [",".join(MC_COLUMNS)]
    for i, r in enumerate(m.rpm):
        for j, w in enumerate(m.wob_kn):
            vals = ",".join(_fmt(float(st[k][i, j])) for k in MC_COLUMNS[2:])
            lines.append(f"{r:.10g},{w:.10g},{vals}")
    _atomic_write_text(path, "\n".join(lines) + "\n")


def write_mc_png(m: MonteCarloMap, path: Path, title: str | None = None) -> None:
    """P(SS >= 0.5) over (surface speed [RPM], WOB [kN]) with the p = 0.5 contour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = m.stats()["p_stick_slip"]
    fig, ax = plt.subplots(figsize=(7.0, 5.0), dpi=110)
    ax.set_facecolor("0.6")
    mesh = ax.pcolormesh(_axis_edges(m.rpm), _axis_edges(m.wob_kn), np.ma.masked_invalid(p.T),
                         cmap="RdYlBu_r", shading="flat", vmin=0.0, vmax=1.0)
    fig.colorbar(mesh, ax=ax, label="P(stick-slip) = P(SS ≥ 0.5) [-]")
    if m.rpm.size > 1 and m.wob_kn.size > 1 and np.isfinite(p).any() and np.nanmin(p) < 0.5 < np.nanmax(p):
        cs = ax.contour(m.rpm, m.wob_kn, np.where(np.isfinite(p), p, 1.0).T, levels=[0.5], colors="black",
                        linewidths=2)
        ax.clabel(cs, fmt="p = 0.5", fontsize=8)
    ax.set_xlabel("surface speed Ω [RPM]")
    ax.set_ylabel("weight on bit W [kN]")
    spec, mc = m.spec, m.mc
    law = f" β1={spec.beta1:g}" if spec.model == "hysteretic" else ""
    ax.set_title(title or f"P(stick-slip), {spec.model}{law}, {mc.n_samples} runs/point, b0 CV {mc.b0_cv:g}")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def mc_summary(m: MonteCarloMap) -> dict:
    """summary.json of a Monte Carlo map: grid, model, random-rock spec, timing, failures, counts."""
    st = m.stats()
    R, W = np.meshgrid(m.rpm, m.wob_kn, indexing="ij")
    spec = m.spec
    hyst = spec.model == "hysteretic"
    p = st["p_stick_slip"]
    n_fail = m.failed.sum(axis=2)
    fin = np.isfinite(p)
    return {
        "kind": "monte_carlo",
        "grid": {"rpm": m.rpm.tolist(), "wob_kn": m.wob_kn.tolist(), "n_rpm": int(m.rpm.size),
                 "n_wob": int(m.wob_kn.size), "n_points": int(m.n_points), "layout": "rpm-major"},
        "model": {"name": spec.model, "law": spec.law().name, "beta1": spec.beta1 if hyst else None,
                  "beta2": spec.beta2 if hyst else None, "params": spec.law().params()},
        "monte_carlo": m.mc.describe(spec.dt_s),
        "beta1_samples": {"min": float(m.beta1.min()), "max": float(m.beta1.max()),
                          "mean": float(m.beta1.mean())} if hyst else None,
        "columns": list(MC_COLUMNS),
        "p_definition": "fraction of a point's valid runs with SS >= 0.5; p_lo/p_hi: Wilson 95 % interval",
        "sim_time_s": spec.sim_time_s, "settle_time_s": spec.settle_time_s, "dt_s": spec.dt_s,
        "scheme": spec.scheme, "string_config": spec.string_config,
        "wall_s": round(m.wall_s, 9), "runs": int(m.ss.size), "point_steps": int(m.point_steps),
        "point_steps_per_s": m.point_steps_per_s,
        "executor": m.executor, "workers": m.workers, "units": m.chunks,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "n_points_p_above_half": int(np.sum(p[fin] >= 0.5)),
        "n_points_certain_stable": int(np.sum(p[fin] == 0.0)),
        "n_points_certain_stick_slip": int(np.sum(p[fin] == 1.0)),
        "n_failed_runs": int(m.failed.sum()),
        "n_points_without_valid_run": int(np.sum(~fin)),
        "points_with_failed_runs": [
            {"rpm": float(R[i, j]), "wob_kn": float(W[i, j]), "failed_runs": int(n_fail[i, j]),
             "reasons": sorted({STATUS_TEXT.get(int(c), "unknown") for c in m.status[i, j] if c != 0})}
            for i, j in np.argwhere(n_fail > 0)],
        "n_unsettled_runs": int(m.unsettled.sum()),
    }


def write_all(m: StabilityMap | MonteCarloMap, out_dir: str | Path, png: bool = True) -> dict[str, Path]:
    """Write CSV and JSON into ``out_dir`` (created), then the PNG unless ``png`` is False; paths."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"csv": d / CSV_NAME, "json": d / JSON_NAME}
    mc = isinstance(m, MonteCarloMap)
    (write_mc_csv if mc else write_csv)(m, paths["csv"])
    s = mc_summary(m) if mc else summary(m)
    _atomic_write_text(paths["json"], json.dumps(s, indent=2, allow_nan=False) + "\n")
    if png:
        paths["png"] = d / PNG_NAME
        (write_mc_png if mc else write_png)(m, paths["png"])
    return paths
