"""The paper's measured quantities, computed from ground truth (FishPlant.truth() columns).

Definitions (docs/plant_model.md §7.7, where the paper is silent): speed is the head's path length over
time in a window of whole tail beats; the tail amplitude is the peak-to-peak lateral excursion of the
trailing edge in the world frame, across the mean path; St = f A / U; the oscillatory yaw rate is the peak
|r - mean r|; the turning radius comes from a least-squares circle through the head's path; the turning
rate is the mean yaw rate.
"""

from __future__ import annotations

import math

import numpy as np


def window(truth: dict[str, np.ndarray], t0: float, t1: float) -> dict[str, np.ndarray]:
    k = (truth["t"] >= t0) & (truth["t"] <= t1)
    return {name: col[k] for name, col in truth.items()}


def path_speed_mps(w: dict[str, np.ndarray]) -> float:
    dist = float(np.sum(np.hypot(np.diff(w["x"]), np.diff(w["y"]))))
    return dist / float(w["t"][-1] - w["t"][0])


def tail_pp_amplitude_m(w: dict[str, np.ndarray], freq_hz: float) -> float:
    """Peak-to-peak lateral TE excursion about the head's one-period moving-average path."""
    t = w["t"]
    dt = float(t[1] - t[0])
    n = max(1, int(round(1.0 / (freq_hz * dt))))
    kernel = np.ones(n) / n
    mx = np.convolve(w["x"], kernel, mode="same")
    my = np.convolve(w["y"], kernel, mode="same")
    hx, hy = np.gradient(mx), np.gradient(my)
    norm = np.hypot(hx, hy) + 1e-12
    lateral = (w["tip_x"] - mx) * (-hy / norm) + (w["tip_y"] - my) * (hx / norm)
    lateral = lateral[n : len(lateral) - n]
    cycles = len(lateral) // n
    amps = [np.ptp(lateral[c * n : (c + 1) * n]) for c in range(cycles)]
    return float(np.mean(amps))


def yaw_rate_amplitude_radps(w: dict[str, np.ndarray]) -> float:
    r = w["r"]
    return float(np.max(np.abs(r - np.mean(r))))


def turn_rate_dps(w: dict[str, np.ndarray]) -> float:
    return math.degrees(float(w["psi"][-1] - w["psi"][0]) / float(w["t"][-1] - w["t"][0]))


def drift_rate_dps(w: dict[str, np.ndarray]) -> float:
    """The mean turn rate of (nearly) straight swimming: the least-squares slope of the heading, as its end
    points carry the yaw oscillation (+-20 deg at 1 Hz: several deg/s over a few seconds)."""
    return math.degrees(float(np.polyfit(w["t"], w["psi"], 1)[0]))


def turn_radius_m(w: dict[str, np.ndarray]) -> float:
    """Kasa least-squares circle through the head positions."""
    x, y = w["x"], w["y"]
    a = np.column_stack([x, y, np.ones_like(x)])
    rhs = x * x + y * y
    sol, *_ = np.linalg.lstsq(a, rhs, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(math.sqrt(sol[2] + cx * cx + cy * cy))


def peak_loads_nm(w: dict[str, np.ndarray]) -> tuple[float, float]:
    return float(np.max(np.abs(w["tau1"]))), float(np.max(np.abs(w["tau2"])))


def beat_frequency_hz(w: dict[str, np.ndarray]) -> float:
    """The tail-beat frequency the tail really had: motor 1's revolutions over the window (one beat a turn)."""
    turns = abs(float(np.unwrap(w["theta1"])[-1] - np.unwrap(w["theta1"])[0])) / (2 * math.pi)
    return turns / float(w["t"][-1] - w["t"][0])


def forward_figures(w: dict[str, np.ndarray], freq_hz: float) -> dict[str, float]:
    """The paper's straight-swimming figures over a window of steady swimming; the Strouhal number from the
    measured tail-beat frequency (the commanded `freq_hz` is reported beside it)."""
    speed = path_speed_mps(w)
    beat = beat_frequency_hz(w)
    amp = tail_pp_amplitude_m(w, beat)
    l1, l2 = peak_loads_nm(w)
    return {"mean_speed_mps": speed, "tail_pp_amplitude_m": amp, "strouhal": beat * amp / speed,
            "beat_freq_hz": beat, "freq_cmd_hz": freq_hz,
            "yaw_rate_amplitude_radps": yaw_rate_amplitude_radps(w), "peak_load_nm_motor1": l1,
            "peak_load_nm_motor2": l2, "straight_drift_dps": drift_rate_dps(w)}


def turning_figures(w: dict[str, np.ndarray]) -> dict[str, float]:
    """The paper's turning figures over a window of steady circling."""
    rate = turn_rate_dps(w)
    l1, l2 = peak_loads_nm(w)
    return {"turn_radius_m": turn_radius_m(w), "turn_rate_dps": abs(rate), "circle_time_s": 360 / abs(rate),
            "yaw_rate_amplitude_radps": yaw_rate_amplitude_radps(w), "speed_on_circle_mps": path_speed_mps(w),
            "peak_load_nm_motor1": l1, "peak_load_nm_motor2": l2, "turn_direction": math.copysign(1.0, rate)}
