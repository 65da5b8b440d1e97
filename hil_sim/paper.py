"""The paper's figures and docs/design.md §4 tolerances: one table for the calibration, the demo and the tests."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PaperFigure:
    key: str  # metric key (the `sim run --json` names)
    experiment: str
    label: str
    value: float
    tolerance: float  # relative; 0 = reported only


FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure("mean_speed_mps", "forward", "symmetric 1 Hz: mean forward speed (m/s)", 0.32, 0.15),
    PaperFigure("tail_pp_amplitude_m", "forward", "symmetric: tail peak-to-peak amplitude (m)", 0.25, 0.15),
    PaperFigure("strouhal", "forward", "symmetric: Strouhal number", 0.78, 0.15),
    PaperFigure("yaw_rate_amplitude_radps", "forward", "symmetric: oscillatory yaw rate (rad/s)", 2.24, 0.30),
    PaperFigure("peak_load_nm_motor1", "forward", "peak motor load, motor 1 (N m)", 0.92, 0.20),
    PaperFigure("peak_load_nm_motor2", "forward", "peak motor load, motor 2 (N m)", 0.51, 0.20),
    PaperFigure("turn_radius_m", "turn", "asymmetric -90 deg: turning radius (m)", 0.56, 0.20),
    PaperFigure("turn_rate_dps", "turn", "asymmetric: turning rate (deg/s)", 25.7, 0.30),
    PaperFigure("circle_time_s", "turn", "asymmetric: time per circle (s)", 14.0, 0.30),
    PaperFigure("yaw_rate_amplitude_radps", "turn", "asymmetric: oscillatory yaw rate (rad/s)", 1.65, 0.30),
    PaperFigure("response_time_s", "heading", "heading P to -1.71 rad: response time (s)", 8.3, 0.30),
    PaperFigure("rotation_speed_dps", "heading", "heading P: rotation speed (deg/s)", 21.0, 0.30),
    # target - mean heading: -1.71 - (-1.56)
    PaperFigure("steady_state_error_rad", "heading", "heading P: steady-state error, target - mean (rad)", -0.15, 0.0),
)


def for_experiment(experiment: str) -> list[PaperFigure]:
    return [f for f in FIGURES if f.experiment == experiment]
