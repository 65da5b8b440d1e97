"""Firmware a fish can trust (issue 10): each defect found by trying the old firmware as a user would, now a
test. State reported is state measured; time is wrap-safe; the IMU is checked; the link cannot be starved or
fooled by an echo or a foreign spec; STOP always works; parameters are bounded at their wire resolution and act
at once; bad params files are reported and kept aside; the fault matrix passes."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from firmware_py.app import Firmware
from firmware_py.boot import check_config
from firmware_py.dxl2_full import FullReceiver
from firmware_py.hal import fake
from firmware_py.modes import MODE_FAILSAFE, MODE_SYMMETRIC
from hil_sim.sil import LockstepSil
from host_sdk import client
from protocol import dxl, fishlink

from .helpers import ROOT, acks, run_micropython, telemetry_between

ACCEPTED, REJECTED = 0, 1
REASON = fishlink.ENUMS["REASON"]
FAULT = fishlink.ENUMS["FAULT"]
MODE = fishlink.ENUMS["MODE"]
SERVO_STATE = fishlink.ENUMS["SERVO_STATE"]
IMU_HEALTH = fishlink.ENUMS["IMU_HEALTH"]


# -- truthful state ------------------------------------------------------------------------------------------
def test_a_tripped_bus_watchdog_is_seen_reported_and_re_armed(tmp_path):
    """Defect: after a 0.5 s+ stall the servos' Bus Watchdog refused goals forever while telemetry said
    SYMMETRIC. Now the trip shows in servo_state, the servos are re-armed, and motor 1 turns again."""
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(4.0)
        sil.params.update(["SIM_FW_STALL_MS=1500"])
        sil.run_until(9.0)
        assert sil.link_counters["stalls"] == 1
        tel = sil.timed("TELEMETRY")
        tripped = [t for t, m in tel if m.servo_state & SERVO_STATE["WATCHDOG_TRIPPED_1"]]
        assert tripped, "the tripped watchdog was never reported"
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert any("bus watchdog ran out: re-arming" in t for t in texts)
        late = telemetry_between(sil, tripped[-1] + 0.5, 9.0)
        assert late and all(m.mode == MODE["SYMMETRIC"] and m.servo_state == 3 and m.fault_flags == 0 for m in late)
        truth = sil.plant.truth()
        k = truth["t"] > 8.0
        assert np.mean(np.abs(truth["omega1"][k])) > 5.0  # motor 1 really turns again (~6.3 rad/s)


def test_a_jammed_motor_never_passes_for_swimming(tmp_path):
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(3.0)
        sil.params.update(["SIM_DXL1_STALL=1"])
        sil.run_until(5.0)
        tel = sil.timed("TELEMETRY")
        failsafe = [t for t, m in tel if m.mode == MODE["FAILSAFE"]]
        assert failsafe and failsafe[0] - 3.0 <= 1.0  # re-armed once within 0.5 s, then FAILSAFE
        assert all(m.fault_flags & FAULT["SERVO_STOPPED"] for t, m in tel if t > failsafe[0])
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert any(t.startswith("servo 1: not following its goal") for t in texts)
        assert any(t.startswith("failsafe: servo 1 stopped") for t in texts)


def test_boot_failure_names_the_hardware_error(tmp_path):
    """Defect: a servo refusing torque at boot was reported as 'write 64 failed'."""
    with LockstepSil(tmp_path, faults=("SIM_DXL1_HWERR=32",)) as sil:
        sil.run_until(2.5)
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert any(t.startswith("boot: servo 1: hardware error OVERLOAD") for t in texts), texts
        tel = sil.messages("TELEMETRY")
        assert tel and all(m.mode == MODE["FAILSAFE"] and m.fault_flags & FAULT["SERVO_HW"] for m in tel)


def test_the_configured_servo_ids_are_used(tmp_path):
    with LockstepSil(tmp_path, servo_ids=(7, 9)) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(3.0)
        assert acks(sil)[1].result == ACCEPTED
        assert telemetry_between(sil, 2.5, 3.0)[-1].freq_meas_mhz > 900
        assert [s.id for s in sil.bus.servos] == [7, 9]


@pytest.mark.parametrize("config,why", [
    ({"servo_ids": [1, 2, 3], "ports": {}}, "servo_ids: the fish has two servos"),
    ({"servo_ids": [1, 1]}, "distinct IDs"),
    ({"servo_ids": [1, 300]}, "not a DYNAMIXEL ID"),
    ({"hal": "moon"}, "hal: 'moon'"),
    ({"ports": {"dxl": {}, "imu": {}}}, "no 'link' port"),
])
def test_a_bad_board_config_is_refused_with_its_reason(tmp_path, config, why):
    assert why in check_config(config)
    path = tmp_path / "board.json"
    path.write_text(json.dumps(config))
    proc = run_micropython("-m", "firmware_py", "--config", str(path), timeout=30)
    assert proc.returncode == 2 and why in proc.stdout and "Traceback" not in proc.stdout + proc.stderr


# -- wrap-safe time ------------------------------------------------------------------------------------------
SteppedClock = fake.FakeClock  # a 30-bit microsecond tick the test moves (`t`), as a board's time.ticks_us


class SilentAfterBootImu(fake.FakeImu):
    silent = False

    def send(self, data):
        if not self.silent:
            super().send(data)


class HostLink(fake.FakeLink):
    """Frames from the host go in with give(); what the fish sent is decoded by the host codec."""

    def __init__(self):
        super().__init__()
        self.stream = fishlink.LinkStream()
        self.heard = []

    def send(self, data):
        super().send(data)
        self.heard += self.stream.feed(bytes(data))

    def give(self, frame):
        self._load(frame, len(frame))


def _stepped_fish(start_us, config=None):
    clock = SteppedClock(start_us)
    hal = fake.FakeHal()
    hal.clock = clock
    hal.ports = {"dxl": fake.FakeServos(clock), "imu": SilentAfterBootImu(), "link": HostLink()}
    fish = Firmware(hal, dict({"servo_ids": [1, 2]}, **(config or {})))
    fish.boot()
    return fish, clock, hal.ports


class SlowBootImu(fake.FakeImu):
    """A BNO055 silent for `boot_us` after its reset (the datasheet's 650 ms is typical, not a bound) that loses
    the acknowledgement of the first write after it, as a late reply on a busy UART is lost."""

    def __init__(self, clock, boot_us, answers=True):
        super().__init__()
        self.clock = clock
        self.boot_us = boot_us
        self.answers = answers
        self.reset_at = None
        self.writes_after_reset = 0

    def send(self, data):
        if self.reset_at is not None:
            if not self.answers or self.clock.ticks_diff(self.clock.ticks_us(), self.reset_at) < self.boot_us:
                return  # still booting: silent
            if data[1] == 0x00:
                self.writes_after_reset += 1
                if self.writes_after_reset == 1:
                    return  # the acknowledgement is lost
        if data[1] == 0x00 and data[2] == 0x3F and data[4] == 0x20:
            self.reset_at = self.clock.ticks_us()
        super().send(data)


@pytest.mark.parametrize("boot_ms", [650, 900])
def test_a_slow_imu_boot_or_a_lost_acknowledgement_is_not_a_boot_failure(boot_ms):
    """Defect: the firmware slept 700 ms after the BNO055's reset and gave up on the first write that went
    unanswered ("boot: IMU: write 62 failed", FAILSAFE at boot; seen in a board run beside a busy process)."""
    clock = SteppedClock(0)
    hal = fake.FakeHal()
    hal.clock = clock
    imu = SlowBootImu(clock, boot_ms * 1000)
    hal.ports = {"dxl": fake.FakeServos(clock), "imu": imu, "link": HostLink()}
    fish = Firmware(hal, {"servo_ids": [1, 2]})
    fish.boot()
    assert fish.commands.boot_error is None and fish.scheduler.mode != MODE_FAILSAFE
    assert imu.writes_after_reset == 5  # PWR_MODE twice (its first acknowledgement lost), PAGE_ID, SYS_TRIGGER, OPR


def test_an_imu_that_never_comes_back_from_its_reset_fails_the_boot_with_its_reason():
    clock = SteppedClock(0)
    hal = fake.FakeHal()
    hal.clock = clock
    hal.ports = {"dxl": fake.FakeServos(clock), "imu": SlowBootImu(clock, 0, answers=False), "link": HostLink()}
    fish = Firmware(hal, {"servo_ids": [1, 2]})
    fish.boot()
    assert fish.scheduler.mode == MODE_FAILSAFE and fish.failsafe.latched & FAULT["IMU_LOSS"]
    assert fish.commands.boot_error == "IMU: no BNO055 (chip id) after reset"
    assert 1_600_000 <= clock.t <= 1_800_000  # 650 ms, then a second of polling


class LossyWatchdogServos(fake.FakeServos):
    """Servos whose first `lost` statuses to a Bus Watchdog write (address 98) never reach the board."""

    def __init__(self, clock, lost):
        super().__init__(clock)
        self.lost = lost

    def send(self, data):
        if data[7] == dxl.INSTRUCTIONS["WRITE"] and data[8] == 98 and self.lost > 0:
            self.lost -= 1
            self.sent += 1
            return
        super().send(data)


def test_a_status_lost_while_arming_the_bus_watchdog_is_not_a_boot_failure():
    """Defect: arming the Bus Watchdog was tried once at boot (with its DXL_RETRIES): two statuses lost on a busy
    line ("boot: servo 1: bus watchdog failed", a board run beside busy processes) left the fish in FAILSAFE."""
    clock = SteppedClock(0)
    hal = fake.FakeHal()
    hal.clock = clock
    hal.ports = {"dxl": LossyWatchdogServos(clock, lost=2), "imu": SilentAfterBootImu(), "link": HostLink()}
    fish = Firmware(hal, {"servo_ids": [1, 2]})
    fish.boot()
    assert hal.ports["dxl"].lost == 0
    assert fish.commands.boot_error is None and fish.scheduler.mode != MODE_FAILSAFE


def test_a_fault_lasting_twenty_minutes_stays_latched_across_tick_wraps():
    """Defect: ticks compared without wrap handling: an IMU-loss failsafe cleared itself after 537 s and
    CLEAR_FAULT was accepted with the fault present; TELEMETRY.time_ms wrapped at 1073.7 s."""
    fish, clock, ports = _stepped_fish((1 << 30) - 5_000_000)  # the tick counter wraps 5 s in
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    for _ in range(20):
        fish.link.host_silent_ms = 0
        clock.t += 10_000
        fish.step(0.01)
    ports["imu"].silent = True
    for _ in range(100):
        fish.link.host_silent_ms = 0
        clock.t += 10_000
        fish.step(0.01)
    assert fish.scheduler.mode == MODE_FAILSAFE and fish.failsafe.latched & FAULT["IMU_LOSS"]
    for minute in range(20):  # twenty minutes in 1 s cycles: the 30-bit tick wraps at 1073.7 s
        for _ in range(60):
            clock.t += 1_000_000
            fish.step(1.0)
        assert fish.failsafe.active & FAULT["IMU_LOSS"], f"the fault cleared itself after {minute + 1} min"
        assert fish.scheduler.mode == MODE_FAILSAFE
    ports["link"].give(fishlink.encode("COMMAND", seq=1, token=5, command="CLEAR_FAULT"))
    clock.t += 10_000
    fish.step(0.01)
    ack = [m for m in ports["link"].heard if m.name == "COMMAND_ACK" and m.token == 5]
    assert ack and (ack[0].result, ack[0].reason) == (REJECTED, REASON["FAULT_PRESENT"])
    tel = [m for m in ports["link"].heard if m.name == "TELEMETRY"]
    assert tel[-1].time_ms == pytest.approx(fish.uptime.ms(), abs=1100) and tel[-1].time_ms > 1_200_000
    times = [m.time_ms for m in tel]
    assert times == sorted(times)  # never wrapped back at 1073.7 s


def _swim_cycles(fish, clock, cycles):
    for _ in range(cycles):
        fish.link.host_silent_ms = 0
        clock.t += 10_000
        fish.step(0.01)
        assert fish.scheduler.mode == MODE_SYMMETRIC, fish.failsafe.cause


def test_a_servo_request_delivered_late_does_not_make_every_later_reply_stale():
    """Defect: one state request that reached the servos 20 ms late (the board or a USB adapter busy between
    the time stamp and the send) moved the freshness baseline, so every prompt reply after it was taken for a
    stale one and the fish went to FAILSAFE SERVO_COMM 25 cycles later (seen on CI with sim serve)."""
    fish, clock, ports = _stepped_fish(1_000_000)
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    _swim_cycles(fish, clock, 30)
    servos = ports["dxl"]
    servos._us += 20_000  # the servo's clock reads 20 ms more at this request: it took it 20 ms late
    _swim_cycles(fish, clock, 1)
    servos._us -= 20_000
    _swim_cycles(fish, clock, 100)
    assert fish.master.late == 0 and fish.master.consecutive_failures == 0


def test_a_wrong_freshness_baseline_is_taken_again_not_kept():
    """A servo clock that jumped back 20 ms (or a baseline taken from a delayed first reply) makes prompt
    replies look stale; REBASE_LATE of them in a row re-take the baseline well before FS_SERVO_MISS, while a
    reply more than LATE_MS older than a good baseline is still dropped."""
    from firmware_py.dxl_master import LATE_MS, REBASE_LATE

    fish, clock, ports = _stepped_fish(1_000_000)
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    _swim_cycles(fish, clock, 30)
    master = fish.master
    servos = ports["dxl"]
    servos._us -= 20_000
    _swim_cycles(fish, clock, 100)
    assert master.rebased == 2 and master.late == 2 * REBASE_LATE
    assert master.consecutive_failures == 0 and all(master.fresh)
    late = master.late
    servos._us -= (LATE_MS + 1) * 1000  # one reply older than the baseline by more than LATE_MS: dropped
    fish.link.host_silent_ms = 0
    clock.t += 10_000
    fish.step(0.01)
    assert master.late > late


def _swimming_with_an_imu(cycles):
    """A fish on the fakes with a live IMU, swimming for `cycles` cycles of 10 ms: (fish, clock, ports)."""
    fish, clock, ports = _stepped_fish(0)
    ports["imu"] = fake.FakeImu()
    fish.imu.port = ports["imu"]
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    _swim_cycles(fish, clock, cycles)
    return fish, clock, ports


def test_the_telemetry_does_one_job_a_cycle_and_keeps_its_rates():
    """TELEMETRY's fields are filled in one cycle and the frame sent in the next, a heading sample's frame likewise,
    the heartbeat is one job: at 100 Hz no cycle sends more than one frame, none sends one in a cycle that took a
    heading sample or read the IMU's calibration, and over 10 s TELEMETRY keeps 10 Hz (each frame 80-120 ms after
    the last: a slow cycle and a frame waiting to be sent delay it), HEARTBEAT 1 Hz, and every heading sample is
    published. Each TELEMETRY carries the motor angle and uptime of the cycle before the one that sent it. A loop of
    10 Hz (no cycles to spare) sends every frame due."""
    from firmware_py.units import pulses_to_mrad, wrap_pulses

    fish, clock, ports = _swimming_with_an_imu(50)
    heard = ports["link"].heard
    sampler = fish.scheduler.sampler
    samples0 = sampler.count
    theta1 = {}  # uptime (ms) -> motor 1's angle as TELEMETRY reports it, each cycle
    start = len(heard)
    for _ in range(1000):
        n, count = len(heard), sampler.count
        calibration = fish.cycle % 100 == 50
        _swim_cycles(fish, clock, 1)
        assert len(heard) - n <= 1, [m.name for m in heard[n:]]
        if sampler.count != count or calibration:
            assert len(heard) == n, (heard[n].name, "sent in a slow cycle")
        theta1[fish.uptime.ms()] = pulses_to_mrad(wrap_pulses(fish.master.pos[0]))
    names = [m.name for m in heard[start:]]
    tel = [m for m in heard[start:] if m.name == "TELEMETRY"]
    times = np.array([m.time_ms for m in tel])
    assert len(tel) in (99, 100, 101) and np.all((np.diff(times) >= 80) & (np.diff(times) <= 120))
    assert names.count("HEARTBEAT") == 10
    assert names.count("HEADING_SAMPLE") == sampler.count - samples0 >= 9
    assert all(m.theta1_mrad == theta1[m.time_ms] for m in tel)  # the filling cycle's state, with its time
    # the other two, written in place too: the spec's hash and the uptime; each sample's count, in order
    beats = [m for m in heard[start:] if m.name == "HEARTBEAT"]
    assert all(m.spec_hash == fishlink.SPEC_HASH and m.mode == MODE_SYMMETRIC and m.fault_flags == 0 for m in beats)
    assert len(beats) == 10 and np.all(np.diff([m.uptime_ms for m in beats]) == 1000)
    counts = [m.sample_count for m in heard[start:] if m.name == "HEADING_SAMPLE"]
    assert counts == list(range(samples0 + 1, sampler.count + 1))
    fish, clock, ports = _stepped_fish(0)
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    for _ in range(30):
        fish.link.host_silent_ms = 0
        clock.t += 100_000
        fish.step(0.1)
    names = [m.name for m in ports["link"].heard]
    assert names.count("TELEMETRY") >= 29 and names.count("HEARTBEAT") == 3


@pytest.mark.parametrize("phase", range(10))
def test_no_frame_sent_after_an_ack_shows_the_state_before_the_command(phase):
    """TELEMETRY's status is taken a cycle or two before its frame goes out, HEARTBEAT's one: a STOP that comes in
    between (at each of the ten cycles of a telemetry period) makes the fish take that state again, so every
    TELEMETRY and HEARTBEAT sent after the STOP's ACK says IDLE (a host reads the mode it set from the next frame)."""
    fish, clock, ports = _swimming_with_an_imu(95 + phase)  # the stop lands beside the first heartbeat (950 ms) too
    ports["link"].give(fishlink.encode("COMMAND", seq=1, token=9, command="STOP"))
    for _ in range(30):
        fish.link.host_silent_ms = 0
        clock.t += 10_000
        fish.step(0.01)
    heard = ports["link"].heard
    ack = next(k for k, m in enumerate(heard) if m.name == "COMMAND_ACK" and m.token == 9)
    assert heard[ack].result == fishlink.ENUMS["RESULT"]["ACCEPTED"]
    after = [m for m in heard[ack + 1:] if m.name in ("TELEMETRY", "HEARTBEAT")]
    assert sum(m.name == "TELEMETRY" for m in after) >= 2
    assert all(m.mode == MODE["IDLE"] for m in after), [(m.name, m.mode) for m in after]


