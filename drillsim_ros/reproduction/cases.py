"""The computations behind ``reproduce``: every number the report shows is computed here.

Nothing in this module steps the model itself: runs go through ``model.Simulator`` (the project's
kernel) or ``model.reference`` (scipy Radau on the full FE model).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..model import Simulator, StringConfig, build_rom, rpm_to_rad_s
from ..model.analysis import severity, stick_slip_frequency
from ..model.config import Section
from ..model.fe import assemble
from ..model.laws import BitRockLaw, FlexibleLaw, HystereticLaw
from ..model.reference import simulate_full_fe
from ..model.units import RAD_S_PER_RPM

PAPER_FREQUENCIES_HZ = (0.1316, 0.4199, 0.7388, 1.0719, 1.4113)
PAPER_STICK_SLIP_HZ = {"reversible": 0.128, "hysteretic_14": 0.126, "hysteretic_56": 0.112}
FIG11_RPM = 120.0
FIG11_WOB_N = 245e3
SIM_TIME_S = 150.0
SETTLE_S = 50.0

MODELS: dict[str, BitRockLaw] = {
    "reversible": FlexibleLaw(),                   # model 1: Eq. 12 with H = 0 (Sec. 3)
    "hysteretic_14": HystereticLaw(beta1=0.14),   # model 2
    "hysteretic_56": HystereticLaw(beta1=0.56),   # model 3
}


@dataclass
class RunResult:
    """One constant-setpoint run: bit speed/torque every step after ``t0`` and summary numbers."""

    time_s: np.ndarray
    bit_speed_rad_s: np.ndarray
    bit_torque_nm: np.ndarray
    surface_torque_nm: np.ndarray
    omega_rad_s: float
    settle_s: float
    stick_slip_hz: float = field(init=False)
    ss: float = field(init=False)
    max_speed_ratio: float = field(init=False)

    def __post_init__(self) -> None:
        keep = self.time_s >= self.settle_s
        w = self.bit_speed_rad_s[keep]
        self.stick_slip_hz = stick_slip_frequency(self.time_s[keep], w, self.omega_rad_s)
        self.ss = float(severity(w, self.omega_rad_s))
        self.max_speed_ratio = float(w.max() / self.omega_rad_s)


def run_case(cfg: StringConfig, law: BitRockLaw, scheme: str, rpm: float = FIG11_RPM,
             wob_n: float = FIG11_WOB_N, sim_time_s: float = SIM_TIME_S, settle_s: float = SETTLE_S,
             n_modes: int | None = None) -> RunResult:
    rom = build_rom(cfg, n_modes)
    sim = Simulator(rom, law, scheme=scheme, top_drive=cfg.top_drive)
    omega = rpm_to_rad_s(rpm)
    sim.reset(omega, wob_n)
    tr = sim.advance(round(sim_time_s / sim.dt), record_every=1)
    if not sim.ok[0]:
        raise RuntimeError(f"run {law.name} {scheme} m={rom.n_modes} failed: status {sim.status[0]}")
    return RunResult(tr.time_s[:, 0], tr.bit_speed_rad_s[:, 0], tr.bit_torque_nm[:, 0],
                     tr.surface_torque_nm[:, 0], omega, settle_s)


def natural_frequencies(cfg: StringConfig, n: int = 5) -> np.ndarray:
    return build_rom(cfg, n).natural_frequencies_hz


def mesh_split_scan(cfg: StringConfig) -> list[tuple[int, int, np.ndarray, bool]]:
    """Every DP/BHA split of the paper's 100 elements: (n_dp, n_bha, f1..f5, matches to 4 dp)."""
    total = cfg.n_elements
    dp, bha = cfg.sections
    rows = []
    for n_dp in range(1, total):
        c = cfg.with_(sections=(Section(dp.name, dp.length_m, dp.outer_diameter_m,
                                        dp.inner_diameter_m, n_dp),
                                Section(bha.name, bha.length_m, bha.outer_diameter_m,
                                        bha.inner_diameter_m, total - n_dp)))
        fe = assemble(c)
        lam = scipy.linalg.eigh(fe.stiffness, fe.mass, eigvals_only=True, subset_by_index=[0, 4])
        f = np.sqrt(lam) / (2 * np.pi)
        rows.append((n_dp, total - n_dp, f, bool(np.all(np.round(f, 4) == PAPER_FREQUENCIES_HZ))))
    return rows


def unit_alternatives(cfg: StringConfig) -> list[dict]:
    """Fig. 11 numbers (paper scheme) for the plausible unit choices of the fitted law."""
    rpm = 1.0 / RAD_S_PER_RPM  # law speed unit RPM: scale from rad/s
    options = [("rad/s", "rad/s^2", 1.0, 1.0), ("RPM", "rad/s^2", rpm, 1.0), ("RPM", "RPM/s", rpm, rpm)]
    out = []
    for su, au, ks, ka in options:
        row = {"speed_unit": su, "accel_unit": au}
        for key, law in MODELS.items():
            p = {k: getattr(law, k) for k in ("b0", "b1", "b2", "b3", "b4", "b5", "beta1", "beta2")}
            r = run_case(cfg, BitRockLaw(**p, speed_scale=ks, accel_scale=ka), "paper")
            row[key] = (r.stick_slip_hz, r.max_speed_ratio)
        out.append(row)
    return out


