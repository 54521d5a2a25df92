"""Drill-string description (geometry, material, damping, ROM size) loaded from YAML.

All quantities are SI. A :class:`StringConfig` is immutable and validated on construction, so a
bad file fails with a message naming the field instead of producing a silently wrong model.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "Material", "Section", "StringConfig", "TopDriveConfig", "config_dir",
           "default_config_path", "load_string_config", "paper_string"]


class ConfigError(ValueError):
    """A string configuration is missing a field or has an invalid value."""


def _positive(name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x) or x <= 0.0:
        raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
    return x


@dataclass(frozen=True)
class Material:
    """Isotropic steel-like material: density [kg/m^3], Young's modulus [Pa], Poisson ratio [-]."""

    density_kg_m3: float = 7800.0
    youngs_modulus_pa: float = 220e9
    poisson_ratio: float = 0.29

    def __post_init__(self) -> None:
        _positive("material.density_kg_m3", self.density_kg_m3)
        _positive("material.youngs_modulus_pa", self.youngs_modulus_pa)
        if not -1.0 < float(self.poisson_ratio) < 0.5:
            raise ConfigError(f"material.poisson_ratio must be in (-1, 0.5), got {self.poisson_ratio}")

    @property
    def shear_modulus_pa(self) -> float:
        """G = E / (2 (1 + nu)) [Pa] (Sec. 4)."""
        return self.youngs_modulus_pa / (2.0 * (1.0 + self.poisson_ratio))


@dataclass(frozen=True)
class Section:
    """A uniform tubular section: length [m], outer/inner diameter [m], number of linear elements."""

    name: str
    length_m: float
    outer_diameter_m: float
    inner_diameter_m: float
    elements: int

    def __post_init__(self) -> None:
        _positive(f"section {self.name}: length_m", self.length_m)
        _positive(f"section {self.name}: outer_diameter_m", self.outer_diameter_m)
        if not 0.0 <= self.inner_diameter_m < self.outer_diameter_m:
            raise ConfigError(f"section {self.name}: need 0 <= inner_diameter_m < outer_diameter_m")
        if int(self.elements) != self.elements or self.elements < 1:
            raise ConfigError(f"section {self.name}: elements must be a positive integer")

    @property
    def polar_moment_m4(self) -> float:
        """I_p = pi/32 (OD^4 - ID^4) [m^4]."""
        return math.pi / 32.0 * (self.outer_diameter_m**4 - self.inner_diameter_m**4)


@dataclass(frozen=True)
class TopDriveConfig:
    """First-order top-drive speed loop with an acceleration limit.

    dOmega/dt = clip((Omega_set - Omega) / time_constant_s, -a_max, +a_max).
    ``time_constant_s`` = 0 gives the fastest drive the step allows (limited by a_max only).
    """

    time_constant_s: float = 0.2
    max_acceleration_rad_s2: float = 5.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_constant_s) and self.time_constant_s >= 0.0):
            raise ConfigError("top_drive.time_constant_s must be finite and >= 0")
        _positive("top_drive.max_acceleration_rad_s2", self.max_acceleration_rad_s2)


@dataclass(frozen=True)
class StringConfig:
    """Complete torsional drill-string description; sections listed top (top drive) to bottom (bit)."""

    sections: tuple[Section, ...]
    material: Material = field(default_factory=Material)
    damping_ratios: tuple[float, ...] = (0.095, 0.030, 0.030)
    default_damping_ratio: float = 0.020
    rom_modes: int = 10
    top_drive: TopDriveConfig = field(default_factory=TopDriveConfig)

    def __post_init__(self) -> None:
        if not self.sections:
            raise ConfigError("at least one section is required")
        for z in (*self.damping_ratios, self.default_damping_ratio):
            if not (math.isfinite(z) and 0.0 <= z < 1.0):
                raise ConfigError(f"damping ratios must be in [0, 1), got {z}")
        if int(self.rom_modes) != self.rom_modes or not 1 <= self.rom_modes <= self.n_elements:
            raise ConfigError(f"rom_modes must be an integer in [1, {self.n_elements}]")

    @property
    def n_elements(self) -> int:
        return sum(s.elements for s in self.sections)

    @property
    def length_m(self) -> float:
        return sum(s.length_m for s in self.sections)

    def damping_ratio(self, mode_index: int) -> float:
        """Modal damping ratio of mode ``mode_index`` (0-based)."""
        if mode_index < len(self.damping_ratios):
            return self.damping_ratios[mode_index]
        return self.default_damping_ratio

    def with_(self, **changes: Any) -> StringConfig:
        """Copy with fields replaced (e.g. ``cfg.with_(rom_modes=20)``)."""
        from dataclasses import replace

        return replace(self, **changes)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> StringConfig:
        if not isinstance(data, Mapping):
            raise ConfigError("string config must be a mapping")
        try:
            sections = tuple(
                Section(name=str(s.get("name", f"section{i}")), length_m=float(s["length_m"]),
                        outer_diameter_m=float(s["outer_diameter_m"]),
                        inner_diameter_m=float(s.get("inner_diameter_m", 0.0)),
                        elements=int(s["elements"]))
                for i, s in enumerate(data["sections"]))
        except KeyError as exc:
            raise ConfigError(f"section field missing: {exc.args[0]}") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad section entry: {exc}") from None
        mat = data.get("material", {}) or {}
        damp = data.get("damping", {}) or {}
        td = data.get("top_drive", {}) or {}
        try:
            return cls(
                sections=sections,
                material=Material(**{k: float(v) for k, v in mat.items()}),
                damping_ratios=tuple(float(z) for z in damp.get("ratios", (0.095, 0.03, 0.03))),
                default_damping_ratio=float(damp.get("default_ratio", 0.02)),
                rom_modes=int(data.get("rom_modes", 10)),
                top_drive=TopDriveConfig(**{k: float(v) for k, v in td.items()}),
            )
        except TypeError as exc:  # unknown keyword in material/top_drive
            raise ConfigError(str(exc)) from None


def config_dir() -> Path:
    """The package's ``config/`` directory: source checkout, or ``<prefix>/share/drillsim_ros``.

    Both ``pip install .`` (prefix = the venv) and ``colcon build`` (prefix =
    ``install/drillsim_ros``) install the files under ``<prefix>/share/drillsim_ros/config``,
    five levels above this module.
    """
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / "config"]
    if len(here.parents) > 5:
        candidates.append(here.parents[5] / "share" / "drillsim_ros" / "config")
    candidates.append(Path(sys.prefix) / "share" / "drillsim_ros" / "config")
    for c in candidates:
        if (c / "paper_string.yaml").exists():
            return c
    raise ConfigError("drillsim_ros config directory not found (looked in "
                      + ", ".join(str(c) for c in candidates) + ")")


def default_config_path() -> Path:
    """Path of the paper's string, ``config/paper_string.yaml``."""
    return config_dir() / "paper_string.yaml"


def load_string_config(path: str | Path | None = None) -> StringConfig:
    """Load a :class:`StringConfig` from YAML; ``None`` loads the paper's string."""
    p = Path(path) if path else default_config_path()
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read string config {p}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: invalid YAML: {exc}") from None
    return StringConfig.from_mapping(data)


def paper_string() -> StringConfig:
    """The paper's string (Sec. 4) built in code, independent of any file."""
    return StringConfig(sections=(
        Section("drill_pipe", 4733.60, 0.140, 0.119, 50),
        Section("bha", 466.45, 0.1607, 0.0727, 50),
    ))
