"""Open-loop runs of the plant (the servos commanded directly, no firmware) and their comparison with the
paper's figures: the calibration procedure behind `crankfish model calibrate`.

Procedure (reproducible): start from the prototype values of docs/plant_model.md §4; run symmetric 1 Hz
and asymmetric theta2 = -90 deg at 1 Hz; compare every figure with docs/design.md §4 at its tolerance; adjust
the parameters whose provenance is 'calibrated' in params.json (L1/L2 trade turning radius against rate,
d sets the tail bend, beta_head the head's lateral added mass) over a small grid (`--sweep`), keeping the
set whose worst figure uses the smallest share of its tolerance.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from firmware_py.params import TABLE as FIRMWARE_PARAMS
from hil_sim import paper
from hil_sim.params import SimParams
from hil_sim.plant import metrics
from hil_sim.plant.kinematics import Mechanism
from hil_sim.plant.swimmer import FishPlant, SwimmerParams, SwimmerTables
from hil_sim.plant.tail import param_values
from hil_sim.servo_bus import ServoBus
from hil_sim.xc430 import PULSES_PER_REV, RADPS_PER_VEL_LSB
from protocol import units

CONTROL_PERIOD_S = 0.01  # the firmware's cycle
PHASE_KP = next(p[2] for p in FIRMWARE_PARAMS if p[0] == "PHASE_KP")  # the firmware's default


def goal_velocity_lsb(freq_hz: float) -> int:
    """Goal Velocity for a tail-beat frequency: one motor turn per beat."""
    return units.velocity_lsb(freq_hz)


def goal_position_pulses(theta_rad: float) -> int:
    return units.si_to_register("GOAL_POSITION", theta_rad) % PULSES_PER_REV


def make_plant(mech: Mechanism | None = None, swimmer: dict | None = None, sim: SimParams | None = None,
               tables: SwimmerTables | None = None) -> tuple[FishPlant, ServoBus]:
    bus = ServoBus((1, 2), sim or SimParams())
    tables = tables or SwimmerTables(SwimmerParams(dict(swimmer or {})))
    plant = FishPlant(bus.servos, mech=mech or Mechanism(**param_values("mechanism")), tables=tables)
    bus.physics = plant
    return plant, bus


def command(bus: ServoBus, mode: str, freq_hz: float, theta2_rad: float = 0.0) -> None:
    """Set the servos as the firmware would: velocity mode for the spinning motor(s), position for motor 2
    in asymmetric mode; torque on."""
    s1, s2 = bus.servos
    for servo, velocity in ((s1, True), (s2, mode == "symmetric")):
        servo.table.set("TORQUE_ENABLE", 0)
        servo.table.set("OPERATING_MODE", 1 if velocity else 3)
        servo.table.set("TORQUE_ENABLE", 1)
        if velocity:
            servo.table.set("GOAL_VELOCITY", goal_velocity_lsb(freq_hz))
        else:
            servo.table.set("GOAL_POSITION", goal_position_pulses(theta2_rad))


def run(mode: str, duration_s: float, freq_hz: float = 1.0, theta2_rad: float = -math.pi / 2, dt_s: float = 0.001,
        phase_lock: bool = True, **plant_kw) -> dict[str, np.ndarray]:
    """The plant alone, driven as the firmware drives it: in symmetric mode motor 2's Goal Velocity is corrected
    every 10 ms by PHASE_KP x (theta1 - theta2), as firmware_py/modes.py does (two free-running velocity loops
    under unequal loads slip out of phase, and the fish turns); phase_lock=False lets them run free."""
    plant, bus = make_plant(**plant_kw)
    command(bus, mode, freq_hz, theta2_rad)
    steps = int(round(duration_s / dt_s))
    if mode != "symmetric" or not phase_lock:
        plant.advance(steps, dt_s, 0.0)
        return plant.truth()
    s1, s2 = bus.servos
    goal1 = goal_velocity_lsb(freq_hz)
    per_cycle = max(1, int(round(CONTROL_PERIOD_S / dt_s)))
    now, done = 0.0, 0
    while done < steps:
        n = min(per_cycle, steps - done)
        now = plant.advance(n, dt_s, now)
        done += n
        error = (s1.present_position() - s2.present_position()) * 2 * math.pi / PULSES_PER_REV
        error = (error + math.pi) % (2 * math.pi) - math.pi
        s2.table.set("GOAL_VELOCITY", int(round(goal1 + PHASE_KP * error / RADPS_PER_VEL_LSB)))
    return plant.truth()


@dataclass
class Figure:
    name: str
    key: str
    paper: float
    plant: float
    tolerance: float  # relative

    @property
    def diff(self) -> float:
        return self.plant / self.paper - 1.0

    @property
    def ok(self) -> bool:
        return abs(self.diff) <= self.tolerance


def symmetric_figures(truth: dict[str, np.ndarray], freq_hz: float = 1.0) -> dict[str, float]:
    end = metrics.window(truth, 0.0, 11.0)
    return {**metrics.forward_figures(metrics.window(truth, 5.0, 11.0), freq_hz),
            "distance_11s_m": float(math.hypot(end["x"][-1], end["y"][-1]))}


def turning_figures(truth: dict[str, np.ndarray]) -> dict[str, float]:
    return metrics.turning_figures(metrics.window(truth, 8.0, 22.0))


def paper_comparison(**plant_kw) -> tuple[list[Figure], dict, dict]:
    """Every paper figure the open-loop plant can be compared with (docs/design.md §4 tolerances)."""
    sym = symmetric_figures(run("symmetric", 11.0, **plant_kw))
    turn = turning_figures(run("asymmetric", 22.0, **plant_kw))
    measured = {"forward": sym, "turn": turn}
    figures = [Figure(f.label, f.key, f.value, measured[f.experiment][f.key], f.tolerance)
               for f in paper.FIGURES if f.experiment in measured]
    return figures, sym, turn


def worst_share(figures: list[Figure]) -> float:
    """The largest |diff| / tolerance: below 1 means every figure is inside its tolerance."""
    return max(abs(f.diff) / f.tolerance for f in figures)


SWEEP = {"L1_m": (0.018, 0.025, 0.030), "d_m": (0.0088, 0.009), "beta_head": (1.0, 1.3)}


def sweep() -> list[tuple[float, dict]]:
    """The calibration grid (SWEEP), best first."""
    base = param_values("mechanism")
    results = []
    for l1, d, beta_head in itertools.product(*SWEEP.values()):
        mech = Mechanism(**{**base, "L1_m": l1, "L2_m": 0.090 - l1, "d_m": d})
        figures, _, _ = paper_comparison(mech=mech, swimmer={"beta_head": beta_head})
        results.append((worst_share(figures), {"L1_m": l1, "L2_m": round(0.090 - l1, 4), "d_m": d,
                                               "beta_head": beta_head}))
    return sorted(results, key=lambda item: item[0])
