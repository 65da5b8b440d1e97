"""Scenarios (data files in hil_sim/scenarios/) run through the whole stack in lockstep: the host SDK's Fish
calls, the firmware under the MicroPython unix port (or CPython), the device emulators and the plant;
metrics from ground truth.

A scenario file: `name`, `doc`, `kind` (forward, turn, heading, fault), `duration_s`, `window_s` (where the
metrics are taken), `steps` (at `at_s`, a Fish call: SWIM freq_hz, TURN theta2_rad freq_hz, HOLD_HEADING
target_rad freq_hz, STOP, CLEAR_FAULT), optional `firmware_params` (set with fish.params.set before the first
step), `faults_at` (SIM_* parameters changed at `at_s`), `initial_pose` [x_m, y_m, psi_rad], `host_heartbeat`
(false: the host goes silent) and, for faults, the expected `cause`.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from hil_sim import paper
from hil_sim.plant import metrics


def names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("hil_sim.scenarios").iterdir() if p.name.endswith(".json"))


def load(name: str) -> dict:
    if name not in names():
        raise ValueError(f"scenario: {name!r} is not one of {', '.join(names())}")
    return json.loads(resources.files("hil_sim.scenarios").joinpath(f"{name}.json").read_text())


@dataclass
class Result:
    name: str
    metrics: dict
    truth: dict
    telemetry: list = field(default_factory=list)
    samples: list = field(default_factory=list)
    acks: list = field(default_factory=list)
    status: list = field(default_factory=list)
    frames: list = field(default_factory=list)  # every frame from the fish: (sim time, message)

    def comparison(self) -> list[tuple[paper.PaperFigure, float]]:
        return [(f, self.metrics[f.key]) for f in paper.for_experiment(self.name) if f.key in self.metrics]


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="same")


def heading_figures(truth: dict, t_cmd: float, target: float, window: tuple[float, float]) -> dict:
    t, psi = truth["t"], truth["psi"]
    avg = _moving_average(psi, 1000)  # one tail beat at 1 Hz: the recoil wobble removed
    k0 = int(np.searchsorted(t, t_cmd))
    psi0 = float(np.mean(psi[max(0, k0 - 1000) : k0])) if k0 > 0 else float(psi[0])
    step = (target - psi0 + math.pi) % (2 * math.pi) - math.pi  # the short way, as the controller turns
    progress = (avg - psi0) / step
    after = t > t_cmd + 0.5
    reached10, reached90 = progress[after] >= 0.1, progress[after] >= 0.9
    if not reached90.any():
        nan = float("nan")
        return {"response_time_s": nan, "rotation_speed_dps": nan, "steady_state_error_rad": nan,
                "heading_step_rad": step}
    t10 = float(t[after][np.argmax(reached10)])
    t90 = float(t[after][np.argmax(reached90)])
    w = metrics.window(truth, *window)
    error = (target - float(np.mean(w["psi"])) + math.pi) % (2 * math.pi) - math.pi
    return {"response_time_s": t90 - t_cmd, "rotation_speed_dps": math.degrees(0.8 * abs(step) / max(t90 - t10, 1e-3)),
            "steady_state_error_rad": error, "heading_step_rad": step}


def fault_figures(result: Result, spec: dict) -> dict:
    """When the failsafe came, whether the cause was reported and the safe state reached and held."""
    from host_sdk import fishlink

    bit = fishlink.ENUMS["FAULT"][spec["cause"]]
    failsafe = fishlink.ENUMS["MODE"]["FAILSAFE"]
    entered = [t for t, msg in result.telemetry if msg.mode == failsafe]
    t_fault = spec["faults_at"][0]["at_s"] if spec.get("faults_at") else spec["steps"][0]["at_s"]
    out = {"cause": spec["cause"], "failsafe_after_s": (entered[0] - t_fault) if entered else float("nan"),
           "cause_reported": bool(entered) and all(msg.fault_flags & bit for t, msg in result.telemetry
                                                   if t >= entered[0] + 0.2)}
    if entered:
        w = metrics.window(result.truth, entered[0] + 1.5, result.truth["t"][-1])
        out["propulsion_stopped"] = bool(np.max(np.abs(w["omega1"])) < 0.5)
        out["motor2_neutral"] = bool(np.max(np.abs((w["theta2"] + math.pi) % (2 * math.pi) - math.pi)) < 0.1)
        out["held_until_end"] = all(msg.mode == failsafe for t, msg in result.telemetry if t >= entered[0])
    return out


def _call(fish, step: dict) -> None:
    """One scenario step as the SDK call a user would make."""
    command = step["command"]
    if command == "SWIM":
        fish.swim(step["freq_hz"])
    elif command == "TURN":
        fish.turn(step["theta2_rad"], step["freq_hz"])
    elif command == "HOLD_HEADING":
        fish.hold_heading(step["target_rad"], step["freq_hz"])
    elif command == "STOP":
        fish.stop()
    elif command == "CLEAR_FAULT":
        fish.clear_fault()
    else:
        raise ValueError(f"scenario step: unknown command {command!r}")


def run(name: str, workdir: str | Path, runtime: str = "micropython", faults: tuple[str, ...] = (),
        progress: Callable[[float, float], None] | None = None, seed: int = 0, realtime: bool = False) -> Result:
    from host_sdk.client import Fish, SimLink

    spec = load(name)
    workdir = Path(workdir)
    pose = tuple(spec.get("initial_pose", (0.0, 0.0, 0.0)))
    wall0 = time.monotonic()
    seeded = (f"SIM_DXL_SEED={seed}", f"SIM_IMU_SEED={seed}", *faults)
    link = SimLink(runtime=runtime, faults=seeded, pose=pose, workdir=str(workdir), realtime=realtime,
                   host_heartbeat=spec.get("host_heartbeat", True))
    try:
        with Fish(link, timeout_s=5.0) as fish:
            for param, value in spec.get("firmware_params", {}).items():
                fish.params.set(param, value)
            duration = spec["duration_s"]
            events = sorted([(st["at_s"], 1, k, st) for k, st in enumerate(spec["steps"])]
                            + [(f["at_s"], 0, k, f) for k, f in enumerate(spec.get("faults_at", []))],
                            key=lambda e: e[:3])
            events.append((duration, 2, 0, None))
            for at_s, kind, _, item in events:
                while link.now_s() < at_s:  # whole seconds of sim time between progress reports
                    fish.wait(min(1.0, at_s - link.now_s()))
                    if progress:
                        progress(link.now_s(), duration)
                if kind == 0:
                    link.sil.params.update([item["fault"]])  # the firmware is held at a clock request here
                elif kind == 1:
                    _call(fish, item)
            sil = link.sil
            wall = time.monotonic() - wall0
            truth = sil.plant.truth()
            result = Result(name, {}, truth, sil.timed("TELEMETRY"), sil.timed("HEADING_SAMPLE"),
                            sil.messages("COMMAND_ACK"), sil.timed("STATUS_TEXT"), sil.timed())
            lost = sil.stream.lost_frames
    finally:
        link.close()
    window = tuple(spec.get("window_s", (0.0, spec["duration_s"])))
    w = metrics.window(truth, *window)
    m: dict = {}
    freq = spec.get("freq_hz", 1.0)
    if spec["kind"] == "forward":
        m.update(metrics.forward_figures(w, freq))
    elif spec["kind"] == "turn":
        m.update(metrics.turning_figures(w))
    elif spec["kind"] == "heading":
        m.update(heading_figures(truth, spec["steps"][0]["at_s"], spec["steps"][0]["target_rad"], window))
    elif spec["kind"] == "fault":
        m.update(fault_figures(result, spec))
    m.update(sim_time_s=duration, wall_time_s=wall, realtime_factor=duration / wall, firmware_runtime=runtime,
             lost_frames=lost, seed=seed, realtime=realtime)
    result.metrics = m
    return result


def write_logs(result: Result, out: Path) -> None:
    """Ground truth, telemetry and the other frames (events: heading samples, acks, heartbeats, parameters,
    status texts) as CSV, and everything as MCAP (Foxglove)."""
    from hil_sim.logs import write_mcap

    out.mkdir(parents=True, exist_ok=True)
    write_mcap(result, out / f"{result.name}.mcap")
    cols = list(result.truth)
    with open(out / f"{result.name}_truth.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        data = np.column_stack([result.truth[c] for c in cols])
        writer.writerows(data[::10].tolist())  # every 10 ms
    if result.telemetry:
        keys = list(result.telemetry[0][1].fields)
        with open(out / f"{result.name}_telemetry.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["sim_time_s", "seq", *keys])
            for t, msg in result.telemetry:
                writer.writerow([f"{t:.3f}", msg.seq, *[msg.fields[k] for k in keys]])
    with open(out / f"{result.name}_events.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["sim_time_s", "seq", "message", "fields"])
        for t, msg in result.frames:
            if msg.name != "TELEMETRY":
                writer.writerow([f"{t:.3f}", msg.seq, msg.name, json.dumps(dict(msg.fields), sort_keys=True)])


def plot(results: dict[str, Result], out: Path) -> list[Path]:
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
        target = load("heading")["steps"][0]["target_rad"]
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