def test_a_status_taken_again_after_an_ack_keeps_the_servo_latch():
    """A watchdog seen tripped (and re-armed) is handed to TELEMETRY at its status job; if an ACK then makes the
    frame take its status again, the trip is still in the servo_state it sends."""
    fish, clock, ports = _stepped_fish(0)
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    _swim_cycles(fish, clock, 60)
    tel, heard = fish.telemetry, ports["link"].heard
    tel.flush()
    fish.supervisor.faults_seen = 4 | 2  # servo 1's watchdog seen tripped, servo 2's torque seen off
    tel.fill_status()
    tel.fill_measured()
    tel._filled = tel.tel
    fish.outbox.acks_sent += 1  # an ACK went out in between
    tel._send_filled()
    assert heard[-1].name == "TELEMETRY" and heard[-1].servo_state == (1 | 4)  # servo 1 on, tripped; servo 2 off


def test_heading_samples_in_consecutive_cycles_are_all_published():
    """A sample's frame takes three cycles; motor 1 crossing theta1 = 0 in each of five cycles in a row (a motor
    held at the crossing, or an encoder glitch) sends each waiting frame before the next sample: every sample is
    published once, in order, with its own count, and TELEMETRY goes on."""
    fish, clock, ports = _swimming_with_an_imu(150)
    heard = ports["link"].heard
    servos = ports["dxl"]
    start, count = len(heard), fish.scheduler.sampler.count
    for _ in range(5):  # each cycle's position a turn past the last one's: one crossing a cycle
        servos.pos1 += 4096 - 41
        _swim_cycles(fish, clock, 1)
    _swim_cycles(fish, clock, 20)
    assert fish.scheduler.sampler.count == count + 5
    counts = [m.sample_count for m in heard[start:] if m.name == "HEADING_SAMPLE"]
    assert counts == list(range(count + 1, count + 6))
    assert sum(m.name == "TELEMETRY" for m in heard[start:]) >= 2


