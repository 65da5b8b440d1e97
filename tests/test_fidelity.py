"""Whole-stack fidelity figures that are not the paper's table: the Strouhal number from the beat the tail
really had, battery endurance with the onboard computer, and plant files changing the plant."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import host_sdk
from hil_sim.plant import metrics

ROOT = Path(__file__).resolve().parent.parent


def test_strouhal_uses_the_measured_beat_not_the_command():
    with host_sdk.connect("sim://") as fish:
        fish.params.set("FREQ_MAX", 1.7)
        fish.swim(1.6)  # more than two XC430s turn under the tail's load
        fish.wait(10.0)
        w = metrics.window(fish.truth(), 5.0, 10.0)
    figures = metrics.forward_figures(w, 1.6)
    motor1_hz = float(np.mean(w["omega1"])) / (2 * np.pi)  # one motor-1 turn per beat, measured independently
    assert figures["freq_cmd_hz"] == 1.6 and figures["beat_freq_hz"] == pytest.approx(motor1_hz, rel=0.03)
    assert figures["beat_freq_hz"] < 0.85 * 1.6
    expected = figures["beat_freq_hz"] * figures["tail_pp_amplitude_m"] / figures["mean_speed_mps"]
    assert figures["strouhal"] == pytest.approx(expected)


def endurance_min(url: str) -> float:
    """Minutes a full pack lasts at the drain of steady 1 Hz swimming (60 s measured after 5 s)."""
    with host_sdk.connect(url) as fish:
        fish.swim(1.0)
        fish.wait(5.0)
        battery = fish.sim.bus.battery
        soc0, t0 = battery.soc, fish.link.now_s()
        fish.wait(60.0)
        per_s = (soc0 - battery.soc) / (fish.link.now_s() - t0)
    return 1.0 / per_s / 60.0


def test_battery_endurance_is_the_papers_50_minutes_with_the_onboard_computer():
    """Paper: 3S 1800 mAh, "approximately 50 min of swimming" (tolerance 10 %); without the onboard computer
    (SIM_BATT_PC_W=0) the servos and the MCU alone would last more than twice as long."""
    assert endurance_min("sim://") == pytest.approx(50.0, rel=0.10)
    assert endurance_min("sim://?fault=SIM_BATT_PC_W=0") > 100.0


def test_a_plant_file_changes_the_plant_everywhere(tmp_path):
    plant = tmp_path / "heavy-drag.json"
    plant.write_text(json.dumps({"C_Dx": {"value": 3.0}, "Cdn_tail": 4.0}))
    speeds = []
    for url in ("sim://", f"sim://?plant={plant}"):
        with host_sdk.connect(url) as fish:
            fish.swim(1.0)
            fish.wait(8.0)
            speeds.append(metrics.path_speed_mps(metrics.window(fish.truth(), 4.0, 8.0)))
    assert speeds[1] < 0.9 * speeds[0]  # more drag, slower
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"warp_factor": 9}))
    for args in (["sim", "run", "forward", "--plant", str(bad)], ["sim", "serve", "--link", str(tmp_path / "f"),
                                                                    "--plant", str(bad)]):
        proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", *args], capture_output=True, text=True,
                              timeout=60, cwd=str(ROOT))
        assert proc.returncode == 2 and "warp_factor" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    with pytest.raises(ValueError, match="warp_factor"):
        host_sdk.connect(f"sim://?plant={bad}")


@pytest.mark.wall_clock
@pytest.mark.timeout(600)  # a hang guard, as the fit's own: ~90 s alone, more beside the other worker
def test_a_synthetic_real_fish_is_fitted_back_within_5_percent(tmp_path):
    """A log recorded with the plant perturbed by 30 % (unknown to the fit: it starts from params.json) is
    fitted back by `crankfish model fit`: every figure of the fitted replay within 5 % of the log's."""
    from hil_sim import scenario
    from hil_sim.plant.swimmer import SwimmerParams

    default = SwimmerParams().values
    # the head's own yaw inertia is 2 % of the yaw inertia (added mass is the rest): no figure tells it, so the
    # head's lateral added mass (beta_head) is the inertia perturbed here
    perturbed = {"C_Dx": default["C_Dx"] * 1.3, "beta_head": default["beta_head"] * 0.7,
                 "efficiency": default["efficiency"] * 1.3}
    spec = {"name": "realfish", "kind": "fault", "duration_s": 34.0, "freq_hz": 1.0,
            "steps": [{"at_s": 0.5, "command": "SWIM", "freq_hz": 1.0},
                      {"at_s": 12.5, "command": "TURN", "freq_hz": 1.0, "theta2_rad": -1.5707}]}
    result = scenario.run(spec, tmp_path / "run", client=host_sdk.Fish, plant=perturbed)
    scenario.write_logs(result, tmp_path)
    out = tmp_path / "fitted.json"
    proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "model", "fit", str(tmp_path / "realfish.mcap"),
                           "--fit", ",".join(perturbed), "--out", str(out), "--workers", "2", "--max-iterations", "5"],
                          capture_output=True, text=True, timeout=600, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line.split() for line in proc.stdout.splitlines() if line[:2] in ("0:", "1:")]
    assert len(rows) >= 9, proc.stdout
    before = {r[0]: float(r[3].rstrip("%")) for r in rows}
    after = {r[0]: float(r[5].rstrip("%")) for r in rows}
    assert max(abs(v) for v in before.values()) > 10  # the perturbation showed
    assert all(abs(v) <= 5.0 for v in after.values()), proc.stdout
    fitted = {k: v["value"] for k, v in json.loads(out.read_text()).items()}
    for name in ("C_Dx", "efficiency"):  # what the speed and the loads pin down
        assert fitted[name] == pytest.approx(perturbed[name], rel=0.10), (name, fitted[name], perturbed[name])
    # the yaw figures pin down the yaw inertia, shared by beta_head and the tail's added mass: beta_head moves
    # towards the truth but is not identified alone (reported in the fit's closing note)
    assert abs(fitted["beta_head"] - perturbed["beta_head"]) < abs(default["beta_head"] - perturbed["beta_head"])
    assert "plant runs" in proc.stdout


def test_the_default_plant_puts_every_toleranced_figure_within_15_percent(tmp_path):
    """The default plant (params.json: `crankfish model fit --paper` over nine parameters the paper does not
    state; its own figures are untouched): forward, turn and heading through the whole stack, every paper figure
    with a tolerance within 15 % (docs/design.md's tolerances are 15-30 %), and straight swimming straight."""
    from hil_sim import scenario

    diffs = {}
    for name in ("forward", "turn", "heading"):
        result = scenario.run(name, tmp_path / name, client=host_sdk.Fish)
        if name == "forward":
            assert abs(result.metrics["straight_drift_dps"]) < 2.0, result.metrics["straight_drift_dps"]
        for fig, value in result.comparison():
            if fig.tolerance:
                diffs[fig.label] = value / fig.value - 1
    assert len(diffs) >= 12 and all(abs(d) <= 0.15 for d in diffs.values()), diffs