def damping_alternatives(cfg: StringConfig) -> dict[str, dict[str, float]]:
    """Stick-slip frequency with the Sec. 2.1 and Sec. 4 damping sets (paper scheme)."""
    sets = {"sec2.1": ((0.095, 0.030, 0.030), 0.020), "sec4": ((0.095,), 0.020)}
    out = {}
    for name, (ratios, default) in sets.items():
        c = cfg.with_(damping_ratios=ratios, default_damping_ratio=default)
        out[name] = {k: run_case(c, law, "paper").stick_slip_hz for k, law in MODELS.items()}
    return out


@dataclass
class Convergence:
    modes: list[int]
    freq_hz: dict[str, list[float]]
    ss: dict[str, list[float]]
    reference_freq_hz: float
    reference_ss: float
    reference_wall_s: float


def convergence(cfg: StringConfig, modes: list[int], sim_time_s: float = SIM_TIME_S) -> Convergence:
    """ROM (both schemes) vs full FE + Radau on Fig. 11 model 1 (reversible: no acceleration term)."""
    import time

    law = MODELS["reversible"]
    omega = rpm_to_rad_s(FIG11_RPM)
    t0 = time.perf_counter()
    ref = simulate_full_fe(cfg, law, omega, FIG11_WOB_N, sim_time_s)
    wall = time.perf_counter() - t0
    if not ref.success:
        raise RuntimeError(f"reference integration failed: {ref.message}")
    keep = ref.time_s >= SETTLE_S
    ref_f = stick_slip_frequency(ref.time_s[keep], ref.bit_speed_rad_s[keep], omega)
    ref_ss = float(severity(ref.bit_speed_rad_s[keep], omega))
    freq: dict[str, list[float]] = {"paper": [], "implicit": []}
    ss: dict[str, list[float]] = {"paper": [], "implicit": []}
    for m in modes:
        for scheme in freq:
            r = run_case(cfg, law, scheme, sim_time_s=sim_time_s, n_modes=m)
            freq[scheme].append(r.stick_slip_hz)
            ss[scheme].append(r.ss)
    return Convergence(modes, freq, ss, ref_f, ref_ss, wall)


def implied_hysteresis(run: RunResult, law: BitRockLaw, wob_n: float = FIG11_WOB_N,
                       smooth_s: float = 0.02) -> dict[str, float]:
    """Mean H (Eq. 13) that the published torque implies in accelerating and decelerating slip.

    Inverts Eq. 12 for (1 + H) where the fraction term is well defined (speed > 0.1 Omega) and
    splits samples by the sign of a centred ``smooth_s`` difference of the bit speed.
    """
    keep = run.time_s >= run.settle_s
    w = run.bit_speed_rad_s[keep]
    tq = run.bit_torque_nm[keep]
    k = wob_n / law.wob_ref_n * law.b0
    x = law.speed_scale * w
    frac = law.b2 * np.abs(x) ** law.b4 / (1 + law.b3 * np.abs(x) ** law.b5)
    dt = run.time_s[1] - run.time_s[0]
    h = max(1, round(smooth_s / dt / 2))
    accel = np.zeros_like(w)
    accel[h:-h] = (w[2 * h:] - w[:-2 * h]) / (2 * h * dt)
    slip = w > 0.1 * run.omega_rad_s
    with np.errstate(divide="ignore", invalid="ignore"):
        hval = (tq / k - np.tanh(law.b1 * x)) / frac - 1.0
    up = slip & (accel > 0.5)
    down = slip & (accel < -0.5)
    d2 = np.abs(np.diff(tq, 2))
    return {"h_accel": float(np.mean(hval[up])), "h_decel": float(np.mean(hval[down])),
            "slip_step_rate_nm": float(np.percentile(d2[slip[1:-1]], 99)),
            "stick_step_rate_nm": float(np.percentile(d2[~slip[1:-1]], 99)),
            "slip_alternating_fraction": float(np.mean(d2[slip[1:-1]] > 200.0))}


def stability_map(law: BitRockLaw, rpm: np.ndarray, wob_kn: np.ndarray,
                  string_config: str | None = None, sim_time_s: float = SIM_TIME_S,
                  settle_s: float = 100.0) -> np.ndarray:
    """SS on the (rpm x wob) grid by the project's sweep engine, shape (len(rpm), len(wob_kn))."""
    from ..sweep.engine import SweepSpec
    from ..sweep.executors import run_map

    spec = SweepSpec(model="hysteretic" if law.is_hysteretic else "reversible", beta1=law.beta1,
                     beta2=law.beta2, sim_time_s=sim_time_s, settle_time_s=settle_s,
                     string_config=string_config)
    return run_map(spec, rpm, wob_kn).ss
