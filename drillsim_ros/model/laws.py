"""Bit/rock interaction laws (Sec. 2.2): Eq. 11 (reversible), Eq. 12 (flexible exponents) and
Eq. 12 + Eq. 13 (hysteretic), as interchangeable parameter objects.

Units. The paper fits its law "with appropriate units". Its numbers come out (b1 = 938 makes the
tanh saturate within ~0.01 RPM; the reversible stick-slip frequency is 0.128 Hz and the bit speed
peaks above 2 Omega) when the law takes the bit speed in **RPM** and the bit acceleration in
**rad/s^2**, with b0 in N m at the calibration WOB of 245 kN (docs/reproduction.md shows the
alternatives). The public API is SI: every method takes rad/s, rad/s^2, N and returns N m; the
conversion to the fitted units lives in this module alone (``speed_scale``, ``accel_scale``).

WOB scaling (Sec. 4): torque is linear in WOB, T(W) = T_fit * W / 245 kN.

Negative bit speed. Eq. 12 is stated for speed > 0. As written (tanh, sign(), |.|) the law is odd:
T(-w, -a) = -T(w, a), i.e. backward rotation meets the mirrored resistance, and H keeps its
sign(w) factor so the hysteresis loop is mirrored too. The paper has no data for w < 0; in the
simulated regimes the bit only dips to about -1e-4 rad/s while it sticks (tanh's steep ramp), so the
choice does not affect results. This is tested in test/test_laws.py.

All three laws are evaluated by the compiled kernel's law (``kernel.law_torque_array``) from the
packed vector :meth:`BitRockLaw.packed` - the same code the stepping kernel uses.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from . import kernel
from .units import RAD_S_PER_RPM

__all__ = [
    "PAPER",
    "RPM_PER_RAD_S",
    "WOB_REF_N",
    "BitRockLaw",
    "FlexibleLaw",
    "HystereticLaw",
    "ReversibleLaw",
    "make_law",
]

RPM_PER_RAD_S = 1.0 / RAD_S_PER_RPM  # the law's speed unit is RPM
WOB_REF_N = 245e3  # Sec. 4: the law was calibrated at 245 kN

# Sec. 3 fitted values (speed in RPM, acceleration in rad/s^2, b0 in N m at 245 kN).
PAPER = {"b0": 3478.0, "b1": 938.0, "b2": 2.56, "b3": 0.38, "b4": 0.78, "b5": 1.1, "beta2": 10.6}


@dataclass(frozen=True)
class BitRockLaw:
    """Common form, Eq. 12 with H of Eq. 13:

    T = (W / W_ref) b0 [tanh(b1 x) + b2 |x|^b4 sign(x) / (1 + b3 |x|^b5) (1 + H)],
    H = beta1 tanh(beta2 a) sign(x),  x = speed_scale * w,  a = accel_scale * dw/dt.
    """

    b0: float = PAPER["b0"]
    b1: float = PAPER["b1"]
    b2: float = PAPER["b2"]
    b3: float = PAPER["b3"]
    b4: float = 1.0
    b5: float = 2.0
    beta1: float = 0.0
    beta2: float = PAPER["beta2"]
    wob_ref_n: float = WOB_REF_N
    speed_scale: float = RPM_PER_RAD_S
    accel_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite, got {v}")
        if self.b0 < 0 or self.b1 <= 0 or self.b2 < 0 or self.b3 < 0:
            raise ValueError("need b0 >= 0, b1 > 0, b2 >= 0, b3 >= 0")
        if not 0.0 < self.b4 < self.b5:
            raise ValueError(f"need 0 < b4 < b5 (Sec. 2.2), got b4={self.b4}, b5={self.b5}")
        if not 0.0 <= self.beta1 < 1.0 or self.beta2 < 0.0:
            raise ValueError("need 0 <= beta1 < 1 and beta2 >= 0")
        if self.wob_ref_n <= 0 or self.speed_scale <= 0 or self.accel_scale <= 0:
            raise ValueError("wob_ref_n, speed_scale and accel_scale must be > 0")

    name = "eq12+eq13"

    @property
    def is_hysteretic(self) -> bool:
        return self.beta1 > 0.0 and self.beta2 > 0.0

    def fraction_peak(self) -> float:
        """max over y >= 0 of b2 y^b4 / (1 + b3 y^b5) (dimensionless), used to bound the torque."""
        if self.b2 == 0.0:
            return 0.0
        if self.b3 == 0.0:
            return math.inf
        y = (self.b4 / (self.b3 * (self.b5 - self.b4))) ** (1.0 / self.b5)  # stationary point
        return self.b2 * y**self.b4 / (1.0 + self.b3 * y**self.b5)

    def max_torque_nm(self, wob_n: float = WOB_REF_N) -> float:
        """Upper bound of |T| [N m] at ``wob_n``."""
        return wob_n / self.wob_ref_n * self.b0 * (1.0 + self.fraction_peak() * (1.0 + self.beta1))

    def packed(self) -> np.ndarray:
        """Parameter vector read by the compiled kernel, layout ``kernel.LAW_*`` (shape (12,))."""
        p = np.zeros(kernel.LAW_SIZE)
        p[kernel.LAW_B0:kernel.LAW_B5 + 1] = (self.b0, self.b1, self.b2, self.b3, self.b4, self.b5)
        p[kernel.LAW_BETA1] = self.beta1
        p[kernel.LAW_BETA2] = self.beta2
        p[kernel.LAW_WOB_REF] = self.wob_ref_n
        p[kernel.LAW_SPEED_SCALE] = self.speed_scale
        p[kernel.LAW_ACCEL_SCALE] = self.accel_scale
        p[kernel.LAW_TMAX_PER_N] = self.max_torque_nm(1.0) * (1.0 + 1e-9)
        return p

    def torque(self, speed_rad_s: np.ndarray | float, accel_rad_s2: np.ndarray | float = 0.0,
               wob_n: np.ndarray | float = WOB_REF_N) -> np.ndarray:
        """Torque on bit [N m] (broadcast over the three inputs)."""
        w, a, f = np.broadcast_arrays(np.asarray(speed_rad_s, float),
                                      np.asarray(accel_rad_s2, float),
                                      np.asarray(wob_n, float))
        out = np.empty(w.shape)
        kernel.law_torque_array(self.packed(), w.ravel(), a.ravel(), f.ravel(), out.reshape(-1))
        return out

    def params(self) -> dict[str, float]:
        """The fitted parameters of this law (in the paper's units, as the paper lists them)."""
        d = asdict(self)
        for k in ("wob_ref_n", "speed_scale", "accel_scale"):
            d.pop(k)
        return d


@dataclass(frozen=True)
class ReversibleLaw(BitRockLaw):
    """Eq. 11: b0 (tanh(b1 x) + b2 x / (1 + b3 x^2)), b0 = mu W r (exponents fixed at 1 and 2)."""

    name = "eq11"

    def __post_init__(self) -> None:
        if self.b4 != 1.0 or self.b5 != 2.0 or self.beta1 != 0.0:
            raise ValueError("Eq. 11 has b4 = 1, b5 = 2 and no hysteresis; use FlexibleLaw/HystereticLaw")
        super().__post_init__()

    @classmethod
    def from_friction(cls, mu: float, bit_radius_m: float, wob_ref_n: float = WOB_REF_N,
                      **kw: float) -> ReversibleLaw:
        """Eq. 11 with b0 = mu W r (W = ``wob_ref_n``)."""
        return cls(b0=mu * wob_ref_n * bit_radius_m, wob_ref_n=wob_ref_n, **kw)


@dataclass(frozen=True)
class FlexibleLaw(BitRockLaw):
    """Eq. 12 with H = 0: free exponents b4, b5 (the paper's fitted 'model 1, reversible')."""

    b4: float = PAPER["b4"]
    b5: float = PAPER["b5"]
    name = "eq12"

    def __post_init__(self) -> None:
        if self.beta1 != 0.0:
            raise ValueError("FlexibleLaw has no hysteresis (beta1 = 0); use HystereticLaw")
        super().__post_init__()


@dataclass(frozen=True)
class HystereticLaw(BitRockLaw):
    """Eq. 12 with H of Eq. 13 (the paper's models 2 and 3: beta1 = 0.14 and 0.56)."""

    b4: float = PAPER["b4"]
    b5: float = PAPER["b5"]
    beta1: float = 0.14
    name = "eq12+eq13"


def make_law(model: str, beta1: float = 0.14, beta2: float = PAPER["beta2"]) -> BitRockLaw:
    """Law by name: ``reversible`` (paper's fitted Eq. 12, H = 0), ``eq11`` or ``hysteretic``."""
    if model == "reversible":
        return FlexibleLaw()
    if model == "eq11":
        return ReversibleLaw()
    if model == "hysteretic":
        return HystereticLaw(beta1=beta1, beta2=beta2)
    raise ValueError(f"unknown model {model!r}: expected 'reversible', 'eq11' or 'hysteretic'")
