"""The firmware under the real MicroPython unix port, in lockstep with the plant and the device emulators
(hil_sim.sil): modes and transitions, the heading sampler against ground truth, heading control, failsafes,
parameters. Every run is deterministic in sim time."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from firmware_py import params as firmware_params
from hil_sim.plant import metrics
from hil_sim.sil import LockstepSil
from protocol import dxl, fishlink

from .helpers import ROOT

ACCEPTED, REJECTED, UNSUPPORTED = 0, 1, 2
REASON = fishlink.ENUMS["REASON"]
FAULT = fishlink.ENUMS["FAULT"]
MODE = fishlink.ENUMS["MODE"]


def wrap(x):
    return (np.asarray(x) + math.pi) % (2 * math.pi) - math.pi


def acks(sil):
    return {m.token: m for m in sil.messages("COMMAND_ACK")}


def telemetry_after(sil, t_s):
    return [m for t, m in sil.timed("TELEMETRY") if t >= t_s]


@pytest.fixture(scope="module")
def swim(tmp_path_factory):
    sil = LockstepSil(tmp_path_factory.mktemp("swim"), record_goals=True)
    try:
        sil.run_until(1.5)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(13.5)
        yield sil
    finally:
        sil.close()


def test_boot_heartbeat_and_spec_hash(swim):
    beats = swim.messages("HEARTBEAT")
    assert beats and all(b.spec_hash == fishlink.SPEC_HASH and b.sender == "FISH" for b in beats)
    assert "crankfish firmware ready" in [m.text for m in swim.messages("STATUS_TEXT")]


def test_symmetric_swimming_through_the_firmware(swim):
    ack = acks(swim)[1]
    assert (ack.result, ack.detail) == (ACCEPTED, "SYMMETRIC")
    tel = telemetry_after(swim, 3.0)
    assert all(m.mode == MODE["SYMMETRIC"] and m.freq_mhz == 1000 and m.fault_flags == 0 for m in tel)
    truth = swim.plant.truth()
    w = metrics.window(truth, 6.5, 13.5)
    assert metrics.path_speed_mps(w) == pytest.approx(0.32, rel=0.15)
    phase = wrap(w["theta1"] - w["theta2"])
    assert float(np.sqrt(np.mean(phase**2))) < 0.1  # theta1 = theta2 kept by the firmware
    reported = np.array([m.phase_error_mrad for m in tel]) / 1000
    assert np.max(np.abs(reported)) < 0.25
    assert swim.stream.lost_frames == 0 and swim.stream.counters.crc_errors == 0


def test_heading_samples_match_the_theta1_zero_crossings(swim):
    truth = swim.plant.truth()
    t, th1, psi = truth["t"], truth["theta1"], truth["psi"]
    turns = np.floor(th1 / (2 * math.pi))
    idx = np.nonzero(np.diff(turns) != 0)[0]
    crossings = t[idx + 1]
    samples = swim.messages("HEADING_SAMPLE")
    assert len(samples) >= 9
    period_s = 0.010
    for s in samples:
        ts = s.time_ms / 1000
        k = int(np.argmin(np.abs(crossings - ts)))
        assert abs(crossings[k] - ts) <= period_s, f"sample at {ts} s, crossing at {crossings[k]} s"
        # the heading interpolated at the crossing, against the true yaw there (noise-free IMU: quantisation
        # of 1/16 deg plus the IMU's 100 Hz refresh)
        true_psi = float(np.interp(ts, t, psi))
        assert abs(wrap(s.heading_mrad / 1000 - true_psi)) < 0.03


def test_mode_switches_do_not_make_the_servos_jump(tmp_path):
    with LockstepSil(tmp_path, record_goals=True) as sil:
        plan = [(1.5, "SWIM", {}), (5.0, "TURN", {"theta2_mrad": -1571}), (9.0, "HOLD_HEADING", {"target_mrad": 500}),
                (13.0, "SWIM", {}), (16.0, "STOP", {})]
        for k, (at, command, extra) in enumerate(plan):
            sil.command(command, at_s=at, token=10 + k, freq_mhz=1000, **extra)
        sil.run_until(18.5)
        got = acks(sil)
        assert [got[10 + k].result for k in range(len(plan))] == [ACCEPTED] * len(plan)
        goals = np.array(sil.goals)
        mode2, goal_pos, present = goals[:, 1], goals[:, 2], goals[:, 3]
        position = mode2 == 3
        # entering position mode, the goal starts where the motor is ...
        starts = np.nonzero(np.diff(position.astype(int)) == 1)[0] + 1
        assert len(starts) == 2  # TURN, and STOP's park (motor 2 to theta2 = 0)
        for k in starts:
            assert abs(goal_pos[k] - present[k]) <= 25
        # ... and then moves at most the slew limit (3 rad/s = 20 pulses per 10 ms cycle) per step
        steps = np.abs(np.diff(goal_pos))[position[1:] & position[:-1]]
        assert steps.max() <= 25
        truth = sil.plant.truth()
        assert np.max(np.abs(np.diff(truth["theta2"]))) < 0.02  # never more than 20 mrad in one ms
        end = metrics.window(truth, 17.5, 18.5)
        # stopped: no beat (a beat turns the crank 6.3 rad a second); what moves is the coast steering, the crank
        # a few tenths of a radian off straight (tests/test_safe_state.py)
        assert np.ptp(end["theta1"]) < 0.5 and np.max(np.abs(end["omega1"])) < 1.0


def test_illegal_commands_are_rejected_with_a_reason(swim):
    sil = swim
    t = sil.sim_us / 1e6
    sil.command("CLEAR_FAULT", token=20)
    sil.command("SWIM", token=21, freq_mhz=5000)
    sil.command("TURN", token=22, freq_mhz=1000, theta2_mrad=3000)
    sil.send(sil.host_frame("COMMAND", token=23, command=99))
    sil.run_until(t + 0.2)
    got = acks(sil)
    assert (got[20].result, got[20].reason) == (REJECTED, REASON["NOT_IN_FAILSAFE"])
    assert (got[21].result, got[21].reason) == (REJECTED, REASON["OUT_OF_RANGE"]) and "freq_hz" in got[21].detail
    assert (got[22].result, got[22].reason) == (REJECTED, REASON["OUT_OF_RANGE"])
    assert (got[23].result, got[23].reason) == (UNSUPPORTED, REASON["UNKNOWN_COMMAND"])


def heading_run(path, target, ki=0.0, source=0, duration=40.0):
    with LockstepSil(path, firmware_params={"HDG_KI": ki, "HDG_SOURCE": source}) as sil:
        sil.run_until(1.5)
        sil.command("HOLD_HEADING", token=1, freq_mhz=1000, target_mrad=int(target * 1000))
        sil.run_until(1.5 + duration)
        assert acks(sil)[1].result == ACCEPTED
        return sil.plant.truth(), sil.messages("HEADING_SAMPLE")


@pytest.mark.parametrize("target", [-1.71, 1.71])
def test_heading_p_control_converges_both_ways(tmp_path, target):
    truth, samples = heading_run(tmp_path, target)
    w = metrics.window(truth, 31.5, 41.5)
    error = target - float(np.mean(w["psi"]))
    # the paper's P loop settles off the target because the theta1 = 0 sample is biased by head recoil
    # (docs/design.md §3, erratum 5); the bias has one sign whatever the turn, so the error keeps its sign too
    assert 0.01 < abs(error) < 0.2
    if target == -1.71:
        assert error < 0  # as in the paper: mean -1.56 against the target -1.71
    assert np.std([s.error_mrad for s in samples[-8:]]) < 50  # settled: the sampled error is steady


def test_heading_pi_with_revolution_average_removes_the_error(tmp_path):
    target = -1.71
    truth, _ = heading_run(tmp_path, target, ki=0.3, source=1)
    w = metrics.window(truth, 31.5, 41.5)
    assert abs(target - float(np.mean(w["psi"]))) < 0.03


FAILSAFES = [
    ("link-loss", {"host_heartbeat": False}, None, "LINK_LOSS", 3.0, "link lost"),
    ("servo-comm", {}, "SIM_DXL_DROP=1", "SERVO_COMM", 0.5, "servo comm lost"),
    ("servo-overload", {}, "SIM_DXL1_HWERR=32", "SERVO_HW", 0.5, "servo hardware error"),
    ("imu-dropout", {}, "SIM_IMU_DROPOUT=1", "IMU_LOSS", 0.8, "IMU lost"),
    ("low-battery", {}, "SIM_BATT_SAG_V=3", "LOW_BATTERY", 2.6, "low battery"),
]


@pytest.mark.parametrize("name,options,fault,cause,within_s,text", FAILSAFES, ids=[f[0] for f in FAILSAFES])
def test_failsafe_trips_reports_and_holds(tmp_path, name, options, fault, cause, within_s, text):
    with LockstepSil(tmp_path, **options) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(3.0)
        if fault:
            sil.params.update([fault])
        t_fault = 1.0 if fault is None else 3.0
        sil.run_until(t_fault + within_s + 2.0)
        tel = sil.timed("TELEMETRY")
        tripped = [t for t, m in tel if m.mode == MODE["FAILSAFE"]]
        assert tripped, f"{name}: never entered FAILSAFE"
        assert tripped[0] - t_fault <= within_s + 0.15
        assert all(m.fault_flags & FAULT[cause] for t, m in tel if t >= tripped[0] + 0.2)
        assert any(text in m.text for m in sil.messages("STATUS_TEXT"))
        truth = sil.plant.truth()
        after = metrics.window(truth, tripped[0] + 1.2, tripped[0] + 2.0)
        assert np.max(np.abs(after["omega1"])) < 0.5  # propulsion stopped
        assert np.max(np.abs(wrap(after["theta2"]))) < 0.1  # motor 2 neutral
        # stays safe: a swim command is refused until the host clears the fault
        now = sil.sim_us / 1e6
        if fault:
            sil.command("CLEAR_FAULT", token=2)  # the fault is still there
            sil.run_until(now + 1.0)  # (servo-overload: the firmware reboots the servo and finds it again)
            assert acks(sil)[2].reason == REASON["FAULT_PRESENT"]
        sil.command("SWIM", token=3, freq_mhz=1000)
        sil.run_until(now + 1.2)
        assert (acks(sil)[3].result, acks(sil)[3].reason) == (REJECTED, REASON["FAILSAFE_ACTIVE"])
        assert text in acks(sil)[3].detail  # the refusal names the cause
        if fault:
            sil.params.update([fault.split("=")[0] + "=0"])
        sil.run_until(now + 2.5)
        sil.command("CLEAR_FAULT", token=4)
        sil.run_until(now + 3.5)
        assert acks(sil)[4].result == ACCEPTED, acks(sil)[4].detail
        sil.run_until(now + 4.0)
        after = telemetry_after(sil, now + 3.6)
        assert after and all(m.mode == MODE["IDLE"] and m.fault_flags == 0 for m in after)  # resumes only on command


def test_parameters_get_set_list_save_and_reload(tmp_path):
    with LockstepSil(tmp_path / "a") as sil:
        sil.run_until(1.0)
        sil.send(sil.host_frame("PARAM_GET", token=1, index=-1, name="HDG_KP"))
        sil.send(sil.host_frame("PARAM_SET", token=2, index=-1, name="HDG_KP", value_milli=3500))
        sil.send(sil.host_frame("PARAM_SET", token=3, index=-1, name="HDG_KP", value_milli=99000))
        sil.send(sil.host_frame("PARAM_SET", token=4, index=-1, name="NO_SUCH", value_milli=1))
        sil.send(sil.host_frame("PARAM_LIST", token=5))
        sil.send(sil.host_frame("PARAM_STORE", token=6, action="SAVE"))
        sil.run_until(1.5)
        values = sil.messages("PARAM_VALUE")
        first = next(v for v in values if v.token == 1)
        assert (first.fields["name"], first.value_milli, first.unit, first.type) == ("HDG_KP", 2000, "rad/rad", 2)
        got = acks(sil)
        assert got[2].result == ACCEPTED
        assert (got[3].result, got[3].reason) == (REJECTED, REASON["OUT_OF_RANGE"]) and "HDG_KP" in got[3].detail
        assert (got[4].result, got[4].reason) == (REJECTED, REASON["UNKNOWN_PARAM"])
        listed = [v for v in values if v.token == 5]
        n = len(firmware_params.TABLE)
        assert len(listed) == listed[0].count == n and len({v.fields["name"] for v in listed}) == n
        assert got[6].result == ACCEPTED
        saved = json.loads((tmp_path / "a" / "params.json").read_text())
        assert saved["HDG_KP"] == 3.5
    # a new boot with that file has the saved value
    with LockstepSil(tmp_path / "b", firmware_params=saved) as sil:
        sil.run_until(1.0)
        sil.send(sil.host_frame("PARAM_GET", token=7, index=-1, name="HDG_KP"))
        sil.run_until(1.2)
        assert next(v for v in sil.messages("PARAM_VALUE") if v.token == 7).value_milli == 3500


def test_the_same_firmware_runs_on_cpython(tmp_path):
    with LockstepSil(tmp_path, runtime="cpython") as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(4.0)
        assert acks(sil)[1].result == ACCEPTED
        assert telemetry_after(sil, 3.0)[-1].mode == MODE["SYMMETRIC"]
        assert math.hypot(sil.plant.x, sil.plant.y) > 0.4


def test_board_config_example_is_valid_json_with_every_port():
    from pathlib import Path

    import firmware_py

    config = json.loads((Path(firmware_py.__file__).parent / "boards" / "stm32h7_example.json").read_text())
    assert config["hal"] == "board" and set(config["ports"]) == {"dxl", "imu", "link"}


def _short_swim(path):
    with LockstepSil(path) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(4.0)
        truth = sil.plant.truth()
        # cycle_us is wall-clock CPU time, the one field that may differ
        return truth, [(t, {k: v for k, v in m.fields.items() if k != "cycle_us"}) for t, m in sil.timed("TELEMETRY")]


@pytest.mark.wall_clock
def test_lockstep_is_deterministic_even_with_the_machine_loaded(tmp_path):
    import subprocess
    import sys

    first = _short_swim(tmp_path / "a")
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        second = _short_swim(tmp_path / "b")
    finally:
        busy.kill()
        busy.wait(timeout=10)
    for key in ("x", "y", "psi", "theta1", "theta2", "tau1"):
        assert np.array_equal(first[0][key], second[0][key]), key
    assert first[1] == second[1]  # the same telemetry, frame for frame, at the same sim times


def test_lockstep_pairs_take_a_cpu_each_and_give_it_back(tmp_path):
    """The simulator's thread and its firmware share one CPU (they take turns); simulators side by side get
    different ones while there are CPUs to go round, then none (free to run anywhere); closing gives it back."""
    from hil_sim.server import CpuClaim

    cpus = sorted(os.sched_getaffinity(0))
    locks = tmp_path / "locks"  # a machine of its own: what other runs hold does not matter
    held = [CpuClaim(locks) for _ in cpus]
    assert sorted(c.cpu for c in held) == cpus
    extra = CpuClaim(locks)
    assert extra.cpu is None  # every CPU taken
    extra.pin()  # nothing to pin to: no error
    held[0].close()
    again = CpuClaim(locks)
    assert again.cpu == held[0].cpu  # given back
    for claim in (*held, again):
        claim.close()
    with LockstepSil(tmp_path / "run") as sil:
        sil.run_until(1.5)
        cpu = sil._cpu.cpu
        if cpu is not None:  # None when other runs on this machine hold every CPU: then nothing is pinned
            assert os.sched_getaffinity(sil.proc.pid) == {cpu}
            assert os.sched_getaffinity(sil._thread.native_id) == {cpu}
        assert sil.messages("HEARTBEAT")
    assert sil._cpu._fd is None  # its lock released with the simulator


def test_runs_of_quiet_milliseconds_give_what_1_ms_steps_give(tmp_path):
    """The lockstep server jumps over milliseconds where no reply, host frame, heartbeat or IMU update falls
    due (one compiled run of plant steps); recording the goals forces 1 ms steps. Same firmware, same
    inputs: the two trajectories and telemetry streams are identical."""
    runs = []
    for record_goals in (False, True):
        with LockstepSil(tmp_path / str(record_goals), record_goals=record_goals) as sil:
            sil.run_until(2.0)
            sil.command("SWIM", token=1, freq_mhz=1000)
            sil.command("TURN", at_s=3.0, token=2, freq_mhz=1000, theta2_mrad=-1200)
            sil.run_until(4.5)
            runs.append((sil.plant.truth(), [(t, {k: v for k, v in m.fields.items() if k != "cycle_us"})
                                             for t, m in sil.timed("TELEMETRY")], acks(sil)))
    (truth_a, tel_a, acks_a), (truth_b, tel_b, acks_b) = runs
    assert acks_a[1].result == ACCEPTED and acks_a[2].result == ACCEPTED
    assert abs(truth_a["psi"][-1]) > 0.05  # it swam and turned
    for key in ("x", "y", "psi", "theta1", "theta2", "tau1", "tau2"):
        assert np.array_equal(truth_a[key], truth_b[key]), key
    assert tel_a == tel_b


def test_boot_waits_for_servos_that_come_up_late_and_fails_on_silent_ones(tmp_path):
    """Servos powered with the board may answer late: the start-up is tried again for about a second. Servos
    that never answer leave the fish in FAILSAFE with the cause reported."""
    with LockstepSil(tmp_path / "late", faults=("SIM_DXL_DROP=1",)) as sil:
        sil.run_until(0.5)
        sil.params.update(["SIM_DXL_DROP=0"])  # the servos start answering half a second after power-up
        sil.run_until(2.5)
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert "crankfish firmware ready" in texts, texts
        assert sil.messages("TELEMETRY")[-1].mode == MODE["IDLE"]
    with LockstepSil(tmp_path / "silent", faults=("SIM_DXL_DROP=1",)) as sil:
        sil.run_until(2.5)
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert texts == ["boot: servo 1: no answer to ping"], texts
        last = sil.messages("TELEMETRY")[-1]
        assert last.mode == MODE["FAILSAFE"] and last.fault_flags & FAULT["SERVO_COMM"]


@pytest.mark.wall_clock
def test_real_time_gives_the_firmware_longer_reply_timeouts_unless_told(tmp_path):
    """In real time the SIL's firmware waits longer for the emulated devices than a board's (IMU 20 ms, servos
    10 ms, sil.REALTIME_REPLY_TIMEOUTS); firmware_params given win; a params file already stored in the folder is
    left as it is; lockstep keeps the firmware's own defaults."""
    import json

    from hil_sim import sil as silmod

    def stored(folder):
        path = folder / "params.json"
        return json.loads(path.read_text()) if path.exists() else None

    with LockstepSil(tmp_path / "a", realtime=True):
        assert stored(tmp_path / "a") == {"IMU_TIMEOUT_US": 20000, "DXL_TIMEOUT_US": 10000}
    with LockstepSil(tmp_path / "b", realtime=True, firmware_params={"DXL_TIMEOUT_US": 3000, "HDG_KP": 2.0}):
        assert stored(tmp_path / "b") == {"IMU_TIMEOUT_US": 20000, "DXL_TIMEOUT_US": 3000, "HDG_KP": 2.0}
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "params.json").write_text(json.dumps({"HDG_KP": 1.5}))
    with LockstepSil(tmp_path / "c", realtime=True):
        assert stored(tmp_path / "c") == {"HDG_KP": 1.5}
    with LockstepSil(tmp_path / "d"):
        assert stored(tmp_path / "d") is None
    assert silmod.REALTIME_REPLY_TIMEOUTS == {"IMU_TIMEOUT_US": 20000, "DXL_TIMEOUT_US": 10000}


