"""The project's only unit conversions for humans (RPM, kN). Everything inside is SI."""

import math

import numpy as np

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


def rpm_to_rad_s(rpm: float | np.ndarray) -> float | np.ndarray:
    return rpm * RAD_S_PER_RPM


def rad_s_to_rpm(w: float | np.ndarray) -> float | np.ndarray:
    return w / RAD_S_PER_RPM


def kn_to_n(kn: float | np.ndarray) -> float | np.ndarray:
    return kn * 1e3