def test_telemetry_written_in_place_is_what_the_message_packs():
    """The fish writes TELEMETRY's fields where they lie in its payload (put_u8/u16/i16 at the generated offsets,
    each saturating): the payload decodes as the fields the old fill set on the message object, with its explicit
    saturations and masks, here with values at and beyond the fields' ranges (a servo's velocity of 2**31 - 1, a
    yaw rate of 40000, counters past 2**16, a cycle of 70 ms)."""
    from firmware_py.dxl_master import MOTOR2_HOMING_OFFSET
    from firmware_py.gen import fishlink_msgs as fl
    from firmware_py.units import (
        pulses_to_mrad,
        q8_to_mrad,
        to_i16,
        velocity_lsb_to_mhz,
        velocity_lsb_to_mradps,
        wrap_pulses,
    )

    rng = np.random.default_rng(5)
    fish, clock, ports = _stepped_fish(0)
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    _swim_cycles(fish, clock, 250)  # two tail beats: a beat measured
    m, imu, sch, tel = fish.master, fish.imu, fish.scheduler, fish.telemetry
    period_us = sch.sampler.period_us
    assert period_us > 0
    for trial in range(40):
        m.pos[0], m.pos[1] = (int(v) for v in rng.integers(-2**31, 2**31, 2))
        m.vel[0] = int(rng.choice([2**31 - 1, -2**31, 0, -5, 262, int(rng.integers(-3000, 3000))]))
        m.vel[1] = int(rng.integers(-2**31, 2**31))
        m.load[0], m.load[1] = (int(v) for v in rng.integers(-1000, 1001, 2))
        imu.yaw_rate_mradps = int(rng.choice([40000, -40000, int(rng.integers(-32768, 32768))]))
        imu.errors = int(rng.integers(0, 200000))
        fish.overruns = int(rng.integers(0, 200000))
        fish.cycle_us = int(rng.choice([70000, int(rng.integers(0, 65536))]))
        sch.phase_error_pulses = int(rng.integers(-2048, 2048))
        sch.theta2_cmd_q8 = int(rng.integers(-200000, 200000))
        sch.sampler.period_us = 0 if trial % 2 else period_us  # no beat measured: motor 1's speed
        tel.fill_status()
        tel.fill_measured()
        got = fl.Telemetry()
        got.unpack_from(tel.tel.payload, 0)
        beat = sch.sampler.beat_mhz()
        want = {
            "time_ms_hi": fish.uptime.hi, "time_ms_lo": fish.uptime.lo, "cycle_hi": fish.cycles_hi,
            "cycle_lo": fish.cycles_lo, "mode": sch.mode, "fault_flags": fish.failsafe.flags(),
            "theta1_mrad": pulses_to_mrad(wrap_pulses(m.pos[0])),
            "theta2_mrad": pulses_to_mrad(wrap_pulses(m.pos[1] - MOTOR2_HOMING_OFFSET)),
            "omega1_mradps": to_i16(velocity_lsb_to_mradps(m.vel[0])),
            "omega2_mradps": to_i16(velocity_lsb_to_mradps(m.vel[1])),
            "load1_permille": m.load[0], "load2_permille": m.load[1], "voltage_mv": fish.failsafe.voltage_mv,
            "heading_mrad": imu.heading_mrad, "yaw_rate_mradps": max(-32768, min(32767, imu.yaw_rate_mradps)),
            "sample_heading_mrad": tel.sample_heading_mrad, "theta2_cmd_mrad": to_i16(q8_to_mrad(sch.theta2_cmd_q8)),
            "freq_mhz": sch.freq_mhz,
            "freq_meas_mhz": to_i16((beat if m.vel[0] >= 0 else -beat) if beat >= 0 else velocity_lsb_to_mhz(m.vel[0])),
            "phase_error_mrad": pulses_to_mrad(sch.phase_error_pulses),
            "dxl_errors": (m.timeouts + m.errors + m.stale + m.late + m.rx.crc_errors) & 0xFFFF,
            "imu_errors": imu.errors & 0xFFFF, "link_errors": fish.link.rx.crc_errors & 0xFFFF,
            "link_discarded": fish.link.discarded() & 0xFFFF, "loop_overruns": fish.overruns & 0xFFFF,
            "cycle_us": min(fish.cycle_us, 65535), "hw_error1": m.hw_error[0] & 0xFF,
            "hw_error2": m.hw_error[1] & 0xFF, "servo_state": 3, "imu_health": fish.imu_monitor.health,
            "imu_calib": imu.calib, "auth_rejected": fish.auth.rejected,
        }
        assert {k: getattr(got, k) for k in want} == want


