"""Tuning quantities of the reference controllers from a string configuration (SI units).

- first torsional natural frequency of the fixed-free string (Eq. 7, via the ROM), [Hz];
- characteristic torsional impedance of the top section (the drill pipe the top drive sees),
  Z = J_p sqrt(G rho) [N m s/rad] (wave equation Eq. 1: a wave travelling up a uniform pipe carries
  torque T = -Z x angular velocity, so a top drive whose speed moves by -T/Z absorbs it).
"""

from __future__ import annotations

import math

from ..model.config import StringConfig, load_string_config
from ..model.rom import build_rom

__all__ = ["first_natural_frequency_hz", "pipe_impedance_nm_s_rad", "string_or_default"]


def string_or_default(cfg: StringConfig | str | None) -> StringConfig:
    """A StringConfig, a YAML path, or None/"" for the paper's string."""
    if isinstance(cfg, StringConfig):
        return cfg
    return load_string_config(cfg or None)


def first_natural_frequency_hz(cfg: StringConfig | str | None = None) -> float:
    """First torsional natural frequency [Hz] (0.1316 Hz for the paper's string, Sec. 4)."""
    c = string_or_default(cfg)
    return float(build_rom(c, n_modes=min(3, c.n_elements)).natural_frequencies_hz[0])


def pipe_impedance_nm_s_rad(cfg: StringConfig | str | None = None) -> float:
    """Z = J_p sqrt(G rho) of the top section [N m s/rad] (465 for the paper's drill pipe)."""
    c = string_or_default(cfg)
    top = c.sections[0]
    return top.polar_moment_m4 * math.sqrt(c.material.shear_modulus_pa * c.material.density_kg_m3)
