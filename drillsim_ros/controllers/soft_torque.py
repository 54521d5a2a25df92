"""Soft torque (STRS): surface-torque feedback through a band-pass around the first torsional mode.

Halsey, Kyllingstad & Kylling (1988), "Torque feedback used to cure slip-stick motion", SPE 18049;
Kyllingstad & Halsey (1988), "A study of slip/stick motion of the bit", SPE Drilling Eng. 3(4);
Javanmardi & Gaspard (1992), "Soft torque rotary system reduces drillstring failures", Oil & Gas J.

The stiff speed loop of a top drive reflects the torsional waves coming up the string back down,
so the first mode, pumped by the bit's velocity-weakening torque, grows into stick-slip. Feeding
back the surface torque, band-passed around the first natural frequency f1, makes the drive soft
(its speed drops when the string torque rises) in that band only, so the drive damps the mode while
keeping the driller's mean speed (zero DC gain) and leaving the higher modes alone:

    Omega_set = Omega_ref - k BP(s) L(s) T_surf,
    BP = (w1/Q) s / (s^2 + (w1/Q) s + w1^2),  w1 = 2 pi f1,  -3 dB edges at f1 / r, f1 r,
    L  = (tau s + 1) / (0.1 tau s + 1)  (undoes the top drive's first-order lag tau).

Tuning from the string config: f1 from its modes (Eq. 7); k = 1 / Z with Z = J_p sqrt(G rho) of the
drill pipe: the drive's mobility in the band matches the pipe's characteristic mobility, the
condition of maximum wave absorption in Kyllingstad & Halsey's analysis. Default band ratio r = 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..model.config import StringConfig
from .base import MAX_SETPOINT_RAD_S, TorqueFeedbackController
from .filters import bandpass_s, lead_s, to_sos
from .tuning import first_natural_frequency_hz, pipe_impedance_nm_s_rad, string_or_default

__all__ = ["SoftTorqueController", "SoftTorqueSettings"]


@dataclass(frozen=True)
class SoftTorqueSettings:
    """center_frequency_hz [Hz]; gain_rad_s_per_nm [rad/s per N m]; bandwidth_ratio r > 1 [-];
    top_drive_time_constant_s [s] (0 = no lag compensation); correction / setpoint limits [rad/s]."""

    center_frequency_hz: float
    gain_rad_s_per_nm: float
    bandwidth_ratio: float = 3.0
    top_drive_time_constant_s: float = 0.2
    max_correction_rad_s: float = math.inf
    min_setpoint_rad_s: float = 0.0
    max_setpoint_rad_s: float = MAX_SETPOINT_RAD_S

    @classmethod
    def for_string(cls, cfg: StringConfig | str | None = None, **overrides: float) -> SoftTorqueSettings:
        """Defaults tuned for ``cfg`` (None = the paper's string): f1, k = 1/Z, the drive's tau."""
        c = string_or_default(cfg)
        s = cls(center_frequency_hz=first_natural_frequency_hz(c),
                gain_rad_s_per_nm=1.0 / pipe_impedance_nm_s_rad(c),
                top_drive_time_constant_s=c.top_drive.time_constant_s)
        return replace(s, **overrides)


class SoftTorqueController(TorqueFeedbackController):
    """Soft-torque controller at control period ``dt_s`` [s] (default 0.01 = the sim's 100 Hz)."""

    def __init__(self, settings: SoftTorqueSettings, dt_s: float = 0.01) -> None:
        s = settings
        if not (math.isfinite(s.gain_rad_s_per_nm) and s.gain_rad_s_per_nm >= 0):
            raise ValueError(f"gain_rad_s_per_nm must be finite and >= 0, got {s.gain_rad_s_per_nm}")
        if not s.center_frequency_hz < 0.25 / dt_s:
            raise ValueError(f"center_frequency_hz {s.center_frequency_hz} Hz is too high for dt {dt_s} s")
        sos = to_sos([bandpass_s(s.center_frequency_hz, s.bandwidth_ratio),
                      lead_s(s.top_drive_time_constant_s)], s.gain_rad_s_per_nm, dt_s)
        super().__init__(sos, dt_s, max_correction_rad_s=s.max_correction_rad_s,
                         min_setpoint_rad_s=s.min_setpoint_rad_s, max_setpoint_rad_s=s.max_setpoint_rad_s)
        self.settings = s
