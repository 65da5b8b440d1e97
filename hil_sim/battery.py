"""A 3S LiPo pack (1800 mAh in the paper, about 50 minutes of swimming): open-circuit voltage from the state
of charge, internal resistance, and a settable extra sag; the servos report its terminal voltage."""

from __future__ import annotations

import bisect

from hil_sim.params import SimParams

# resting voltage of one LiPo cell against state of charge (typical discharge curve)
_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
_CELL_V = (3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.86, 3.92, 4.00, 4.10, 4.20)
CELLS = 3


def open_circuit_voltage(soc: float) -> float:
    """Pack voltage at rest for a state of charge in [0, 1]."""
    soc = min(max(soc, 0.0), 1.0)
    k = min(bisect.bisect_right(_SOC, soc), len(_SOC) - 1)
    s0, s1 = _SOC[k - 1], _SOC[k]
    v0, v1 = _CELL_V[k - 1], _CELL_V[k]
    return CELLS * (v0 + (v1 - v0) * (soc - s0) / (s1 - s0))


class Battery:
    def __init__(self, params: SimParams | None = None):
        self.params = params or SimParams()
        self.soc = float(self.params["SIM_BATT_SOC"])
        self.current_a = 0.0
        self.voltage_v = 0.0  # terminal voltage under the present load, updated by step()
        self._load()
        self.params.observe(self._changed)

    def _load(self) -> None:
        p = self.params
        self.r_ohm = p["SIM_BATT_R_OHM"]
        self.sag_v = p["SIM_BATT_SAG_V"]
        self.base_a = p["SIM_BATT_BASE_A"]
        self.capacity_as = p["SIM_BATT_CAPACITY_MAH"] * 3.6
        self._update_voltage()

    def _changed(self, name: str, value: float) -> None:
        if name == "SIM_BATT_SOC":
            self.soc = float(value)
        if name.startswith("SIM_BATT_"):
            self._load()

    def _update_voltage(self) -> None:
        v = open_circuit_voltage(self.soc) - self.current_a * self.r_ohm - self.sag_v
        self.voltage_v = max(0.0, v)

    def step(self, load_current_a: float, dt_s: float) -> None:
        """Draw the servos' current plus the electronics' for dt_s."""
        self.current_a = load_current_a + self.base_a
        self.soc = max(0.0, self.soc - self.current_a * dt_s / self.capacity_as)
        self._update_voltage()
