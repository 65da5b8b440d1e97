"""Figures: the demo's plots from scenario results, and the paper's required-torque figure from the model.
matplotlib with the Agg backend (no screen needed)."""

from __future__ import annotations

import math
from pathlib import Path

from hil_sim import scenario


def scenario_plots(results: dict, out: Path) -> list[Path]:
    """The demo's figures from scenario results (hil_sim.scenario.Result by experiment name): trajectories,
    heading against reference and truth, tail angle and loads. Returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(6, 6))
    for name, r in results.items():
        ax.plot(r.truth["x"], r.truth["y"], label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Trajectories (head CoM, ground truth)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    paths.append(out / "trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    if "heading" in results:
        r = results["heading"]
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(r.truth["t"], r.truth["psi"], label="ground truth yaw", lw=0.8)
        ts = [t for t, _ in r.telemetry]
        ax.plot(ts, [m.heading_mrad / 1000 for _, m in r.telemetry], ".", ms=2, label="IMU heading (telemetry)")
        ax.plot([s.time_ms / 1000 for _, s in r.samples], [s.heading_mrad / 1000 for _, s in r.samples], "o", ms=3,
                label="sample at theta1 = 0")
        target = scenario.load("heading")["steps"][0]["target_rad"]
        ax.axhline(target, color="k", ls="--", label="reference")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("heading (rad, CCW)")
        ax.set_title("Heading control (P, kp = 2)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(out / "heading.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    if "forward" in results:
        r = results["forward"]
        k = (r.truth["t"] > 8) & (r.truth["t"] < 11)
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        a1.plot(r.truth["t"][k], r.truth["theta_a"][k])
        a1.set_ylabel("tail angle theta_a (rad)")
        a1.grid(True, alpha=0.3)
        a2.plot(r.truth["t"][k], r.truth["tau1"][k], label="motor 1")
        a2.plot(r.truth["t"][k], r.truth["tau2"][k], label="motor 2")
        a2.set_ylabel("motor load (N m)")
        a2.set_xlabel("t (s)")
        a2.grid(True, alpha=0.3)
        a2.legend()
        fig.suptitle("Forward swimming, symmetric 1 Hz")
        paths.append(out / "tail_and_loads.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def torque_plot(freq_hz: float, theta2_rad: float, variant: str, path: str | Path) -> None:
    """The paper's required-motor-torque figure, both modes, for the tail model `variant`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil_sim.plant.tail import estimate_torque  # the plant (and numba) for this plot only, not with the CLI

    fig, ax = plt.subplots(figsize=(7, 4))
    for mode, style in (("symmetric", "-"), ("asymmetric", "--")):
        est = estimate_torque(mode, freq_hz, theta2_rad, variant)
        deg = [math.degrees(x) for x in est.theta1_rad]
        label = mode if mode == "symmetric" else f"asymmetric, theta2 = {math.degrees(theta2_rad):g} deg"
        ax.plot(deg, est.tau1_nm, "C0" + style, label=f"motor 1, {label}")
        ax.plot(deg, est.tau2_nm, "C1" + style, label=f"motor 2, {label}")
    ax.set_xlabel("motor 1 angle (deg)")
    ax.set_ylabel("required torque (N m)")
    ax.set_title(f"Required motor torque at {freq_hz:g} Hz (tail model '{variant}')")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
