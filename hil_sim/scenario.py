"""Scenarios: data files run through the whole stack in lockstep (the host SDK's Fish calls, the firmware
under the MicroPython unix port or CPython, the device emulators, the plant), judged against ground truth.

The format is documented in `hil_sim/scenarios/README.md`. Named scenarios ship in `hil_sim/scenarios/`
(the paper's experiments and a few faults), the fault matrix in `hil_sim/scenarios/matrix/`; any other file
runs by its path. A scenario's `expect` block says what must happen (a final mode and cause within so many
seconds of the fault, or "keeps swimming" with a heading-error bound); `run()` returns the metrics with
`passed`, `expected`, `observed` and a `timeline` sampled every 0.1 s.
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
from typing import TYPE_CHECKING, Any

import numpy as np

from hil_sim import paper
from hil_sim.params import SimParams
from hil_sim.plant import metrics

if TYPE_CHECKING:  # the simulator (numba, the plant) loads when a scenario runs, not with the CLI
    from hil_sim.transport import SimLink

TICK_CIRCLE_US = 1 << 30  # the firmware's tick counter wraps here (30 bits of microseconds)
KINDS = ("forward", "turn", "heading", "fault")
COMMANDS = {"SWIM": ("freq_hz",), "TURN": ("theta2_rad", "freq_hz"), "HOLD_HEADING": ("target_rad", "freq_hz"),
            "STOP": (), "CLEAR_FAULT": ()}
KEYS = {"name", "doc", "kind", "duration_s", "window_s", "freq_hz", "steps", "firmware_params", "faults", "faults_at",
        "initial_pose", "host_heartbeat", "cause", "clock_start_before_wrap_s", "expect"}
EXPECT_KEYS = {"mode", "cause", "within_s", "from_s", "keeps_swimming", "heading_error_rad", "flags"}
RESULTS = ("ACCEPTED", "REJECTED", "UNSUPPORTED", "FAILED")
STILL_RADPS = 0.5  # motor 1 slower than this (ground truth) stands still (a 1 Hz beat turns it at 6.3 rad/s)


class ScenarioError(ValueError):
    """A scenario file that cannot be run, with the reason."""


def names() -> list[str]:
    """The named scenarios (hil_sim/scenarios/*.json)."""
    return sorted(p.name[:-5] for p in resources.files("hil_sim.scenarios").iterdir() if p.name.endswith(".json"))


def matrix_paths() -> list[Path]:
    """The fault matrix: every case in hil_sim/scenarios/matrix/, in name order."""
    folder = resources.files("hil_sim.scenarios").joinpath("matrix")
    return sorted(Path(str(p)) for p in folder.iterdir() if p.name.endswith(".json"))


def load(ref: str | Path) -> dict:
    """A scenario by name, or from a file path; validated (ScenarioError says what is wrong)."""
    text_ref = str(ref)
    if text_ref in names():
        text = resources.files("hil_sim.scenarios").joinpath(f"{text_ref}.json").read_text()
        where = text_ref
    elif text_ref.endswith(".json") or "/" in text_ref:
        path = Path(text_ref)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read it ({exc.strerror or exc})") from None
        where = str(path)
    else:
        raise ScenarioError(f"scenario: {text_ref!r} is not one of {', '.join(names())} nor a .json file")
    try:
        spec = json.loads(text)
    except ValueError as exc:
        raise ScenarioError(f"{where}: not valid JSON ({exc})") from None
    validate(spec, where)
    return spec


def validate(spec: dict, where: str = "scenario") -> None:
    def bad(why: str) -> ScenarioError:
        return ScenarioError(f"{where}: {why}")

    if not isinstance(spec, dict):
        raise bad("not a JSON object")
    unknown = set(spec) - KEYS
    if unknown:
        raise bad(f"unknown key {sorted(unknown)[0]!r} (known: {', '.join(sorted(KEYS))})")
    for key in ("name", "kind", "duration_s", "steps"):
        if key not in spec:
            raise bad(f"missing key {key!r}")
    if spec["kind"] not in KINDS:
        raise bad(f"kind {spec['kind']!r} is not one of {', '.join(KINDS)}")
    if not _number(spec["duration_s"]) or not 0 < spec["duration_s"] <= 3600:
        raise bad("duration_s must be a number in (0, 3600]")
    for k, step in enumerate(spec["steps"]):
        if not isinstance(step, dict) or step.get("command") not in COMMANDS:
            raise bad(f"steps[{k}]: command must be one of {', '.join(COMMANDS)}")
        if not _number(step.get("at_s")) or not 0 <= step["at_s"] <= spec["duration_s"]:
            raise bad(f"steps[{k}]: at_s must be a number within the duration")
        for arg in COMMANDS[step["command"]]:
            if not _number(step.get(arg)):
                raise bad(f"steps[{k}]: {step['command']} needs a number {arg!r}")
        if "expect" in step and step["expect"] not in RESULTS:
            raise bad(f"steps[{k}]: expect must be one of {', '.join(RESULTS)}")
    params = SimParams()
    for k, item in enumerate(spec.get("faults_at", [])):
        if not isinstance(item, dict) or not _number(item.get("at_s")) or not isinstance(item.get("fault"), str):
            raise bad(f"faults_at[{k}]: needs at_s and fault (NAME=VALUE)")
        _check_fault(params, item["fault"], f"{where}: faults_at[{k}]")
    for k, text in enumerate(spec.get("faults", [])):
        _check_fault(params, text, f"{where}: faults[{k}]")
    if "clock_start_before_wrap_s" in spec:
        v = spec["clock_start_before_wrap_s"]
        if not _number(v) or not 0 < v < TICK_CIRCLE_US / 1e6:
            raise bad("clock_start_before_wrap_s must be a number in (0, 1073.7)")
    expect = spec.get("expect")
    if expect is not None:
        from protocol import fishlink

        if not isinstance(expect, dict) or set(expect) - EXPECT_KEYS:
            raise bad(f"expect: keys are {', '.join(sorted(EXPECT_KEYS))}")
        if ("mode" in expect) == bool(expect.get("keeps_swimming")):
            raise bad("expect: give either mode (with cause and within_s) or keeps_swimming")
        if "mode" in expect and expect["mode"] not in fishlink.ENUMS["MODE"]:
            raise bad(f"expect: mode {expect['mode']!r} is not a MODE")
        for bit in ([expect["cause"]] if "cause" in expect else []) + list(expect.get("flags", [])):
            if bit not in fishlink.ENUMS["FAULT"]:
                raise bad(f"expect: {bit!r} is not a FAULT")


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_fault(params: SimParams, text: str, where: str) -> None:
    try:
        params.update([text])
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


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


def _wrap(x):
    return (x + math.pi) % (2 * math.pi) - math.pi


def heading_figures(truth: dict, t_cmd: float, target: float, window: tuple[float, float]) -> dict:
    t, psi = truth["t"], truth["psi"]
    avg = _moving_average(psi, 1000)  # one tail beat at 1 Hz: the recoil wobble removed
    k0 = int(np.searchsorted(t, t_cmd))
    psi0 = float(np.mean(psi[max(0, k0 - 1000) : k0])) if k0 > 0 else float(psi[0])
    step = _wrap(target - psi0)  # the short way, as the controller turns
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
    error = _wrap(target - float(np.mean(w["psi"])))
    return {"response_time_s": t90 - t_cmd, "rotation_speed_dps": math.degrees(0.8 * abs(step) / max(t90 - t10, 1e-3)),
            "steady_state_error_rad": error, "heading_step_rad": step}


def fault_onset(spec: dict) -> float:
    """When the fault of a scenario begins: expect.from_s, else its first faults_at, else its first step."""
    expect = spec.get("expect") or {}
    if "from_s" in expect:
        return float(expect["from_s"])
    if spec.get("faults_at"):
        return float(min(f["at_s"] for f in spec["faults_at"]))
    return float(spec["steps"][0]["at_s"]) if spec["steps"] else 0.0


def fault_figures(result: Result, spec: dict) -> dict:
    """When the failsafe came, whether the cause was reported and the safe state reached and held."""
    from protocol import fishlink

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
        out["motor2_neutral"] = bool(np.max(np.abs(_wrap(w["theta2"]))) < 0.1)
        out["held_until_end"] = all(msg.mode == failsafe for t, msg in result.telemetry if t >= entered[0])
    return out


def timeline(result: Result, step_s: float = 0.1) -> list[dict]:
    """Every step_s: the fish's telemetry (mode, fault flags, motor-1 speed, heading) beside ground truth."""
    from protocol import fishlink

    truth = result.truth
    if not len(truth["t"]) or not result.telemetry:
        return []
    modes = {v: k for k, v in fishlink.ENUMS["MODE"].items()}
    tel_t = np.array([t for t, _ in result.telemetry])
    out = []
    t_end = float(truth["t"][-1])
    k = 1
    while k * step_s <= t_end + 1e-9:
        t_s = round(k * step_s, 6)
        k += 1
        j = int(np.searchsorted(tel_t, t_s, side="right")) - 1
        i = min(int(np.searchsorted(truth["t"], t_s)), len(truth["t"]) - 1)
        if j < 0:
            continue
        m = result.telemetry[j][1]
        out.append({"t_s": t_s, "mode": modes.get(m.mode, str(m.mode)), "fault_flags": m.fault_flags,
                    "omega1_radps": m.omega1_mradps / 1000, "truth_omega1_radps": round(float(truth["omega1"][i]), 4),
                    "heading_rad": m.heading_mrad / 1000, "truth_heading_rad": round(float(_wrap(truth["psi"][i])), 4)})
    return out


def _fault_names(bits: int) -> str:
    from protocol import fishlink

    return "|".join(k for k, v in fishlink.ENUMS["FAULT"].items() if bits & v) or "none"


def evaluate(result: Result, spec: dict) -> dict:
    """Judge a run against its scenario's `expect` block (and, always, that telemetry never reported a
    swimming mode while motor 1 had stood still for a second, and that each step's expected result came).
    Returns passed, expected, observed (one line each) and the details."""
    from protocol import fishlink

    expect = spec.get("expect") or {}
    modes = fishlink.ENUMS["MODE"]
    names = {v: k for k, v in modes.items()}
    tel = result.telemetry
    truth = result.truth
    onset = fault_onset(spec)
    out: dict = {"onset_s": onset}
    failures = []
    final = names.get(tel[-1][1].mode, "?") if tel else "none"
    final_flags = tel[-1][1].fault_flags if tel else 0
    out["final_mode"] = final
    out["final_flags"] = _fault_names(final_flags)
    if "mode" in expect:
        target = modes[expect["mode"]]
        reached = [t for t, m in tel if t >= onset and m.mode == target]
        after = reached[0] - onset if reached else float("nan")
        out["seconds_to_mode"] = round(after, 3)
        expected = f"{expect['mode']}" + (f" {expect['cause']}" if "cause" in expect else "")
        if "within_s" in expect:
            expected += f" within {expect['within_s']:g} s"
        observed = f"{final} {out['final_flags']}" + (f" after {after:.2f} s" if reached else "")
        if final != expect["mode"]:
            failures.append(f"final mode {final}")
        if not reached or ("within_s" in expect and after > expect["within_s"]):
            failures.append("too late" if reached else "never")
        if "cause" in expect and reached:
            bit = fishlink.ENUMS["FAULT"][expect["cause"]]
            if not all(m.fault_flags & bit for t, m in tel if t >= reached[0] + 0.2):
                failures.append(f"{expect['cause']} not reported")
    else:
        bound = expect.get("heading_error_rad")
        expected = "keeps swimming" + (f", heading error <= {bound:g} rad" if bound is not None else "")
        first = spec["steps"][0]["at_s"] if spec["steps"] else 0.0
        failsafe = [t for t, m in tel if t > first and m.mode == modes["FAILSAFE"]]
        last = metrics.window(truth, truth["t"][-1] - 1.0, truth["t"][-1])
        omega = float(np.mean(np.abs(last["omega1"]))) if len(last["t"]) else 0.0
        out["truth_omega1_last_s_radps"] = omega
        observed = f"{final} {out['final_flags']}, motor 1 at {omega:.1f} rad/s"
        if failsafe:
            failures.append(f"FAILSAFE at {failsafe[0]:.2f} s")
        if omega < 2.0:
            failures.append("motor 1 not turning")
        if bound is not None:
            target = next(s["target_rad"] for s in spec["steps"] if s["command"] == "HOLD_HEADING")
            window = tuple(spec.get("window_s", (truth["t"][-1] - 10.0, truth["t"][-1])))
            w = metrics.window(truth, *window)
            err = abs(_wrap(target - float(np.mean(w["psi"])))) if len(w["t"]) else float("nan")
            out["heading_error_rad"] = err
            observed += f", heading error {err:.3f} rad"
            if not err <= bound:
                failures.append("heading error")
    for bit in expect.get("flags", []):
        if not final_flags & fishlink.ENUMS["FAULT"][bit]:
            failures.append(f"{bit} not reported")
    # telemetry never says swimming while motor 1 has stood still for a second and stands still still (a motor
    # turning again at the frame, after a stall of the board that its Bus Watchdog stopped it for, is swimming)
    swimming = {modes["SYMMETRIC"], modes["ASYMMETRIC"], modes["HEADING"]}
    entered = None
    t_truth, th1, omega1 = truth["t"], truth["theta1"], truth["omega1"]
    lies = 0
    for t, m in tel:
        if m.mode in swimming and m.freq_mhz > 0:
            entered = t if entered is None else entered
            if t - entered >= 1.0:
                a, b = np.searchsorted(t_truth, [t - 1.0, t])
                if b > a and np.ptp(th1[a:b]) < 0.3 and abs(omega1[b - 1]) < STILL_RADPS:
                    lies += 1
        else:
            entered = None
    out["untruthful_frames"] = lies
    if lies:
        failures.append(f"{lies} telemetry frames swimming while motor 1 stood still")
    for k, step in enumerate(spec["steps"]):
        if "expect" in step:
            got = result.metrics.get("step_results", {}).get(str(k), "none")
            if got != step["expect"]:
                failures.append(f"step {k} ({step['command']}) {got}, expected {step['expect']}")
    out["passed"] = not failures
    out["expected"] = expected
    out["observed"] = observed + ("" if not failures else " [" + "; ".join(failures) + "]")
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


def run(ref: str | Path | dict, workdir: str | Path, runtime: str = "micropython", faults: tuple[str, ...] = (),
        progress: Callable[[float, float], None] | None = None, seed: int = 0, realtime: bool = False, *,
        client: Callable[[SimLink], Any], plant: str | dict | None = None, heap_kib: int | None = None,
        board: str | None = None) -> Result:
    """Run a scenario (a name, a path, or the spec itself) and return its Result with metrics (the paper's
    figures for its kind, the expect verdict, the timeline, speed: wall_time_s and realtime_factor from the
    simulator's start, the firmware's boot included, and load_s before it, the process's one load of the compiled
    plant, 0 after the first run). `client` makes the host's side from the
    simulated fish's link: `host_sdk.Fish` (the scenario's steps are the SDK calls a user makes; hil_sim does
    not import the SDK, its caller hands it in). `board`: a board config, run as a board runs it (main.py, the
    board HAL, the machine shim) in real time."""
    from hil_sim.sil import load_compiled
    from hil_sim.transport import SimLink  # here, not at import: the CLI starts without the simulator (before wall0)

    spec = ref if isinstance(ref, dict) else load(ref)
    if isinstance(ref, dict):
        validate(spec)
    name = spec["name"]
    workdir = Path(workdir)
    pose = tuple(spec.get("initial_pose", (0.0, 0.0, 0.0)))
    load_s = load_compiled()  # once a process, like the imports: the compiled plant (numba's set-up) and its tables
    wall0 = time.monotonic()
    seeded = (f"SIM_DXL_SEED={seed}", f"SIM_IMU_SEED={seed}", f"SIM_LINK_SEED={seed}", *spec.get("faults", []), *faults)
    before = spec.get("clock_start_before_wrap_s")
    offset = TICK_CIRCLE_US - int(round(before * 1e6)) if before else 0
    link = SimLink(runtime=runtime, faults=seeded, pose=pose, workdir=str(workdir), realtime=realtime,
                   host_heartbeat=spec.get("host_heartbeat", True), clock_offset_us=offset, plant=plant,
                   heap_kib=heap_kib, board=board)
    realtime = link.realtime
    step_results: dict[str, str] = {}
    try:
        with client(link) as fish:
            for param, value in spec.get("firmware_params", {}).items():
                fish.params.set(param, value)
            duration = spec["duration_s"]
            events = sorted([(st["at_s"], 1, k, st) for k, st in enumerate(spec["steps"])]
                            + [(f["at_s"], 0, k, f) for k, f in enumerate(spec.get("faults_at", []))],
                            key=lambda e: e[:3])
            events.append((duration, 2, 0, None))
            for at_s, kind, k, item in events:
                while link.now_s() < at_s:  # whole seconds of sim time between progress reports
                    fish.wait(min(1.0, at_s - link.now_s()))
                    if progress:
                        progress(link.now_s(), duration)
                if kind == 0:
                    link.sil.params.update([item["fault"]])  # the firmware is held at a clock request here
                elif kind == 1:
                    try:
                        _call(fish, item)
                        step_results[str(k)] = "ACCEPTED"
                    except Exception as exc:  # the client's CommandRejectedError carries the fish's result
                        if "expect" not in item or not hasattr(exc, "result"):
                            raise
                        step_results[str(k)] = exc.result
            sil = link.sil
            wall = time.monotonic() - wall0
            truth = sil.plant.truth()
            result = Result(name, {}, truth, sil.timed("TELEMETRY"), sil.timed("HEADING_SAMPLE"),
                            sil.messages("COMMAND_ACK"), sil.timed("STATUS_TEXT"), sil.timed())
            lost = sil.stream.lost_frames
            link_counters = dict(sil.link_counters)
    finally:
        link.close()
    window = tuple(spec.get("window_s", (0.0, spec["duration_s"])))
    w = metrics.window(truth, *window)
    m: dict = {"step_results": step_results}
    freq = spec.get("freq_hz", 1.0)
    if spec["kind"] == "forward":
        m.update(metrics.forward_figures(w, freq))
    elif spec["kind"] == "turn":
        m.update(metrics.turning_figures(w))
    elif spec["kind"] == "heading":
        cmd = next((s for s in spec["steps"] if s["command"] == "HOLD_HEADING"), None)
        if cmd is not None:
            m.update(heading_figures(truth, cmd["at_s"], cmd["target_rad"], window))
    elif spec["kind"] == "fault" and "cause" in spec:
        m.update(fault_figures(result, spec))
    m.update(sim_time_s=duration, wall_time_s=wall, realtime_factor=duration / wall, load_s=load_s,
             firmware_runtime=runtime, lost_frames=lost, seed=seed, realtime=realtime, link=link_counters)
    result.metrics = m
    if spec.get("expect"):
        m["expect"] = evaluate(result, spec)
        m["passed"] = m["expect"]["passed"]
    m["timeline"] = timeline(result)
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
