"""Fitting the plant to a real fish's log (or to the paper's table): `crankfish model fit`.

The log's commands are recovered from its telemetry (mode, commanded frequency and theta2, the heading target)
and replayed through the whole stack in lockstep with candidate plant parameters; the figures of each steady
stretch (straight: speed, tail amplitude, yaw-rate amplitude, peak loads, heading drift; turning: radius, rate,
yaw-rate amplitude, loads) are compared with the log's. Cost: the sum of squared relative errors of those
figures (the drift, near zero, by its absolute error over DRIFT_SCALE_DPS), and a steep penalty on any beyond
MARGIN, minimised by scipy.optimize.least_squares (trust-region reflective) over the logarithms of the chosen
parameters (each within a factor 2 of where it starts: params.json, or --start); the Jacobian's trial runs are
farmed out in parallel through the campaign engine (local processes or a Dask cluster). The track (x, y, psi,
and the fin tip when a tracker sees it) comes from the log's ground truth or a motion-capture CSV; yaw rate and
loads from telemetry, as the fish measured them.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hil_sim import paper, scenario
from hil_sim.plant import metrics
from hil_sim.plant.swimmer import SwimmerParams

DEFAULT_FIT = ("C_Dx", "head_yaw_inertia_kgm2", "efficiency")
STALL_NM = 1.6  # Present Load 1000 = stall torque at 12 V
MIN_LOAD_NM = 0.05  # a motor holding still (motor 2 in a turn: ~5 mN m) gives no load figure worth a ratio
STEADY_AFTER_S = {"SYMMETRIC": 5.0, "ASYMMETRIC": 8.0}  # a stretch's figures from this long after it began
MIN_STEADY_S = 3.0
DRIFT = "straight_drift_dps"  # a straight stretch's mean turn rate (signed): near zero, so fitted absolutely
DRIFT_SCALE_DPS = 2.0  # a drift error of this many deg/s costs as much as a 100 % error of another figure
LOG_STEP = 0.05  # finite-difference step of the Jacobian, in ln(parameter)
BOUND = math.log(2.0)
MARGIN = 0.12  # a relative error beyond this (the drift's absolute one is not) is penalised ...
MARGIN_WEIGHT = 10.0  # ... this steeply: the fit aims to keep every figure within 15 %


class FitError(ValueError):
    """A log or a request the fit cannot work with, in one line."""


# -- what a log says --------------------------------------------------------------------------------------------
def commands_from_telemetry(telemetry: list[tuple[float, dict]], samples: list[tuple[float, dict]]) -> list[dict]:
    """Scenario steps from the telemetry: a step wherever the mode, the commanded frequency or the heading target
    changes; a turn's theta2 is where motor 2's command settled (TELEMETRY's theta2_cmd is slew-limited)."""
    steps, last = [], None
    targets = iter(samples)
    target = None
    pending = next(targets, None)
    for t, f in telemetry:
        while pending is not None and pending[0] <= t:
            target = pending[1].get("target_mrad")
            pending = next(targets, None)
        mode = f["mode"]
        freq = round(f["freq_mhz"] / 1000, 3)
        if steps and steps[-1]["command"] == "TURN" and mode == 2:
            steps[-1]["theta2_rad"] = max(-1.5707, min(1.5707, f["theta2_cmd_mrad"] / 1000))
        state = (mode, freq, target if mode == 3 else None)
        if state == last:
            continue
        last = state
        at = round(max(0.0, t - 0.05), 3)  # the command came a little before the telemetry that shows it
        if mode == 1:
            steps.append({"at_s": at, "command": "SWIM", "freq_hz": freq})
        elif mode == 2:
            steps.append({"at_s": at, "command": "TURN", "freq_hz": freq, "theta2_rad": 0.0})
        elif mode == 3 and target is not None:
            steps.append({"at_s": at, "command": "HOLD_HEADING", "freq_hz": freq, "target_rad": target / 1000})
        elif mode == 0 and steps:
            steps.append({"at_s": at, "command": "STOP"})
    return steps


def stretches(steps: list[dict], end_s: float) -> list[tuple[str, float, float]]:
    """(kind, from, to) of the steady straight and turning stretches the steps make."""
    out = []
    for k, step in enumerate(steps):
        kind = {"SWIM": "SYMMETRIC", "TURN": "ASYMMETRIC"}.get(step["command"])
        if kind is None:
            continue
        stop = steps[k + 1]["at_s"] if k + 1 < len(steps) else end_s
        start = step["at_s"] + STEADY_AFTER_S[kind]
        if stop - start >= MIN_STEADY_S:
            out.append((kind, start, stop))
    return out


FULL_TRACK = ("tip_x", "tip_y", "r", "tau1", "tau2")  # what the SIL's ground truth has and a tracker has not


def figures(truth: dict[str, np.ndarray], telemetry: list[tuple[float, dict]],
            parts: list[tuple[str, float, float]], full: bool | None = None, first: int = 0) -> dict[str, float]:
    """Each stretch's figures, keyed "<n>:<figure>" (n counted from `first`: a run's stretches numbered on from
    the runs before it). With a full track (the SIL's ground truth: fin tip, yaw
    rate, torques) the paper's definitions (hil_sim.plant.metrics); with a tracker's (x, y, psi) the track's
    figures and, for yaw rate and loads, the telemetry's (95th percentiles of what the fish measured)."""
    if full is None:
        full = all(c in truth for c in FULL_TRACK)
    out: dict[str, float] = {}
    for n, (kind, start, stop) in enumerate(parts, start=first):
        w = metrics.window(truth, start, stop)
        if len(w["t"]) < 10:
            continue
        if full:
            figs = metrics.forward_figures(w, metrics.beat_frequency_hz(w)) if kind == "SYMMETRIC" else \
                metrics.turning_figures(w)
            keys = ("mean_speed_mps", "tail_pp_amplitude_m") if kind == "SYMMETRIC" else \
                ("turn_radius_m", "turn_rate_dps")
            for key in (*keys, "yaw_rate_amplitude_radps", "peak_load_nm_motor1", "peak_load_nm_motor2"):
                if not key.startswith("peak_load") or figs[key] >= MIN_LOAD_NM:
                    out[f"{n}:{key}"] = float(figs[key])
            if kind == "SYMMETRIC":
                out[f"{n}:{DRIFT}"] = float(figs[DRIFT])
            continue
        sel = [f for t, f in telemetry if start <= t <= stop]
        if kind == "SYMMETRIC":
            out[f"{n}:mean_speed_mps"] = metrics.path_speed_mps(w)
            out[f"{n}:{DRIFT}"] = metrics.drift_rate_dps(w)
            if "tip_x" in w:
                out[f"{n}:tail_pp_amplitude_m"] = metrics.tail_pp_amplitude_m(w, metrics.beat_frequency_hz(w))
        else:
            out[f"{n}:turn_radius_m"] = metrics.turn_radius_m(w)
            out[f"{n}:turn_rate_dps"] = abs(metrics.turn_rate_dps(w))
        if sel:
            yaw = np.array([f["yaw_rate_mradps"] for f in sel]) / 1000
            out[f"{n}:yaw_rate_amplitude_radps"] = float((np.percentile(yaw, 95) - np.percentile(yaw, 5)) / 2)
            for motor in (1, 2):
                loads = np.abs([f[f"load{motor}_permille"] for f in sel]) / 1000 * STALL_NM
                if np.percentile(loads, 95) >= MIN_LOAD_NM:
                    out[f"{n}:peak_load_nm_motor{motor}"] = float(np.percentile(loads, 95))
    return out


def read_log(log: str | Path, truth_csv: str | Path | None = None) -> tuple[dict, list, list]:
    """(track, telemetry, heading samples) of a log: an MCAP written by the SIL or a NAME_truth.csv with its
    siblings; `truth_csv` (t, x, y, psi[, tip_x, tip_y]) replaces the log's own track."""
    from hil_sim import logs

    path = Path(log)
    try:
        truth, telemetry, samples = logs.read_csv(path) if path.name.endswith(".csv") else logs.read_mcap(path)
    except Exception as exc:  # noqa: BLE001 - a foreign or damaged file: one line
        raise FitError(f"{log}: cannot read it as a crankfish log ({exc})") from None
    if truth_csv is not None:
        try:
            truth = logs.read_track(truth_csv)
        except (OSError, ValueError) as exc:
            raise FitError(str(exc)) from None
    if not telemetry:
        raise FitError(f"{log}: no telemetry in it")
    return truth, telemetry, samples


# -- replay -----------------------------------------------------------------------------------------------------
def replay(job: dict) -> dict[str, float]:
    """One trial run (a campaign worker runs it): the steps through the whole stack with these plant values;
    the figures of the same stretches."""
    spec = job["spec"]
    with tempfile.TemporaryDirectory(prefix="crankfish-fit-") as tmp:
        result = scenario.run(spec, Path(tmp) / "replay", runtime=job.get("runtime", "micropython"),
                              client=job["client"], plant=job["plant"] or None)
    tel = [(t, dict(m.fields)) for t, m in result.telemetry]
    return figures(result.truth, tel, [tuple(p) for p in job["parts"]], full=job["full"],
                   first=job.get("first_part", 0))


def replay_spec(steps: list[dict], duration_s: float, pose: tuple[float, float, float]) -> dict:
    return {"name": "replay", "doc": "a log's commands, replayed", "kind": "fault", "duration_s": duration_s,
            "freq_hz": 1.0, "initial_pose": list(pose), "steps": steps}


# -- the fit ----------------------------------------------------------------------------------------------------
def error(key: str, value: float, target: float) -> float:
    """A figure's residual: relative, or for a straight stretch's drift absolute over DRIFT_SCALE_DPS."""
    if key.endswith(DRIFT):
        return (value - target) / DRIFT_SCALE_DPS
    return value / target - 1.0


def check_names(names: tuple[str, ...]) -> dict[str, float]:
    """The defaults of the parameters to fit; FitError for one the plant file cannot set or that is not a
    positive number."""
    from hil_sim.plant.tail import load_params, param_values

    defaults = {**SwimmerParams().values, **param_values("mechanism")}
    provenance = {k: v.get("provenance") for group in load_params().values() if isinstance(group, dict)
                  for k, v in group.items() if isinstance(v, dict)}
    out = {}
    for name in names:
        value = defaults.get(name)
        if value is None:
            raise FitError(f"--fit: {name!r} is not a plant parameter (hil_sim/plant/params.json)")
        if provenance.get(name) in ("paper", "datasheet"):
            raise FitError(f"--fit: {name} is stated by the {provenance[name]} (params.json): measured, not fitted")
        if isinstance(value, (list, str)) or not value > 0:
            raise FitError(f"--fit: {name} cannot be fitted (not a positive number)")
        out[name] = float(value)
    return out


def fit(targets: dict[str, float], runs: list[tuple[dict, list]], names: tuple[str, ...] = DEFAULT_FIT, *,
        client: Callable[..., Any], full: bool = True, workers: int | None = None, scheduler: str | None = None,
        runtime: str = "micropython", max_iterations: int = 8, start: dict[str, float] | None = None,
        progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Plant values that make the replays' figures match `targets` (`runs`: (scenario spec, its stretches) each,
    their stretches numbered on across the runs; `client`: host_sdk.Fish, handed in as hil_sim does not import
    the SDK); returns {plant, before, after, runs, wall_s, cost_before, cost_after}.
    `start` (a plant file's values): where the fit begins for the names it has, fixed for the others."""
    from scipy.optimize import least_squares

    from hil_sim.campaign import map_parallel

    defaults = check_names(names)
    start = dict(start or {})
    for name in names:
        if name in start:
            defaults[name] = float(start.pop(name))
    keys = sorted(targets)
    relative = np.array([not k.endswith(DRIFT) for k in keys], dtype=bool)
    wall0 = time.monotonic()
    count = [0]
    firsts = [sum(len(parts) for _, parts in runs[:k]) for k in range(len(runs))]
    cache: dict[tuple, dict[str, float]] = {}

    def plant_of(x: np.ndarray) -> dict[str, float]:
        return {**start, **{name: defaults[name] * math.exp(float(v)) for name, v in zip(names, x, strict=True)}}

    def evaluate(points: list[np.ndarray]) -> list[dict[str, float]]:
        todo = [p for p in points if tuple(np.round(p, 9)) not in cache]
        jobs = [{"spec": spec, "parts": parts, "plant": plant_of(p), "runtime": runtime, "client": client,
                 "full": full, "first_part": first}
                for p in todo for (spec, parts), first in zip(runs, firsts, strict=True)]
        results = iter(map_parallel(replay, jobs, workers=workers, scheduler=scheduler))
        for p in todo:
            merged: dict[str, float] = {}
            for _ in runs:
                merged.update(next(results))
            cache[tuple(np.round(p, 9))] = merged
        count[0] += len(todo) * len(runs)
        return [cache[tuple(np.round(p, 9))] for p in points]

    def residual_of(figs: dict[str, float]) -> np.ndarray:
        r = np.array([error(k, figs.get(k, 0.0), targets[k]) for k in keys])
        # beyond MARGIN a figure costs steeply more: least squares alone trades one figure far out for many in
        return np.concatenate([r, MARGIN_WEIGHT * np.maximum(0.0, np.abs(r[relative]) - MARGIN)])

    def fun(x: np.ndarray) -> np.ndarray:
        r = residual_of(evaluate([x])[0])
        if progress:
            progress(f"run {count[0]}: cost {0.5 * float(r @ r):.5f}")
        return r

    def jac(x: np.ndarray) -> np.ndarray:
        points = [x + LOG_STEP * np.eye(len(x))[i] for i in range(len(x))]
        base = residual_of(evaluate([x])[0])
        cols = [(residual_of(f) - base) / LOG_STEP for f in evaluate(points)]
        return np.column_stack(cols)

    x0 = np.zeros(len(names))
    before = evaluate([x0])[0]
    solution = least_squares(fun, x0, jac=jac, bounds=(-BOUND, BOUND), method="trf", x_scale=1.0,
                             xtol=1e-3, ftol=1e-4, max_nfev=max_iterations)
    after = evaluate([solution.x])[0]
    r0, r1 = residual_of(before), residual_of(after)  # (costs include the margin penalty)
    return {"plant": plant_of(solution.x), "targets": targets, "before": before, "after": after, "runs": count[0],
            "wall_s": time.monotonic() - wall0, "cost_before": 0.5 * float(r0 @ r0),
            "cost_after": 0.5 * float(r1 @ r1), "names": list(names)}


def fit_log(log: str | Path, truth_csv: str | Path | None = None, names: tuple[str, ...] = DEFAULT_FIT,
            **kwargs: Any) -> dict[str, Any]:
    """Fit the plant to a recorded run (see the module docstring)."""
    truth, telemetry, samples = read_log(log, truth_csv)
    steps = commands_from_telemetry(telemetry, samples)
    end_s = float(telemetry[-1][0])
    parts = stretches(steps, end_s)
    if not parts:
        raise FitError(f"{log}: no stretch of steady straight swimming or turning long enough to fit to")
    full = all(c in truth for c in FULL_TRACK)
    targets = figures(truth, telemetry, parts, full)
    pose = (float(truth["x"][0]), float(truth["y"][0]), float(truth["psi"][0]))
    spec = replay_spec(steps, math.ceil(end_s * 10) / 10, pose)
    return {**fit(targets, [(spec, parts)], names, full=full, **kwargs), "steps": steps, "parts": parts}


PAPER_KEYS = {("forward", "mean_speed_mps"): "0:mean_speed_mps", ("forward", "tail_pp_amplitude_m"):
              "0:tail_pp_amplitude_m", ("forward", "yaw_rate_amplitude_radps"): "0:yaw_rate_amplitude_radps",
              ("forward", "peak_load_nm_motor1"): "0:peak_load_nm_motor1",
              ("forward", "peak_load_nm_motor2"): "0:peak_load_nm_motor2", ("turn", "turn_radius_m"): "1:turn_radius_m",
              ("turn", "turn_rate_dps"): "1:turn_rate_dps", ("turn", "yaw_rate_amplitude_radps"):
              "1:yaw_rate_amplitude_radps"}
PAPER_SCENARIOS = (("forward", "SYMMETRIC"), ("turn", "ASYMMETRIC"))  # stretch 0 and stretch 1


def fit_paper(names: tuple[str, ...] = DEFAULT_FIT, **kwargs: Any) -> dict[str, Any]:
    """Fit the plant to the paper's table (docs/design.md section 4) through the very runs `crankfish sim run
    forward` and `turn` make (their steps, their windows): their figures against the paper's."""
    targets = {key: fig.value for fig in paper.FIGURES for (exp, name), key in PAPER_KEYS.items()
               if fig.experiment == exp and fig.key == name}
    targets[f"0:{DRIFT}"] = 0.0  # the paper's forward run swims straight (Fig. exp_swim a)
    runs = []
    for name, kind in PAPER_SCENARIOS:
        spec = scenario.load(name)
        runs.append((spec, [(kind, *spec["window_s"])]))
    return {**fit(targets, runs, names, **kwargs), "steps": [s for spec, _ in runs for s in spec["steps"]],
            "parts": [p for _, parts in runs for p in parts]}


def report(result: dict[str, Any]) -> list[str]:
    """Before and after, per figure: the target, the replay's value, the error."""
    lines = [f"{'figure':<34} {'target':>9} {'before':>9} {'err':>7} {'after':>9} {'err':>7}"]
    for key in sorted(result["targets"]):
        target = result["targets"][key]
        b, a = result["before"].get(key, float("nan")), result["after"].get(key, float("nan"))
        if key.endswith(DRIFT):  # near zero: the error in deg/s, not in per cent
            lines.append(f"{key:<34} {target:9.4f} {b:9.4f} {b - target:+6.2f}  {a:9.4f} {a - target:+6.2f}  deg/s")
            continue
        lines.append(f"{key:<34} {target:9.4f} {b:9.4f} {100 * (b / target - 1):+6.1f}% {a:9.4f} "
                     f"{100 * (a / target - 1):+6.1f}%")
    lines.append("fitted: " + ", ".join(f"{k} = {v:.5g}" for k, v in result["plant"].items()))
    lines.append(f"cost {result['cost_before']:.5f} -> {result['cost_after']:.5f}; {result['runs']} plant runs in "
                 f"{result['wall_s']:.1f} s")
    return lines


def plant_json(result: dict[str, Any]) -> str:
    """The fitted values as a plant file (params.json's form, provenance "fitted")."""
    return json.dumps({k: {"value": v, "provenance": "fitted"} for k, v in result["plant"].items()}, indent=1) + "\n"