def test_uptime_wraps_at_2_to_the_32():
    fish, clock, ports = _stepped_fish(0, {"uptime_start_ms": 2**32 - 1500})
    for _ in range(30):
        fish.link.host_silent_ms = 0
        clock.t += 100_000
        fish.step(0.1)
    beats = [m.uptime_ms for m in ports["link"].heard if m.name == "HEARTBEAT"]
    assert beats[0] >= 2**32 - 1500 and beats[-1] < 3000  # u32 on the wire: wraps at 2**32, not 2**30


def test_telemetry_time_runs_on_across_the_tick_wrap_in_sil(tmp_path):
    with LockstepSil(tmp_path, clock_offset_us=(1 << 30) - 2_000_000) as sil:
        sil.run_until(4.0)
        times = [m.time_ms for m in sil.messages("TELEMETRY")]
    steps = np.diff(times)
    assert len(times) > 25 and np.all((steps > 50) & (steps < 150))  # 10 Hz, straight through the wrap at 2 s


# -- IMU health ------------------------------------------------------------------------------------------------
def test_imu_calibration_and_health_are_reported(tmp_path):
    """CALIB_STAT as the chip has it (read once a second), then a frozen IMU. The magnetometer's level rises as
    the heading sweeps (60 deg of it for level 1, about 3.5 s into straight swimming) and then holds (120 deg
    for level 2: straight swimming never covers it), so the window compared is after that."""
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(6.0)
        chip_calib = sil.imu.pages[0][0x35]  # CALIB_STAT as the chip has it now
        sil.params.update(["SIM_IMU_FREEZE=1"])
        sil.run_until(7.5)
        before = telemetry_between(sil, 5.0, 6.0)
        assert (chip_calib >> 2) & 0x0F == 0x0F  # gyro and accelerometer calibrated (the magnetometer: by use)
        assert all(m.imu_calib == chip_calib and m.imu_health == IMU_HEALTH["OK"] for m in before), (
            chip_calib, [(m.time_ms, m.imu_calib, m.imu_health) for m in before])  # as measured
        after = telemetry_between(sil, 7.0, 7.5)
        assert after and all(m.imu_health == IMU_HEALTH["FROZEN"] and m.fault_flags & FAULT["IMU_FROZEN"]
                             for m in after)
        assert all(m.mode == MODE["SYMMETRIC"] for m in after)  # straight swimming does not steer by it
        sil.command("HOLD_HEADING", token=2, freq_mhz=1000, target_mrad=0)
        sil.run_until(8.0)
        assert (acks(sil)[2].result, acks(sil)[2].detail) == (REJECTED, "no trusted IMU heading")