@pytest.mark.wall_clock
def test_servos_stop_by_themselves_when_the_board_hangs(tmp_path):
    """The firmware arms each servo's Bus Watchdog (500 ms) once its cyclic traffic starts: if the board hangs
    mid-swim, the servos stop on their own. In real time (the plant on wall time), the firmware frozen. Each wait is
    for a state of the simulation, bounded, not a fixed sleep: beside a CPU-bound process the start takes longer."""
    import os
    import signal
    import time

    with LockstepSil(tmp_path, realtime=True) as sil:
        deadline = time.monotonic() + 30
        while "crankfish firmware ready" not in [m.text for m in sil.messages("STATUS_TEXT")]:
            assert time.monotonic() < deadline, [m.text for m in sil.messages("STATUS_TEXT")]
            time.sleep(0.05)
        sil.command("SWIM", token=1, freq_mhz=1000)
        swim_s = sil.sim_us / 1e6
        deadline = time.monotonic() + 30
        while True:  # swimming: motor 1 near 2 pi rad/s over its last half second (its speed swings with the tail)
            time.sleep(0.1)
            truth = sil.plant.truth()
            recent = truth["t"] > max(swim_s + 1.0, truth["t"][-1] - 0.5)
            if recent.sum() > 100 and np.mean(truth["omega1"][recent]) > 5.0:
                break
            assert time.monotonic() < deadline, (sil.sim_us / 1e6, float(np.mean(truth["omega1"][recent])))
        assert acks(sil)[1].result == ACCEPTED
        assert all(s.table.get("BUS_WATCHDOG") == 25 for s in sil.bus.servos)
        os.kill(sil.proc.pid, signal.SIGSTOP)
        try:
            frozen_at = sil.sim_us / 1e6
            deadline = time.monotonic() + 30
            while sil.sim_us / 1e6 < frozen_at + 1.5:
                assert time.monotonic() < deadline, sil.sim_us / 1e6
                time.sleep(0.05)
            truth = sil.plant.truth()
            after = truth["t"] > frozen_at + 1.0  # 0.5 s of silence, then the servos brake
            assert after.sum() > 200 and np.max(np.abs(truth["omega1"][after])) < 0.5
            assert all(s.table.get("BUS_WATCHDOG") == 255 for s in sil.bus.servos)  # tripped, as a real XC430
        finally:
            os.kill(sil.proc.pid, signal.SIGCONT)


