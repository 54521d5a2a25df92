"""Test-data generator: the project's Simulator plus a field-like measurement chain, with a hidden
bit/rock effect drawn at random.

Chain (as in the paper's 50 Hz downhole sub, Sec. 1 and 2.2): the simulator's 2 kHz bit speed and
torque are block-averaged to 50 Hz, Gaussian noise is added, and both channels are smoothed with a
centred sliding window of ``window`` samples. Hidden effects:

- ``none``: Eq. 11 law (b4 = 1, b5 = 2, H = 0);
- ``shape``: Eq. 12 exponents b4, b5 (H = 0);
- ``hysteresis``: Eq. 11 + Eq. 13 (beta1, beta2);
- ``shape+hysteresis``: Eq. 12 + Eq. 13;
- ``sensor_lag``: Eq. 11 physics, the torque channel passes a first-order lag tau_s before the chain;
- ``rock_variability``: Eq. 11 with b0 redrawn at every stick onset (``Simulator.set_law``),
  log-normal with coefficient of variation b0_cv.

The operating point (surface RPM, WOB) is drawn until the record shows stick-slip.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drillsim_ros.model import Simulator, build_rom, load_string_config, rpm_to_rad_s
from drillsim_ros.model.analysis import stick_onsets
from drillsim_ros.model.laws import BitRockLaw, FlexibleLaw, HystereticLaw, ReversibleLaw

from .chain import block_average, centred_smooth
from .record import Record

__all__ = ["EFFECTS", "Synthetic", "generate", "write_csv"]

EFFECTS = ("none", "shape", "hysteresis", "shape+hysteresis", "sensor_lag", "rock_variability")
CAUSES_OF = {
    "none": [],
    "shape": ["shape"],
    "hysteresis": ["hysteresis"],
    "shape+hysteresis": ["shape", "hysteresis"],
    "sensor_lag": ["sensor_lag"],
    "rock_variability": ["rock_variability"],
}
DT_S = 5e-4
OUT_RATE_HZ = 50.0


@dataclass
class Synthetic:
    """A generated record and the truth behind it."""

    record: Record
    effect: str
    causes: list[str]
    law: BitRockLaw
    truth: dict[str, float] = field(default_factory=dict)
    surface_rpm: float = 0.0
    wob_n: float = 0.0
    window: int = 1


def _draw_law(effect: str, rng: np.random.Generator) -> tuple[BitRockLaw, dict[str, float]]:
    b0 = float(rng.uniform(2800.0, 4000.0))
    truth: dict[str, float] = {"b0": b0}
    if "shape" in effect:
        b4 = float(rng.uniform(0.6, 0.9))
        b5 = float(rng.uniform(1.0, 1.3))
        b3 = float(rng.uniform(0.25, 0.5))
        b2 = float(rng.uniform(2.0, 3.0))
        truth.update(b4=b4, b5=b5)
    else:
        b4, b5 = 1.0, 2.0
        b3 = float(10 ** rng.uniform(np.log10(0.1), np.log10(0.4)))
        b2 = float(2.0 * np.sqrt(b3) * rng.uniform(1.6, 2.2))  # fraction-term peak (paper: 2.08)
    truth.update(b2=b2, b3=b3)
    if "hysteresis" in effect:
        beta1 = float(rng.uniform(0.15, 0.45))
        beta2 = float(rng.uniform(5.0, 20.0))
        truth.update(beta1=beta1, beta2=beta2)
        return HystereticLaw(b0=b0, b2=b2, b3=b3, b4=b4, b5=b5, beta1=beta1, beta2=beta2), truth
    if "shape" in effect:
        return FlexibleLaw(b0=b0, b2=b2, b3=b3, b4=b4, b5=b5), truth
    return ReversibleLaw(b0=b0, b2=b2, b3=b3), truth


def _simulate(
    rom,
    law: BitRockLaw,
    omega: float,
    wob: float,
    warmup_s: float,
    duration_s: float,
    top_drive,
    b0_factors: np.ndarray | None,
    tau_s: float | None,
    block: int,
) -> tuple[np.ndarray, ...]:
    """Simulate and block-average on the fly (memory ~ output size): t, w, T (lagged), top speed, b0 used."""
    from scipy.signal import lfilter

    sim = Simulator(rom, law, dt=DT_S, top_drive=top_drive)
    sim.reset(0.0, wob)  # start-up from rest: the bit sticks first, then the stick-slip limit cycle
    sim.set_setpoints(omega_set_rad_s=omega)
    sim.advance(round(warmup_s / DT_S))
    chunk = 5 * block  # 0.1 s at 50 Hz output
    n_chunks = int(np.ceil(duration_s / (chunk * DT_S)))
    outs: list[list[np.ndarray]] = [[], [], [], []]
    armed = False
    k = 0
    used = [1.0]
    zi = None
    alpha = np.exp(-DT_S / tau_s) if tau_s else 0.0
    for _ in range(n_chunks):
        tr = sim.advance(chunk, record_every=1)
        w = tr.bit_speed_rad_s[:, 0]
        T = tr.bit_torque_nm[:, 0]
        if tau_s:  # first-order torque-sensor lag at the simulator's rate, state carried over
            if zi is None:
                zi = [alpha * T[0]]
            T, zi = lfilter([1.0 - alpha], [1.0, -alpha], T, zi=zi)
        for o, x in zip(outs, (tr.time_s[:, 0], w, T, tr.top_speed_rad_s[:, 0])):
            o.append(block_average(x, block))
        if b0_factors is not None:
            # Schmitt trigger as in analysis.stick_onsets: new rock at each stick onset
            if armed and (w < 0.05 * omega).any():
                k += 1
                sim.set_law(type(law)(**{**law.params(), "b0": law.b0 * b0_factors[k % b0_factors.size]}))
                used.append(float(b0_factors[k % b0_factors.size]))
                armed = False
            if (w > 0.5 * omega).any() and not (w[-chunk // 4 :] < 0.05 * omega).any():
                armed = True
    if not sim.ok.all():
        raise RuntimeError(f"synthetic simulation failed (status {sim.status})")
    t, w, T, top = (np.concatenate(o) for o in outs)
    return t - t[0], w, T, top, np.asarray(used)


def generate(
    seed: int,
    effect: str | None = None,
    duration_s: float = 110.0,
    warmup_s: float = 40.0,
    noise_frac: float = 0.01,
    speed_noise_rad_s: float = 0.03,
    window: int | None = None,
    string_config: str | Path | None = None,
) -> Synthetic:
    """Generate a record with a hidden ``effect`` (drawn from EFFECTS when None) for ``seed``."""
    rng = np.random.default_rng(seed)
    if effect is None:
        effect = str(rng.choice(EFFECTS))
    if effect not in EFFECTS:
        raise ValueError(f"effect must be one of {EFFECTS}, got {effect!r}")
    cfg = load_string_config(string_config)
    rom = build_rom(cfg)
    if window is None:
        window = int(rng.choice([1, 3, 5, 7]))
    k_block = round(1.0 / (OUT_RATE_HZ * DT_S))
    for _attempt in range(40):
        law, truth = _draw_law(effect, rng)
        rpm = float(rng.uniform(60.0, 110.0))
        wob = float(rng.uniform(200e3, 267e3))
        omega = rpm_to_rad_s(rpm)
        factors = None
        if effect == "rock_variability":
            cv = float(rng.uniform(0.08, 0.2))
            s = np.sqrt(np.log1p(cv**2))
            factors = np.exp(rng.normal(-0.5 * s * s, s, 400))
            truth["b0_cv"] = cv
        tau = float(rng.uniform(0.05, 0.25)) if effect == "sensor_lag" else None
        t, w, T, top, used = _simulate(
            rom, law, omega, wob, warmup_s, duration_s, cfg.top_drive, factors, tau, k_block
        )
        on = stick_onsets(w, omega)
        if on.size >= 10 and np.mean(np.abs(w) < 0.01 * omega) > 0.02:
            break
    else:
        raise RuntimeError(f"seed {seed}: no stick-slip operating point found for effect {effect}")
    if factors is not None:
        # realised spread over the complete cycles of the record (first and last partial ones dropped)
        f_used = used[1:-1] if used.size > 3 else used
        truth["b0_cv_realised"] = float(np.std(f_used, ddof=1) / np.mean(f_used))
    if tau is not None:
        truth["tau_s"] = tau
    tb = t
    wb = w + rng.normal(0.0, speed_noise_rad_s, tb.size)
    Tb = T + rng.normal(0.0, noise_frac * law.b0 * wob / law.wob_ref_n, tb.size)
    topb = top
    rec = Record(
        tb - tb[0],
        centred_smooth(wb, window),
        centred_smooth(Tb, window),
        topb,
        np.full(tb.size, wob),
        source=f"synthetic(seed={seed}, effect={effect})",
    )
    return Synthetic(rec, effect, list(CAUSES_OF[effect]), law, truth, rpm, wob, window)


def write_csv(rec: Record, path: str | Path) -> Path:
    """Write a record as the CSV the diagnosis reads."""
    p = Path(path)
    cols = {"time_s": rec.time_s, "bit_speed_rad_s": rec.bit_speed_rad_s, "bit_torque_nm": rec.bit_torque_nm}
    if rec.surface_speed_rad_s is not None:
        cols["surface_speed_rad_s"] = rec.surface_speed_rad_s
    if rec.wob_n is not None:
        cols["wob_n"] = rec.wob_n
    with p.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols)
        wr.writerows(zip(*(np.char.mod("%.9g", v) for v in cols.values())))
    return p
