"""Declaring a node's ROS parameters from one table of specs (descriptors with units and ranges).

    SPECS = {"rate_hz": Spec(100.0, "publishing rate [Hz]", 1.0, 2000.0)}
    values = declare_all(node, SPECS)          # ValueError with a readable message on a bad value
    print(usage(SPECS))                        # the --help listing

Ranges go into the descriptor (rclpy enforces them on every set); ``choices`` are listed in the
descriptor and checked by :func:`check_choices`. ``-p x:=0`` (an integer) is accepted for a float
parameter. Imports rclpy only inside the functions that need it, so ``usage`` stays cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Spec", "check_choices", "declare_all", "explicit_overrides", "usage"]


@dataclass(frozen=True)
class Spec:
    """One parameter: default (its type is the parameter's type), description with units,
    inclusive range ``[lo, hi]`` (numbers), ``read_only``, allowed string ``choices``."""

    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()


def usage(specs: dict[str, Spec]) -> str:
    """One entry per parameter: name, default, range or choices, read-only flag, description."""
    lines = []
    for name, p in specs.items():
        rng = f" [{p.lo:g}, {p.hi:g}]" if p.lo is not None else ""
        ch = f" {{{'|'.join(p.choices)}}}" if p.choices else ""
        ro = " (read-only)" if p.read_only else ""
        lines.append(f"  {name:26s} default {p.default!r}{rng}{ch}{ro}\n      {p.description}")
    return "\n".join(lines)


def explicit_overrides(node) -> set[str]:
    """Names given on the command line or in a params file (they win over any other default)."""
    ov = getattr(node, "_parameter_overrides", None)
    return set(ov) if isinstance(ov, dict) else set()


def _coerce(node, name: str, default: Any) -> None:
    """Accept ``-p real_time_factor:=0`` (an integer) for a float parameter."""
    from rclpy.parameter import Parameter

    ov = getattr(node, "_parameter_overrides", None)
    ov = ov.get(name) if isinstance(ov, dict) else None
    if ov is not None and isinstance(default, float) and ov.type_ == Parameter.Type.INTEGER:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(ov.value))


def declare_all(node, specs: dict[str, Spec], defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Declare every spec (``defaults`` replace spec defaults, e.g. from a scenario); returns the
    values in force. Raises ValueError naming the parameter (wrong type, out of range, bad choice)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    defaults = defaults or {}
    out: dict[str, Any] = {}
    for name, p in specs.items():
        default = defaults.get(name, p.default)
        if isinstance(p.default, float) and isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        if type(default) is not type(p.default):
            raise ValueError(f"parameter {name}: expected a {type(p.default).__name__}, got {default!r}")
        d = ParameterDescriptor(name=name, description=p.description, read_only=p.read_only)
        if p.lo is not None and isinstance(p.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi),
                                                         step=0.0)]
        elif p.lo is not None and isinstance(p.default, int) and not isinstance(p.default, bool):
            d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=1)]
        if p.choices:
            d.additional_constraints = "one of: " + ", ".join(p.choices)
        _coerce(node, name, p.default)
        try:
            out[name] = node.declare_parameter(name, default, d).value
        except Exception as exc:  # InvalidParameterTypeException / InvalidParameterValueException
            hint = " (write floats with a decimal point, e.g. 0.0)" \
                if isinstance(p.default, float) and "type" in str(exc) else ""
            raise ValueError(f"parameter {name}: {exc}{hint}") from None
    check_choices(specs, out)
    return out


def check_choices(specs: dict[str, Spec], values: dict[str, Any]) -> None:
    """ValueError if a string parameter is not one of its choices."""
    for name, v in values.items():
        p = specs.get(name)
        if p is not None and p.choices and v not in p.choices:
            raise ValueError(f"parameter {name} must be one of {list(p.choices)}, got {v!r}")
