"""Parameters that act at once and never make the fish unusable (issue 36 item 10): a lowered FREQ_MAX or
THETA2_MAX limits the command already running; FS_LINK_MS and DXL_TIMEOUT_US cannot be set below what a 1 Hz
host heartbeat and the servo bus's wire time need."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_sim.sil import LockstepSil
from protocol import fishlink

from .helpers import acks as _acks
from .helpers import telemetry_between as _telemetry

ACCEPTED, REJECTED = 0, 1
REASON = fishlink.ENUMS["REASON"]
MODE = fishlink.ENUMS["MODE"]


def _set(sil, token, name, value):
    sil.send(sil.host_frame("PARAM_SET", token=token, index=-1, name=name, value_milli=int(round(value * 1000))))


def test_lowering_freq_max_slows_the_swim_already_running(tmp_path):
    """It went on at 0.95 Hz after FREQ_MAX = 0.5."""
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(3.0)
        _set(sil, 2, "FREQ_MAX", 0.5)
        sil.run_until(8.0)
        assert _acks(sil)[2].result == ACCEPTED
        late = _telemetry(sil, 5.0, 8.0)
        assert late and all(m.freq_mhz == 500 and m.mode == MODE["SYMMETRIC"] for m in late)
        truth = sil.plant.truth()
        window = truth["t"] > 5.0
        beat_hz = np.mean(truth["omega1"][window]) / (2 * math.pi)
        assert beat_hz == pytest.approx(0.5, abs=0.05)  # measured, not commanded
        assert any("limited to FREQ_MAX" in m.text for m in sil.messages("STATUS_TEXT"))


def test_lowering_theta2_max_limits_the_turn_already_running(tmp_path):
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.command("TURN", token=1, freq_mhz=1000, theta2_mrad=-1400)
        sil.run_until(3.0)
        _set(sil, 2, "THETA2_MAX", 0.5)
        sil.run_until(6.0)
        assert _acks(sil)[2].result == ACCEPTED
        late = _telemetry(sil, 4.5, 6.0)
        assert late and all(m.theta2_cmd_mrad == -500 for m in late)
        assert all(abs(m.theta2_mrad + 500) < 60 for m in late)  # motor 2 measured there (0.06 rad)


@pytest.mark.parametrize("name,value", [("FS_LINK_MS", 900), ("DXL_TIMEOUT_US", 300)])
def test_values_that_would_trip_a_healthy_fish_are_out_of_range(tmp_path, name, value):
    """FS_LINK_MS = 900 tripped LINK_LOSS 1.5 s after a SWIM (the SDK heartbeats at 1 Hz); DXL_TIMEOUT_US = 300,
    then its minimum, gave SERVO_COMM at once."""
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        _set(sil, 1, name, value)
        sil.run_until(1.5)
        ack = _acks(sil)[1]
        assert ack.result == REJECTED and ack.reason == REASON["OUT_OF_RANGE"]
