"""The safe state is safe (issue 36): STOP and FAILSAFE park the tail straight, the coast after a STOP turns the
fish less than 20 degrees, and a parked tail's torque is held or released as PARK_TORQUE says. Lockstep SIL runs
of the whole stack, judged by the plant's ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

import host_sdk
from hil_sim import scenario
from protocol import fishlink

COAST_TURN_MAX_DEG = 20.0  # the bound on the coast's turn after a STOP
STRAIGHT_DEG = 2.0  # a tail parked straight: within this of theta_a = 0 (the crank within this of 0 or pi)
# the STOP lands at four phases of the 1 Hz beat (the tail at either end of its stroke or crossing the middle)
STOP_PHASES_S = (8.0, 8.25, 8.5, 8.75)
COAST_S = 25.0  # the coast watched: COAST_S (20 s) of steering, then the tail straight


def _spec(first: dict, stop_s: float, after_s: float, **extra) -> dict:
    return {"name": "safe-state", "doc": "STOP from swimming, then the coast", "kind": "fault",
            "duration_s": stop_s + after_s, "steps": [first, {"at_s": stop_s, "command": "STOP"}], **extra}


def _course_deg(truth: dict, stop_s: float) -> float:
    """The heading the fish swam at the STOP: the straight line through its last two beats' yaw (the recoil's
    swing about it is up to 20 degrees, so the yaw at the instant of the STOP is not the course)."""
    t, psi = truth["t"], np.unwrap(truth["psi"])
    k0, k1 = np.searchsorted(t, stop_s - 2.0), np.searchsorted(t, stop_s)
    return math.degrees(np.polyval(np.polyfit(t[k0:k1], psi[k0:k1], 1), stop_s))


def _coast(first: dict, stop_s: float, tmp_path, **extra) -> tuple[float, dict]:
    result = scenario.run(_spec(first, stop_s, COAST_S, **extra), tmp_path / f"stop{stop_s}", client=host_sdk.Fish)
    truth = result.truth
    turn = abs(math.degrees(np.unwrap(truth["psi"])[-1]) - _course_deg(truth, stop_s))
    return turn, truth


def _straight(truth: dict) -> None:
    theta_a = math.degrees(truth["theta_a"][-1])
    crank = math.degrees(truth["theta1"][-1]) % 180.0
    assert abs(theta_a) < STRAIGHT_DEG, f"tail parked at {theta_a:.1f} deg"
    assert min(crank, 180.0 - crank) < STRAIGHT_DEG, f"crank parked {crank:.1f} deg off a centred reel"


@pytest.mark.parametrize("first", [{"at_s": 1.0, "command": "SWIM", "freq_hz": 1.0},
                                   {"at_s": 1.0, "command": "TURN", "freq_hz": 1.0, "theta2_rad": -0.9}],
                         ids=["swim", "turn"])
def test_the_coast_after_stop_turns_the_fish_less_than_20_degrees_and_ends_straight(first, tmp_path):
    """Before issue 36 the tail stayed where the STOP found it and the fish swung round 157 degrees from a
    straight swim, 108 from a turn; parked straight it still turned 40-100 (the coasting body is unstable in
    yaw); steered for COAST_S it turns at most 6 from a swim, 18 from a turn (four STOP phases each)."""
    turns = []
    for stop_s in STOP_PHASES_S:
        turn, truth = _coast(first, stop_s, tmp_path)
        _straight(truth)
        turns.append(round(turn, 1))
    assert max(turns) < COAST_TURN_MAX_DEG, f"the coast turned the fish {turns} deg"


def test_failsafe_from_swimming_parks_the_tail_straight(tmp_path):
    """The link-loss failsafe while swimming: the tail goes straight (no coast steering in FAILSAFE)."""
    spec = {"name": "fs-park", "doc": "link loss while swimming", "kind": "fault", "duration_s": 12.0,
            "host_heartbeat": False, "steps": [{"at_s": 1.0, "command": "SWIM", "freq_hz": 1.0}]}
    result = scenario.run(spec, tmp_path / "fs", client=host_sdk.Fish)
    modes = [m.fields["mode"] for _, m in result.telemetry]
    assert modes[-1] == fishlink.ENUMS["MODE"]["FAILSAFE"]
    _straight(result.truth)


def test_park_torque_0_releases_the_parked_tail_and_the_next_swim_takes_it_again(tmp_path):
    """PARK_TORQUE 0: once the tail is straight both servos' torque is off, as read back (TELEMETRY's
    servo_state), with no fault for it; a SWIM turns it on again and the fish swims."""
    spec = {"name": "release", "doc": "park, release, swim again", "kind": "fault", "duration_s": 20.0,
            "firmware_params": {"PARK_TORQUE": 0, "COAST_S": 2.0},
            "steps": [{"at_s": 1.0, "command": "SWIM", "freq_hz": 1.0}, {"at_s": 5.0, "command": "STOP"},
                      {"at_s": 12.0, "command": "SWIM", "freq_hz": 1.0}]}
    result = scenario.run(spec, tmp_path / "release", client=host_sdk.Fish)
    parked = [m.fields for t, m in result.telemetry if 10.0 < t < 12.0]
    assert parked and all(f["servo_state"] & 3 == 0 for f in parked), "torque not released once parked"
    assert all(f["fault_flags"] == 0 for f in parked)
    again = [m.fields for t, m in result.telemetry if t > 14.0]
    assert again and all(f["servo_state"] & 3 == 3 and f["fault_flags"] == 0 for f in again)
    t, omega1 = result.truth["t"], result.truth["omega1"]
    assert np.mean(omega1[t > 16.0]) > 0.8 * 2 * math.pi  # swimming at 1 Hz again (one crank turn a beat)
    held = [m.fields["servo_state"] for tt, m in result.telemetry if 6.0 < tt < 7.0]
    assert held and all(s & 3 == 3 for s in held)  # steering the coast: torque on until parked