# -- the link ---------------------------------------------------------------------------------------------------
def test_a_false_long_header_does_not_hold_back_the_command_behind_it(tmp_path):
    """Defect: a false 5-byte header of a long message held back the valid frames behind it for ~1.5 s."""
    with LockstepSil(tmp_path, host_heartbeat=False) as sil:
        sil.run_until(1.0)
        false_header = bytes((0xA5, 0x5A, 24, 0, 0, 4))  # PARAM_SET: 32 bytes expected
        sil.send(false_header + sil.host_frame("COMMAND", token=1, command="SWIM", freq_mhz=1000))
        sil.run_until(1.05)
        got = acks(sil)
        assert 1 in got and got[1].result == ACCEPTED  # within 50 ms, not after the next frames came


def test_every_discarded_byte_is_counted(tmp_path):
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.params.update(["SIM_LINK_GARBAGE_BPS=20000"])
        sil.run_until(3.0)
        sil.params.update(["SIM_LINK_GARBAGE_BPS=0"])
        sil.run_until(3.3)
        injected = sil.link_counters["garbage"] - sil.link_counters["dropped"]
        last = sil.messages("TELEMETRY")[-1]
        assert 39_000 < injected < 41_000 and last.link_discarded == pytest.approx(injected, abs=64)
        assert last.mode == MODE["IDLE"] and last.fault_flags == 0


