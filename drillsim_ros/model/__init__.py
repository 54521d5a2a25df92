"""Physics core: FE string, modal ROM, bit/rock laws, the stepping kernel (numpy/scipy + compiled C)."""

from .analysis import severity, stick_slip_frequency
from .config import StringConfig, load_string_config, paper_string
from .laws import FlexibleLaw, HystereticLaw, ReversibleLaw, make_law
from .rom import ReducedOrderModel, build_rom
from .simulator import DT_PAPER_S, Simulator, Trace
from .units import rad_s_to_rpm, rpm_to_rad_s

__all__ = ["DT_PAPER_S", "FlexibleLaw", "HystereticLaw", "ReducedOrderModel", "ReversibleLaw",
           "Simulator", "StringConfig", "Trace", "build_rom", "load_string_config", "make_law",
           "paper_string", "rad_s_to_rpm", "rpm_to_rad_s", "severity", "stick_slip_frequency"]
