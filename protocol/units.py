"""Every change of unit on the host, in one place, from the specs: fishlink's integer fields (their `unit`, and
`units` in fishlink.json: mrad, mHz, milli-units...) against SI, the servo's registers (`unit`/`scale` of each
control-table item in dynamixel2.json) against SI, and the limits the fish accepts (fishlink.json `limits`).

    units.to_wire("COMMAND", "freq_mhz", 1.25)   -> 1250 (ValueError naming COMMAND.freq_mhz if it cannot be)
    units.to_si("TELEMETRY", "heading_mrad", -1710) -> -1.71
    units.check_limit("freq_hz", 3.0)              -> ValueError: freq_hz 3.0 is not in (0, 1.7]
    units.register_to_si("PRESENT_VELOCITY", 262)  -> 6.28... rad/s
"""

from __future__ import annotations

import math
from typing import Any

from protocol import FIELD_TYPES, dynamixel2_spec, fishlink_spec

_LINK = fishlink_spec()
_DXL = dynamixel2_spec()
UNITS: dict[str, dict[str, Any]] = _LINK["units"]
SUFFIXES: dict[str, str] = _LINK["suffixes"]
LIMITS: dict[str, dict[str, Any]] = {k: v for k, v in _LINK["limits"].items() if k != "doc"}
PULSES_PER_REV: int = _DXL["motor"]["pulses_per_rev"]
# what a register unit is in SI, per unit of the control table (rev/min and pulses become rad/s and rad)
_REGISTER_SI = {"rpm": ("rad/s", 2 * math.pi / 60), "pulse": ("rad", 2 * math.pi / PULSES_PER_REV),
                "V": ("V", 1.0), "%": ("", 0.01), "ms": ("s", 0.001), "us": ("s", 1e-6)}


def _field(message: str, name: str) -> dict[str, Any]:
    try:
        fields = _LINK["by_name"][message]["field_list"]
    except KeyError:
        raise ValueError(f"message: unknown message {message!r}") from None
    for f in fields:
        if f["name"] == name:
            return f
    raise ValueError(f"{message}.{name}: unknown field")


def scale(message: str, name: str) -> float:
    """SI per wire unit of a field (0.001 for `_mrad`); ValueError for a field without a unit."""
    f = _field(message, name)
    if f["unit"] not in UNITS:
        raise ValueError(f"{message}.{name}: has no physical unit ({f['unit'] or 'none'})")
    return UNITS[f["unit"]]["scale"]


def to_wire(message: str, name: str, value: float) -> int:
    """An SI value as the integer field carries it (rounded half away from zero); ValueError naming the field
    for a value that is not a finite number or does not fit the field's type."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{message}.{name}: {value!r} is not a number")
    if not math.isfinite(value):
        raise ValueError(f"{message}.{name}: {value} is not a finite number")
    x = value / scale(message, name)
    raw = int(x + 0.5) if x >= 0 else -int(-x + 0.5)
    size, signed, _ = FIELD_TYPES[_field(message, name)["base"]]
    lo, hi = (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1) if signed else (0, (1 << (8 * size)) - 1)
    if not lo <= raw <= hi:
        raise ValueError(f"{message}.{name}: {value:g} is out of the field's range")
    return raw


def to_si(message: str, name: str, raw: int) -> float:
    return raw * scale(message, name)


def _steps(x: float, resolution: float) -> int:
    v = x / resolution
    return int(v + 0.5) if v >= 0 else -int(-v + 0.5)


def check_limit(name: str, value: float, what: str | None = None, resolution: float = 0.001) -> float:
    """`value` if it is within the spec's limit `name` (freq_hz, theta2_rad) at the resolution it travels in
    (milli-units: -1.571 rad is -1571 mrad, the limit 1.5708 too), else ValueError naming `what`."""
    limit = LIMITS[name]
    label = what or name
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{label}: {value!r} is not a finite number")
    v, lo, hi = (_steps(x, resolution) for x in (value, limit["min"], limit["max"]))
    low_ok = v > lo if limit.get("min_exclusive") else v >= lo
    if not low_ok or v > hi:
        opening = "(" if limit.get("min_exclusive") else "["
        raise ValueError(f"{label}: {value:g} is not in {opening}{limit['min']:g}, {limit['max']:g}]")
    return float(value)


def register_scale(item: str) -> tuple[float, str]:
    """(SI per register unit, SI unit) of a control-table item (Present Velocity: 0.0239.. rad/s)."""
    spec = _DXL["items"][item]
    unit, factor = _REGISTER_SI.get(spec["unit"], (spec["unit"], 1.0))
    return spec["scale"] * factor, unit


def register_to_si(item: str, raw: float) -> float:
    return raw * register_scale(item)[0]


def si_to_register(item: str, value: float) -> int:
    return int(round(value / register_scale(item)[0]))


def velocity_lsb(freq_hz: float) -> int:
    """Goal Velocity that turns a motor once per beat at freq_hz (the crank-slider: one turn, one beat)."""
    return si_to_register("GOAL_VELOCITY", 2 * math.pi * freq_hz)