def test_a_foreign_spec_host_is_refused_but_stop_always_works(tmp_path):
    """Defect: a HEARTBEAT with a foreign spec hash was ignored and the commands after it obeyed."""
    with LockstepSil(tmp_path, host_heartbeat=False) as sil:
        sil.run_until(1.0)
        beat = dict(spec_version_major=9, spec_version_minor=9, spec_hash=fishlink.SPEC_HASH ^ 1)
        sil.send(sil.host_frame("HEARTBEAT", **beat))
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.send(sil.host_frame("PARAM_SET", token=2, index=-1, name="HDG_KP", value_milli=3000))
        sil.command("STOP", token=3)
        sil.run_until(1.5)
        got = acks(sil)
        assert (got[1].result, got[1].reason) == (REJECTED, REASON["SPEC_MISMATCH"])
        assert (got[2].result, got[2].reason) == (REJECTED, REASON["SPEC_MISMATCH"])
        assert got[3].result == ACCEPTED
        assert any("host speaks fishlink 9.9" in m.text for m in sil.messages("STATUS_TEXT"))
        sil.send(sil.host_frame("HEARTBEAT", spec_version_major=fishlink.VERSION[0],
                                spec_version_minor=fishlink.VERSION[1], spec_hash=fishlink.SPEC_HASH))
        sil.command("SWIM", token=4, freq_mhz=1000)
        sil.run_until(2.0)
        assert acks(sil)[4].result == ACCEPTED


def test_stop_is_accepted_in_failsafe_and_the_fault_stays_latched(tmp_path):
    """Defect: STOP was refused in FAILSAFE ("FAILSAFE_ACTIVE")."""
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(2.0)
        sil.params.update(["SIM_DXL1_HWERR=32"])
        sil.run_until(3.0)
        sil.command("STOP", token=2)
        sil.run_until(3.5)
        assert (acks(sil)[2].result, acks(sil)[2].detail) == (ACCEPTED, "stopped; failsafe stays latched")
        tel = telemetry_between(sil, 3.2, 3.5)
        assert tel and all(m.mode == MODE["FAILSAFE"] and m.fault_flags & FAULT["SERVO_HW"] for m in tel)


# -- parameters ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fish(tmp_path_factory):
    with client.connect(f"sim://?workdir={tmp_path_factory.mktemp('params')}") as f:
        yield f


@pytest.mark.parametrize("name", ["HDG_I_MAX", "THETA2_MAX"])
def test_a_parameter_can_be_set_to_its_own_maximum(fish, name):
    """Defect: 1.5708 went as 1571 milli-units and was refused against 1.571."""
    stored = fish.params.set(name, 1.5708)  # accepted: its own maximum at the wire's resolution (1e-3)
    assert stored == pytest.approx(1.5708, abs=5e-4) and fish.params.get(name) == stored


