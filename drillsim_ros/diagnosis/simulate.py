"""Simulation level: run the project's Simulator with the baseline and the extended law under the
measured surface speed and WOB and compare stick-slip statistics with the measured record.

The top drive follows the measured surface speed exactly (TopDriveConfig(time_constant_s=0,
max_acceleration_rad_s2=1e6); setpoints per 0.1 s chunk). A sensor-lag finding changes the
measurement model, not the physics: the extended law simulated here is the lag-free law.
The string configuration must apply to the record: during stick the bit is held and the top
drive winds the string up, so the measured stick-phase torque ramp must match k_static * Omega
of the configured string (within a factor of 3; on
synthetic records of the paper string the ratio is 1.0-2.7); otherwise the level is skipped with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drillsim_ros.model import Simulator, build_rom
from drillsim_ros.model.analysis import severity, stick_slip_frequency
from drillsim_ros.model.config import StringConfig, TopDriveConfig
from drillsim_ros.model.laws import BitRockLaw

from .cycles import STICK_FRACTION, Segmentation, _runs
from .io import Record

__all__ = ["SimulationSkipped", "applicability", "bit_speed_stats", "simulate_laws"]

WARMUP_S = 30.0
RAMP_S = 5.0
CHUNK_S = 0.1
DT_SIM_S = 5e-4


class SimulationSkipped(Exception):  # noqa: N818 - a skip, not an error
    """The simulation level cannot run for this record; the message says why."""


@dataclass
class SimTraces:
    time_s: np.ndarray
    bit_speed_rad_s: dict[str, np.ndarray]


def static_stiffness_nm_per_rad(cfg: StringConfig) -> float:
    """Torsional stiffness top-to-bit of the string at rest, 1 / sum L_i / (G J_i) [N m/rad]."""
    g = cfg.material.shear_modulus_pa
    return 1.0 / sum(s.length_m / (g * s.polar_moment_m4) for s in cfg.sections)


def stick_ramp_nm_s(rec: Record, seg: Segmentation) -> float:
    """Pooled slope of the measured torque while the bit is held [N m/s].

    While the bit sticks (or creeps far below the surface speed) the top drive winds the string
    up, so the torque rises at about k_static * Omega from its minimum after the stick onset to the
    breakaway. Each stick phase contributes that rising part (one intercept each) to a pooled slope.
    """
    stick = (rec.bit_speed_rad_s <= STICK_FRACTION * seg.omega_ref_rad_s) & (seg.cycle >= 0)
    sxy = sxx = 0.0
    for s, e in zip(*_runs(stick)):
        e2 = e - seg.guard
        if e2 - s < 5:
            continue
        s2 = s + int(np.argmin(rec.bit_torque_nm[s:e2]))
        if e2 - s2 >= 5:
            t = rec.time_s[s2:e2] - rec.time_s[s2:e2].mean()
            sxy += float(np.dot(t, rec.bit_torque_nm[s2:e2]))
            sxx += float(np.dot(t, t))
    return sxy / sxx if sxx > 0 else math.nan


def applicability(rec: Record, seg: Segmentation, cfg: StringConfig) -> dict:
    """Stick-phase ramp of the record vs the configured string; raises SimulationSkipped when off."""
    k = static_stiffness_nm_per_rad(cfg)
    ramp = stick_ramp_nm_s(rec, seg)
    expected = k * seg.omega_ref_rad_s
    ratio = ramp / expected if expected > 0 else math.nan
    info = {
        "stick_torque_ramp_nm_s": ramp,
        "string_ramp_nm_s": expected,
        "string_static_stiffness_nm_rad": k,
        "ratio": ratio,
    }
    if not (math.isfinite(ratio) and 1.0 / 3.0 <= ratio <= 3.0):
        raise SimulationSkipped(
            f"the string config does not apply to this record: during stick the measured torque rises "
            f"at {ramp:.4g} N m/s, the configured string (static stiffness {k:.4g} N m/rad at "
            f"{seg.omega_ref_rad_s:.3g} rad/s) would wind up at {expected:.4g} N m/s (ratio {ratio:.3g}, "
            "needs 1/3-3); pass --string-config with this rig's string"
        )
    return info


def bit_speed_stats(t: np.ndarray, w: np.ndarray, omega_ref: float) -> dict[str, float]:
    """stick_slip_hz, ss (Sec. 4), and bit-speed mean/std/min/max [rad/s], stick fraction."""
    f = stick_slip_frequency(t, w, omega_ref, STICK_FRACTION)
    return {
        "stick_slip_hz": None if not math.isfinite(f) else float(f),
        "ss": float(severity(w, omega_ref)),
        "bit_speed_mean_rad_s": float(np.mean(w)),
        "bit_speed_std_rad_s": float(np.std(w)),
        "bit_speed_min_rad_s": float(np.min(w)),
        "bit_speed_max_rad_s": float(np.max(w)),
        "stick_fraction": float(np.mean(w < STICK_FRACTION * omega_ref)),
    }


def simulate_laws(
    rec: Record,
    cfg: StringConfig,
    laws: dict[str, BitRockLaw],
    omega_rad_s: np.ndarray,
    wob_n: np.ndarray,
    omega_ref: float,
) -> tuple[dict[str, dict], SimTraces]:
    """Run each law under the measured inputs; returns stats per law and the simulated traces."""
    rom = build_rom(cfg)
    td = TopDriveConfig(time_constant_s=0.0, max_acceleration_rad_s2=1e6)
    dt_rec = rec.dt_s
    rec_every = max(1, round(dt_rec / DT_SIM_S))
    per_chunk = max(1, round(CHUNK_S / (rec_every * DT_SIM_S)))  # samples per chunk
    n = rec.n
    n_chunks = math.ceil(n / per_chunk)
    pad = n_chunks * per_chunk - n
    om = np.concatenate([omega_rad_s, np.full(pad, omega_rad_s[-1])]).reshape(n_chunks, per_chunk).mean(1)
    wb = np.concatenate([wob_n, np.full(pad, wob_n[-1])]).reshape(n_chunks, per_chunk).mean(1)
    out: dict[str, dict] = {}
    speeds: dict[str, np.ndarray] = {}
    t_sim = None
    for name, law in laws.items():
        sim = Simulator(rom, law, dt=DT_SIM_S, top_drive=td)
        # start-up from rest (the bit held, the string winding up), as a rig starts: a stick-slip limit
        # cycle coexisting with steady rotation (Eq. 11 laws are often bistable) is then reached
        sim.reset(0.0, wb[0])
        ramp = round(RAMP_S / CHUNK_S)
        for i in range(ramp):  # the drive follows the setpoints exactly: ramp them like a driller
            sim.set_setpoints(omega_set_rad_s=om[0] * (i + 1) / ramp)
            sim.advance(round(CHUNK_S / DT_SIM_S))
        sim.advance(round((WARMUP_S - RAMP_S) / DT_SIM_S))
        ws = np.empty(n_chunks * per_chunk)
        for c in range(n_chunks):
            sim.set_setpoints(omega_set_rad_s=om[c], wob_n=wb[c])
            tr = sim.advance(per_chunk * rec_every, record_every=rec_every)
            ws[c * per_chunk : (c + 1) * per_chunk] = tr.bit_speed_rad_s[:, 0]
        if not sim.ok.all():
            out[name] = {"error": "simulation failed numerically", "stick_slip_hz": None, "ss": None}
            continue
        ws = ws[:n]
        t_sim = np.arange(n) * rec_every * DT_SIM_S  # = record time when dt_rec is a multiple of 0.5 ms
        speeds[name] = ws
        out[name] = bit_speed_stats(t_sim, ws, omega_ref)
    return out, SimTraces(t_sim if t_sim is not None else rec.time_s - rec.time_s[0], speeds)
