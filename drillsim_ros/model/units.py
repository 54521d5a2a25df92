"""The project's only RPM <-> rad/s conversion (for humans at the edges). Everything inside is SI."""

import math

import numpy as np

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


def rpm_to_rad_s(rpm: float | np.ndarray) -> float | np.ndarray:
    return rpm * RAD_S_PER_RPM


def rad_s_to_rpm(w: float | np.ndarray) -> float | np.ndarray:
    return w / RAD_S_PER_RPM