def test_set_returns_the_stored_value(fish):
    assert fish.params.set("HDG_KP", 2.00049) == 2.0  # what travels is milli-units
    assert fish.params.set("LOOP_HZ", 100) == 100


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_values_name_the_parameter(fish, value):
    with pytest.raises(ValueError, match="HDG_KP: .* is not a finite number"):
        fish.params.set("HDG_KP", value)


def test_timing_parameters_act_at_once(tmp_path):
    """Defect: DXL_TIMEOUT_US (and LOOP_HZ, DXL_RETRIES, IMU_TIMEOUT_US) were accepted but acted only after a
    restart. A 1.5 ms reply delay is fine with the default 3 ms timeout, fatal with 1 ms set at run time."""
    with LockstepSil(tmp_path, faults=("SIM_DXL_DELAY_MS=1.5",)) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(2.0)
        assert all(m.mode == MODE["SYMMETRIC"] for m in telemetry_between(sil, 1.5, 2.0))
        sil.send(sil.host_frame("PARAM_SET", token=2, index=-1, name="LOOP_HZ", value_milli=50000))
        sil.run_until(3.0)
        cycles = [m.cycle for m in telemetry_between(sil, 2.5, 3.0)]
        assert (cycles[-1] - cycles[0]) / 0.4 == pytest.approx(50, rel=0.15)  # 50 Hz now
        sil.send(sil.host_frame("PARAM_SET", token=3, index=-1, name="DXL_TIMEOUT_US", value_milli=1_000_000))
        sil.run_until(5.0)
        assert acks(sil)[3].result == ACCEPTED
        assert telemetry_between(sil, 4.5, 5.0)[-1].fault_flags & FAULT["SERVO_COMM"]


@pytest.mark.parametrize("content,why", [
    ('{"HDG_KP": 2.5, "FS_LIN', "not valid JSON"),
    ("[1, 2]", "not a JSON object"),
])
def test_a_bad_params_file_is_reported_and_kept_aside(tmp_path, content, why):
    """Defect: a truncated params file silently fell back to defaults (and the next save overwrote it)."""
    (tmp_path / "params.json").write_text(content)
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.5)
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
    assert any(t.startswith("params.json: " + why) for t in texts), texts
    assert "params.json: defaults used, kept as .bad" in texts
    assert (tmp_path / "params.json.bad").read_text() == content
    assert "crankfish firmware ready" in texts


def test_an_out_of_range_entry_keeps_its_default_and_says_so(tmp_path):
    (tmp_path / "params.json").write_text('{"HDG_KP": 99, "HDG_KI": 0.5}')
    with LockstepSil(tmp_path) as sil:
        sil.run_until(1.5)
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        sil.send(sil.host_frame("PARAM_GET", token=1, index=-1, name="HDG_KI"))
        sil.send(sil.host_frame("PARAM_GET", token=2, index=-1, name="HDG_KP"))
        sil.run_until(1.7)
        values = {m.token: m.value_milli for m in sil.messages("PARAM_VALUE")}
    assert "params.json: HDG_KP outside [0.0, 20.0]: default" in texts, texts
    assert values == {1: 500, 2: 2000}


# -- the servo receiver --------------------------------------------------------------------------------------------
def test_dxl_receiver_keeps_a_real_frame_hidden_behind_a_false_header():
    """Defect: FullReceiver(256) fed 64-byte reads could drop the start of a real frame hidden behind a false
    header (its largest frame equalled its buffer)."""
    false = b"\xff\xff\xfd\x00\x01\xf0\x00"  # claims a 247-byte status
    real = dxl.encode_status(1, 0, bytes(range(40)))
    stream = false + bytes(200) + false + real + bytes(30)

    class Port:
        def __init__(self):
            self.data = stream

        def recv_into(self, buf):
            n = min(64, len(buf), len(self.data))
            buf[:n] = self.data[:n]
            self.data = self.data[n:]
            return n

    rx = FullReceiver(256)
    port = Port()
    found = []
    while rx.fill(port):
        while rx.poll_packet() > 0:
            found.append(bytes(rx.packet[rx.params_start : rx.params_start + rx.params_len]))
    assert found == [bytes(range(40))] and rx.overflows == 0


def test_a_state_reply_that_comes_by_the_timeout_is_taken():
    """Defect: a status that arrived as the wait for it timed out was read by the idle re-poll and dropped, and
    the read counted as a timeout (a retry, or a servo-comm fault, for a reply that came)."""
    from firmware_py.dxl_master import ServoMaster
    from firmware_py.gen.dxl_consts import INST_SYNC_READ

    class LateServos(fake.FakeServos):
        """The state read's replies come only when the master's wait has timed out."""

        held = None

        def send(self, data):
            fake.FakeServos.send(self, data)
            if data[7] == INST_SYNC_READ:
                self.held, self.n = self.n, 0

        def wait(self, timeout_us):
            if self.held is not None:
                self.n, self.held = self.held, None  # in the buffer now...
            return False  # ...but the wait itself ran out

    clock = fake.FakeClock()
    master = ServoMaster(LateServos(clock), clock, (1, 2), 3000, 0)
    master.request_state()
    assert master.collect_state() is True
    assert master.timeouts == 0 and list(master.fresh) == [True, True] and master.consecutive_failures == 0
    assert list(master.vel) == [262, 262]