def test_late_servo_replies_are_dropped_not_taken_for_the_next_answer(tmp_path):
    """Replies that come after the firmware's 3 ms timeout (a slow USB adapter, a busy host) must not pass
    for the answer to the next request: the master drops stale input before each instruction and takes only
    statuses of the expected length. A burst of late replies leaves the fish swimming, hardware clean."""
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.5)
        sil.command("SWIM", token=1, freq_mhz=1000)
        for k in range(8):  # eight bursts of 60 ms of replies 4 ms late, each over a slow read
            at = 3.0 + 0.5 * k
            sil.run_until(at)
            sil.params.update(["SIM_DXL_DELAY_MS=4"])
            sil.run_until(at + 0.06)
            sil.params.update(["SIM_DXL_DELAY_MS=0"])
        sil.run_until(8.0)
        tel = telemetry_after(sil, 2.5)
        assert all(m.mode == MODE["SYMMETRIC"] for m in tel), sorted({(m.mode, m.fault_flags) for m in tel})
        assert all(m.hw_error1 == 0 and m.hw_error2 == 0 for m in tel)
        assert tel[-1].dxl_errors > 10  # the late replies were seen and counted


_LATE_PTY_FIRMWARE = """
import json, os, select, struct, sys, threading, tty
config = json.load(open(sys.argv[sys.argv.index("--config") + 1]))
request_fifo, reply_fifo = config["clock_fifos"]
out, into = open(request_fifo, "wb", buffering=0), open(reply_fifo, "rb", buffering=0)
port = os.open(config["ports"]["dxl"]["path"], os.O_RDWR | os.O_NOCTTY)
tty.setraw(port)
ping = bytes.fromhex("PING")

def sync(kind, target_us, dxl_bytes):
    out.write(kind + struct.pack("<QIII", target_us, dxl_bytes, 0, 0))
    reply = b""
    while len(reply) < 9:
        reply += into.read(9 - len(reply))
    return struct.unpack_from("<Q", reply, 1)[0]

sync(b"T", 0, 0)
threading.Timer(0.2, os.write, (port, ping)).start()  # declared now, through the pty 0.2 s later
now_us = sync(b"W", 10000, len(ping))
print(json.dumps({"now_us": now_us, "reply_readable": bool(select.select([port], [], [], 0)[0])}), flush=True)
sync(b"T", 20000, len(ping))
sync(b"T", 30000, len(ping))  # held here (a firmware always asks for its next cycle) until the test ends
"""


