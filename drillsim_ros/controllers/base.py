"""Common frame of the reference controllers: top-drive speed setpoint from surface-torque feedback.

    Omega_set = Omega_ref - H(z) T_surf,   correction clipped to +- max_correction, setpoint to
                                           [min_setpoint, max_setpoint]

``H`` has zero DC gain, so the mean speed stays the driller's reference and only the torsional
oscillation is fed back. The controller is called once per control period with the measured
surface torque (``top_drive/torque``) and the current reference (``top_drive/speed_reference``);
ROS-free, so the same object runs in the node, in a Python loop around ``model.Simulator`` and in
the tests.
"""

from __future__ import annotations

import math

import numpy as np

from .filters import SampleFilter

__all__ = ["MAX_SETPOINT_RAD_S", "TorqueFeedbackController"]

MAX_SETPOINT_RAD_S = 10.0 * math.pi  # the sim's default max_speed_setpoint_rad_s (300 RPM)


class TorqueFeedbackController:
    """Linear torque feedback ``sos`` (discrete, period ``dt_s`` [s]) from N m to rad/s.

    ``enabled`` False passes the reference through (the filter keeps running, so switching on is
    bumpless). A non-finite torque or reference is not fed to the filter: the last correction is
    held (``rejected`` counts them).
    """

    def __init__(self, sos: np.ndarray, dt_s: float, *, max_correction_rad_s: float = math.inf,
                 min_setpoint_rad_s: float = 0.0, max_setpoint_rad_s: float = MAX_SETPOINT_RAD_S) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        if not max_correction_rad_s > 0:
            raise ValueError(f"max_correction_rad_s must be > 0, got {max_correction_rad_s}")
        self.dt_s = float(dt_s)
        self.filter = SampleFilter(sos)
        self.max_correction_rad_s = float(max_correction_rad_s)
        if not min_setpoint_rad_s < max_setpoint_rad_s:
            raise ValueError("need min_setpoint_rad_s < max_setpoint_rad_s")
        self.min_setpoint_rad_s = float(min_setpoint_rad_s)
        self.max_setpoint_rad_s = float(max_setpoint_rad_s)
        self.enabled = True
        self.rejected = 0
        self.correction_rad_s = 0.0
        self._started = False

    def reset(self) -> None:
        """Forget the filter state; the next torque sample re-initialises it (no transient)."""
        self._started = False
        self.correction_rad_s = 0.0

    def update(self, surface_torque_nm: float, reference_rad_s: float) -> float:
        """Speed setpoint [rad/s] for this period from the surface torque [N m] and reference [rad/s]."""
        t, ref = float(surface_torque_nm), float(reference_rad_s)
        if not (math.isfinite(t) and math.isfinite(ref)):
            self.rejected += 1  # filter state untouched; the reference is sent, within the limits
            if not math.isfinite(ref):
                return math.nan
            return min(max(ref, self.min_setpoint_rad_s), self.max_setpoint_rad_s) if self.enabled else ref
        if not self._started:
            self.filter.reset(t)
            self._started = True
        c = -self.filter.step(t)
        self.correction_rad_s = min(max(c, -self.max_correction_rad_s), self.max_correction_rad_s)
        if not self.enabled:
            return ref
        return min(max(ref + self.correction_rad_s, self.min_setpoint_rad_s), self.max_setpoint_rad_s)
