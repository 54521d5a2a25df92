"""Matplotlib figures of the reproduction (Agg backend, PNG files)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..model.units import rad_s_to_rpm
from .cases import Convergence, RunResult

COLORS = {"reversible": "m", "hysteretic_14": "k", "hysteretic_56": "r"}
LABELS = {"reversible": r"model 1 (reversible)", "hysteretic_14": r"model 2 ($\beta_1$ = 0.14)",
          "hysteretic_56": r"model 3 ($\beta_1$ = 0.56)"}


def fig11(runs: dict[str, dict[str, RunResult]], path: Path,
          t_window: tuple[float, float] = (100, 150)) -> None:
    """Bit speed vs time, one panel per scheme (Fig. 11)."""
    fig, axes = plt.subplots(len(runs), 1, figsize=(9, 3.2 * len(runs)), sharex=True)
    for ax, (scheme, by_model) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        for key, r in by_model.items():
            sel = (r.time_s >= t_window[0]) & (r.time_s <= t_window[1])
            ax.plot(r.time_s[sel], rad_s_to_rpm(r.bit_speed_rad_s[sel]), COLORS[key], lw=0.8,
                    label=f"{LABELS[key]}: {r.stick_slip_hz:.4f} Hz")
        ax.axhline(120, color="0.6", ls="--", lw=0.8)
        ax.set_ylabel("bit speed [RPM]")
        ax.set_title(f"120 RPM, 245 kN — {scheme} scheme")
        ax.legend(fontsize=8, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stick_phase(runs: dict[str, RunResult], path: Path, title: str) -> None:
    """Bit torque around a stick phase: paper scheme vs default, each aligned on its stick onset."""
    from ..model.analysis import stick_onsets

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for scheme, r in runs.items():
        on = stick_onsets(r.bit_speed_rad_s, r.omega_rad_s)
        on = on[r.time_s[on] > 100.0]
        t0 = r.time_s[on[0]] if on.size else 100.0
        sel = (r.time_s >= t0 - 0.5) & (r.time_s <= t0 + 6.0)
        axes[0].plot(r.time_s[sel] - t0, r.bit_torque_nm[sel] / 1e3, lw=0.6, label=scheme)
        axes[1].plot(r.time_s[sel] - t0, r.bit_speed_rad_s[sel], lw=0.8, label=scheme)
    axes[0].set_ylabel("bit torque [kN m]")
    axes[1].set_ylabel("bit speed [rad/s]")
    axes[1].set_xlabel("time since stick onset [s]")
    axes[0].set_title(title)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def convergence_plot(conv: Convergence, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for scheme, marker in (("paper", "o"), ("implicit", "s")):
        f = np.asarray(conv.freq_hz[scheme])
        s = np.asarray(conv.ss[scheme])
        axes[0].plot(conv.modes, 100 * (f / conv.reference_freq_hz - 1), marker + "-", label=scheme)
        axes[1].plot(conv.modes, 100 * (s / conv.reference_ss - 1), marker + "-", label=scheme)
    for ax, name in zip(axes, ("stick-slip frequency", "SS"), strict=True):
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_xlabel("ROM modes m")
        ax.set_ylabel(f"{name} error vs full FE [%]")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ss_maps(maps: dict[str, np.ndarray], rpm: np.ndarray, wob_kn: np.ndarray, path: Path) -> None:
    """SS maps with the SS = 0.5 contour (Figs. 12-13)."""
    vmax = max(float(np.nanmax(m)) for m in maps.values())
    fig, axes = plt.subplots(1, len(maps), figsize=(5 * len(maps), 4.2), sharey=True)
    for ax, (key, ss) in zip(np.atleast_1d(axes), maps.items(), strict=True):
        pc = ax.pcolormesh(wob_kn, rpm, ss, shading="nearest", cmap="jet", vmin=0, vmax=vmax)
        ax.contour(wob_kn, rpm, ss, levels=[0.5], colors="w", linewidths=2)
        ax.set_title(LABELS[key])
        ax.set_xlabel("WOB [kN]")
    np.atleast_1d(axes)[0].set_ylabel("surface speed [RPM]")
    fig.colorbar(pc, ax=axes, label="SS [-]")
    fig.savefig(path, dpi=110)
    plt.close(fig)