# -- bounded memory --------------------------------------------------------------------------------------------
def test_a_long_run_keeps_bounded_truth_and_messages(tmp_path):
    """Defect: `sim serve` grew by ~150 KB/s (ground truth kept in memory)."""
    with LockstepSil(tmp_path, history_s=2.0, max_messages=50) as sil:
        sil.run_until(2.0)
        rows_2s = len(sil.plant.history)
        sil.run_until(12.0)
        assert len(sil.plant.history) <= 2 * rows_2s + 18 * 1000  # never more than twice the window
        assert len(sil.messages()) == 50 and sil.received_count > 120  # 10 Hz telemetry + heartbeats
        new, count = sil.messages_since(sil.received_count - 5)
        assert len(new) == 5 and count == sil.received_count


# -- the matrix -----------------------------------------------------------------------------------------------------
@pytest.mark.wall_clock
def test_the_fault_matrix_passes(tmp_path):
    out = tmp_path / "matrix.json"
    code = "import sys; from host_sdk.cli import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", code, "sim", "matrix", "--json", str(out)], capture_output=True,
                          text=True, timeout=600, cwd=str(ROOT))
    rows = json.loads(out.read_text())
    assert len(rows) >= 20 and {"name", "passed", "expected", "observed"} <= set(rows[0])
    failed = [f"{r['name']}: {r['observed']}" for r in rows if not r["passed"]]
    assert proc.returncode == 0 and not failed, failed
    names = {r["name"] for r in rows}
    for case in ("link-echo", "link-garbage-150k", "fw-stall-1500ms", "tick-wrap-imu-loss", "motor1-jam",
                 "imu-freeze-heading", "mag-disturbance-heading", "dxl-loss-30", "motor1-brownout"):
        assert case in names
    assert "of" in proc.stdout and f"{len(rows)} of {len(rows)} cases passed" in proc.stdout


# -- real time ---------------------------------------------------------------------------------------------------
@pytest.mark.wall_clock
def test_a_sigstop_of_1_5_s_while_swimming_ends_swimming_again_or_in_a_reported_failsafe(tmp_path):
    """In real time the firmware process is frozen 1.5 s mid-swim (a hung board): the servos stop by
    themselves; afterwards the fish either swims again with motor 1 really turning, or is in FAILSAFE with
    its cause. Never a swimming mode over a standing motor."""
    import os
    import signal
    import time

    with LockstepSil(tmp_path, realtime=True) as sil:
        deadline = time.monotonic() + 30
        while "crankfish firmware ready" not in [m.text for m in sil.messages("STATUS_TEXT")]:
            assert time.monotonic() < deadline, [m.text for m in sil.messages("STATUS_TEXT")]
            time.sleep(0.05)
        sil.command("SWIM", token=1, freq_mhz=1000)
        time.sleep(1.5)
        os.kill(sil.proc.pid, signal.SIGSTOP)
        try:
            time.sleep(1.5)
        finally:
            os.kill(sil.proc.pid, signal.SIGCONT)
        resumed = sil.sim_us / 1e6
        time.sleep(2.5)
        tel = [m for t, m in sil.timed("TELEMETRY") if t > resumed + 1.0]
        assert tel, "no telemetry after the stall"
        last = tel[-1]
        truth = sil.plant.truth()
        turning = float(np.mean(np.abs(truth["omega1"][truth["t"] > resumed + 1.5])))
        if last.mode == MODE["FAILSAFE"]:
            assert last.fault_flags and any(m.text.startswith("failsafe: ") for m in sil.messages("STATUS_TEXT"))
        else:
            assert last.mode == MODE["SYMMETRIC"] and turning > 4.0, (last, turning)
            assert any("re-arming" in m.text for m in sil.messages("STATUS_TEXT"))


@pytest.mark.wall_clock
def test_sim_serve_answers_commands_through_100_kb_per_s_of_garbage(tmp_path):
    """Defect: random bytes at 20 kB/s started to block valid commands, at 75 kB/s none got through."""
    import signal
    import time

    link = tmp_path / "fish0"
    serve = subprocess.Popen([sys.executable, "-m", "host_sdk.cli", "sim", "serve", "--link", str(link),
                              "--fault", "SIM_LINK_GARBAGE_BPS=100000"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=str(ROOT))
    try:
        deadline = time.monotonic() + 20
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert link.exists(), serve.stderr.read() if serve.poll() is not None else "no link"
        answered = 0
        with client.connect(str(link), timeout_s=5.0) as f:
            f.timeout_s = 1.0
            for k in range(10):
                try:
                    if k % 2:
                        f.stop()
                    else:
                        f.params.get("HDG_KP")
                    answered += 1
                except client.FishTimeoutError:
                    pass
            t = f.last_telemetry
        assert answered >= 9, answered
        assert t.link_discarded > 0 and t.mode == MODE["IDLE"] and t.fault_flags == 0, (t, f.status_texts)
    finally:
        serve.send_signal(signal.SIGTERM)
        serve.communicate(timeout=20)


def test_clear_fault_and_stop_from_the_cli():
    code = "import sys; from host_sdk.cli import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", code, "clear-fault", "--port", "sim://"], capture_output=True,
                          text=True, timeout=120, cwd=str(ROOT))
    assert proc.returncode == 1 and "NOT_IN_FAILSAFE" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run([sys.executable, "-c", code, "stop", "--port", "sim://"], capture_output=True, text=True,
                          timeout=120, cwd=str(ROOT))
    assert proc.returncode == 0 and proc.stdout.startswith("IDLE"), proc.stdout + proc.stderr