def test_lockstep_waits_for_a_request_the_pty_delivers_late(tmp_path):
    """A pty passes bytes on through a kernel work queue, late on a busy machine: the simulator read its side
    before the request got there, answered it a round later, and two runs of one case differed (campaign local
    vs Dask). The clock request says how many bytes the firmware wrote: the simulator waits for them, and its
    reply is readable by the firmware when the clock answers."""
    root = tmp_path / "fake"
    (root / "firmware_py").mkdir(parents=True)
    (root / "firmware_py" / "__init__.py").write_text("")
    (root / "firmware_py" / "__main__.py").write_text(_LATE_PTY_FIRMWARE.replace("PING", dxl.encode_ping(1).hex()))
    with LockstepSil(tmp_path / "sil", runtime="cpython", firmware_root=root) as sil:
        sil.run_until(0.02, timeout_s=20)
        result = json.loads(sil.proc.stdout.readline())
        assert sil.lockstep_late == 0
    assert result["reply_readable"] and result["now_us"] < 10000, result  # stopped at the ping's status


def _alive(pid: int) -> bool:
    """Running or stopped (a zombie, killed and not yet reaped by whoever adopted it, is not alive)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.wall_clock
def test_the_firmware_process_dies_with_the_simulator(tmp_path):
    """Defect: a campaign killed as its worker started a case left that case's firmware blocked in open() on its
    clock FIFO for good (six such processes found after one test run). The firmware now goes with the process
    that started it, however it ends (here: the firmware stopped, the simulator gone with os._exit)."""
    script = (f"import os, signal, sys; sys.path.insert(0, {str(ROOT)!r})\n"
              "from hil_sim.sil import LockstepSil\n"
              f"sil = LockstepSil({str(tmp_path / 'sil')!r})\n"
              "os.kill(sil.proc.pid, signal.SIGSTOP)\n"
              "print(sil.proc.pid, flush=True)\n"
              "os._exit(0)\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    pid = int(out.stdout.split()[0])
    try:
        deadline = time.monotonic() + 10
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid)
    finally:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def test_lockstep_starts_the_firmware_before_the_plant_and_stops_it_if_the_plant_fails(tmp_path, monkeypatch):
    """In lockstep the firmware's process starts before the plant is made (its start, ~30 ms, runs beside numba's
    first compiled call; it then waits at its first clock request), and a plant that fails to build takes that
    process with it: the error comes through, no firmware (nor its pipes) is left behind."""
    import hil_sim.sil as sil_module

    started: list[subprocess.Popen] = []
    real_popen = subprocess.Popen

    def popen(*args, **kwargs):
        proc = real_popen(*args, **kwargs)
        started.append(proc)
        return proc

    def broken_plant(*args, **kwargs):
        assert len(started) == 1 and started[0].poll() is None  # the firmware is up already
        raise RuntimeError("plant: cannot be built")

    monkeypatch.setattr(sil_module.subprocess, "Popen", popen)
    monkeypatch.setattr(sil_module, "FishPlant", broken_plant)
    with pytest.raises(RuntimeError, match="plant: cannot be built"):
        LockstepSil(tmp_path)
    assert len(started) == 1 and started[0].poll() is not None  # killed and reaped
    assert started[0].stdout.closed and started[0].stderr.closed
