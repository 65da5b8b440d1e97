"""A 3S LiPo pack (1800 mAh in the paper, about 50 minutes of swimming): open-circuit voltage from the state
of charge, internal resistance, and a settable extra sag; the servos report its terminal voltage. It feeds the
two servos, the MCU board (SIM_BATT_BASE_A) and the onboard computer (the paper's Khadas VIM4, SIM_BATT_PC_W:
a constant-power load behind a DC-DC converter of SIM_BATT_DCDC_EFF, so it draws more current as the pack
sags)."""

from __future__ import annotations

import numpy as np

from hil_sim.jit import njit, slot
from hil_sim.params import SimParams

# resting voltage of one LiPo cell against state of charge (typical discharge curve)
_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
_CELL_V = (3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.86, 3.92, 4.00, 4.10, 4.20)
CELLS = 3
# the pack's state and settings as float arrays (the compiled plant steps the battery with the servos)
B_SOC, B_CURRENT_A, B_VOLTAGE_V = range(3)
B_R_OHM, B_SAG_V, B_BASE_A, B_CAPACITY_AS, B_PC_W, B_DCDC_EFF = range(6)


@njit
def open_circuit_voltage(soc):
    """Pack voltage at rest for a state of charge in [0, 1]."""
    soc = min(max(soc, 0.0), 1.0)
    k = 1
    while k < len(_SOC) - 1 and _SOC[k] <= soc:
        k += 1
    s0, s1 = _SOC[k - 1], _SOC[k]
    v0, v1 = _CELL_V[k - 1], _CELL_V[k]
    return CELLS * (v0 + (v1 - v0) * (soc - s0) / (s1 - s0))


@njit
def battery_voltage(state, settings):
    """Terminal voltage under the present current, with the settable extra sag."""
    v = open_circuit_voltage(state[B_SOC]) - state[B_CURRENT_A] * settings[B_R_OHM] - settings[B_SAG_V]
    state[B_VOLTAGE_V] = max(0.0, v)


@njit
def battery_step(state, settings, load_current_a, dt_s):
    """Draw the servos' current plus the electronics' for dt_s."""
    current = load_current_a + settings[B_BASE_A]
    if settings[B_PC_W] > 0.0:  # constant power: at the last step's terminal voltage (never below 6 V)
        current += settings[B_PC_W] / (max(state[B_VOLTAGE_V], 6.0) * settings[B_DCDC_EFF])
    state[B_CURRENT_A] = current
    state[B_SOC] = max(0.0, state[B_SOC] - current * dt_s / settings[B_CAPACITY_AS])
    battery_voltage(state, settings)


class Battery:
    def __init__(self, params: SimParams | None = None):
        self.params = params or SimParams()
        self.state = np.zeros(3)
        self.settings = np.zeros(6)
        self.soc = float(self.params["SIM_BATT_SOC"])
        self._load()
        self.params.observe(self._changed)

    soc = slot("state", B_SOC, "state of charge, 0..1")
    current_a = slot("state", B_CURRENT_A, "load current of the last step (A)")
    voltage_v = slot("state", B_VOLTAGE_V, "terminal voltage under that load (V)")

    def _load(self) -> None:
        p = self.params
        self.settings[:] = (p["SIM_BATT_R_OHM"], p["SIM_BATT_SAG_V"], p["SIM_BATT_BASE_A"],
                            p["SIM_BATT_CAPACITY_MAH"] * 3.6, p["SIM_BATT_PC_W"], p["SIM_BATT_DCDC_EFF"])
        battery_voltage(self.state, self.settings)

    def _changed(self, name: str, value: float) -> None:
        if name == "SIM_BATT_SOC":
            self.soc = float(value)
        if name.startswith("SIM_BATT_"):
            self._load()

    def step(self, load_current_a: float, dt_s: float) -> None:
        """Draw the servos' current plus the electronics' for dt_s."""
        battery_step(self.state, self.settings, float(load_current_a), float(dt_s))
