"""The firmware (`Firmware`): the fish's parts wired together, the boot sequence and the control loop.

One cycle (default 100 Hz, on deadlines): host link in (budgeted); one sync read of the servos' state and one
IMU read; the heading sampler and controller; the servo supervisor, the IMU checks and the failsafe monitor;
goals out (bulk write); telemetry, heartbeat, events out; gc.collect() every GC_EVERY cycles; sleep to the next
deadline. The parts (each its own module) are made in __init__ and talk through their public attributes:

    outbox        what the fish sends (firmware_py.outbox)
    link          the host-link server (link_server), with commands (commands) and param_server
    scheduler     modes and drive goals (modes)
    supervisor    the servos obey, or are re-armed, or reported stopped (supervisor)
    imu_monitor   the heading can be trusted (imu_health)
    failsafe      present and latched faults (failsafe)
    telemetry     TELEMETRY, HEARTBEAT, HEADING_SAMPLE (telemetry)
"""

import gc

from firmware_py.commands import CommandHandler
from firmware_py.crash import CLEAN_MS
from firmware_py.dxl_master import ServoMaster
from firmware_py.failsafe import FailsafeMonitor
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.imu import Bno055
from firmware_py.imu_health import ImuMonitor
from firmware_py.link_auth import LinkAuth
from firmware_py.link_server import LinkServer
from firmware_py.modes import MODE_FAILSAFE, ModeScheduler
from firmware_py.outbox import Outbox
from firmware_py.param_server import ParamServer
from firmware_py.params import ParamTable
from firmware_py.supervisor import ServoSupervisor
from firmware_py.telemetry import TelemetryPublisher
from firmware_py.timebase import Uptime

WATCHDOG_PERIODS = 10  # a cycle this many periods long means the loop is stuck
BOOT_TRIES = 5  # servos powered with the board may still be booting (~100 ms): try the start-up this often
BOOT_RETRY_US = 200000  # apart; a servo that does not answer within about a second is a boot failure
# collect every 1000th cycle (10 s at 100 Hz), at a fixed point of the cycle. A steady cycle leaves no garbage,
# its heading sample included (selftest_cycle runs cycles under heap_lock), so nothing fills the heap in
# between; each collection marks the live heap and sweeps all of it: every 100th cycle that was
# 6 % of the firmware's instructions in lockstep (callgrind 452.7k -> 425.7k a cycle), every 10th 15 %. What
# garbage does come (a PI law's floats, a status text) is collected with the rest.
GC_EVERY = 1000


class Firmware:
    def __init__(self, hal, config, master=None, record=None):
        # every attribute first, while the heap has room: this object's table grows by steps (each needs the old
        # and the new table at once), here rather than at the end of the start, when the heap is fullest
        self.hal = self.clock = self.config = self.params = self.telemetry = self.master = self.imu = None
        self.outbox = self.scheduler = self.imu_monitor = self.supervisor = self.failsafe = self.commands = None
        self.param_server = self.auth = self.link = self.uptime = self.period_us = self._dt_period_us = None
        # cycles_hi, cycles_lo: the cycle counter as u32 halves (TELEMETRY.cycle); cycle: cycles modulo 2**30, for
        # scheduling slow work; sample_psi_mrad: the last heading sample the controller got (unwrapped)
        self.cycles_hi = self.cycles_lo = self.cycle = self.overruns = self.cycle_us = self.sample_psi_mrad = 0
        # slow_cycle: this cycle did slow work of its own (a heading sample, the IMU's calibration read), so the
        # telemetry's jobs wait for the next (TelemetryPublisher)
        self.slow_cycle = False
        self.gc_each_cycle = True
        self.reboot_requested = False
        # the crash record this boot reports (firmware_py.crash); safe mode: defaults, no state files, FAILSAFE
        self.record = record
        self.safe_mode = record is not None and record.safe_mode()
        self.wdt = getattr(hal, "wdt", None)  # a board's machine.WDT, fed every cycle
        self.hal = hal
        self.clock = hal.clock
        self.config = config
        self.params = ParamTable(None if self.safe_mode else hal.storage)
        p = self.params
        # first, while the heap has room: TELEMETRY's 32 fields grow its object's table by steps (a step needs the
        # old table and the new one at once, ~1 KiB), the largest transient of the start (built last, the heading
        # scenario needed 138 KiB)
        self.telemetry = TelemetryPublisher(self)
        ids = config.get("servo_ids", [1, 2])
        if master is None:
            master = ServoMaster(hal.open_port("dxl"), self.clock, ids, p.get("DXL_TIMEOUT_US"), p.get("DXL_RETRIES"))
        self.master = master
        self.imu = Bno055(hal.open_port("imu"), self.clock, p.get("IMU_TIMEOUT_US"))
        self.outbox = Outbox(hal.open_port("link"))
        self.imu_monitor = ImuMonitor(p)
        self.scheduler = ModeScheduler(master, p, self.imu, self.imu_monitor)
        self.supervisor = ServoSupervisor(master, self.outbox, p)
        self.failsafe = FailsafeMonitor(p, master, self.imu_monitor, self.supervisor)
        self.commands = CommandHandler(self.outbox, self.scheduler, self.failsafe, self.supervisor,
                                       self.imu_monitor, master, p, self.imu)
        self.param_server = ParamServer(self.outbox, p)
        self.auth = LinkAuth(getattr(hal, "key_file", None),
                             None if self.safe_mode else getattr(hal, "link_state", None), self.outbox)
        self.auth.load()
        self.link = LinkServer(self.outbox.port, self.outbox, self.commands, self.param_server, self.auth)
        self.uptime = Uptime(self.clock, config.get("uptime_start_ms", 0))
        p.on_change = self.apply_params
        self.period_us = 1000000 // p.get("LOOP_HZ")
        self._dt_period_us = self.period_us

    def apply_params(self):
        """Every parameter acts at once: the ones the parts copied at start-up are copied again."""
        p = self.params
        self.master.timeout_us = p.get("DXL_TIMEOUT_US")
        self.master.retries = p.get("DXL_RETRIES")
        self.imu.timeout_us = p.get("IMU_TIMEOUT_US")
        self.period_us = 1000000 // p.get("LOOP_HZ")
        if self.scheduler.limit():
            self.outbox.text(fl.SEVERITY_WARNING, "command limited to FREQ_MAX / THETA2_MAX")

    # -- boot ----------------------------------------------------------------------------------------------
    def feed(self):
        """Feed a board's watchdog (the boot's long steps call it too)."""
        if self.wdt is not None:
            self.wdt.feed()

    def boot(self):
        self.feed()
        cause = self.hal.reset_cause() if hasattr(self.hal, "reset_cause") else None
        if cause is not None:
            self.outbox.text(fl.SEVERITY_CRITICAL, "last reset: " + cause)
        record = self.record
        if record is not None:
            for line in record.errors:
                self.outbox.text(fl.SEVERITY_ERROR, line)
            for line in record.boot_lines():
                self.outbox.text(fl.SEVERITY_CRITICAL, line)
        for line in self.params.load_errors:
            self.outbox.text(fl.SEVERITY_ERROR, line)
        for line in self.auth.boot_errors:
            self.outbox.text(fl.SEVERITY_CRITICAL if self.auth.state == fl.AUTH_LOCKED else fl.SEVERITY_ERROR, line)
        error = self._boot_step(self.master.startup)
        fs = self.failsafe
        if error is None:
            error = self.imu.init()
            if error is not None:
                fs.latched |= fl.FAULT_IMU_LOSS
            else:
                # now the cyclic traffic starts (the IMU reset takes 0.7 s)
                error = self._boot_step(self.master.arm_watchdog)
                if error is not None:
                    fs.latched |= fl.FAULT_SERVO_COMM
        else:
            fs.latched |= fl.FAULT_SERVO_HW if (self.master.hw_error[0] | self.master.hw_error[1]) & 0xFF \
                else fl.FAULT_SERVO_COMM
        self.uptime.update()
        if self.safe_mode:  # propulsion off until a REBOOT the host asks for (FAULT SAFE_MODE stays present)
            fs.active |= fl.FAULT_SAFE_MODE
            fs.latched |= fl.FAULT_SAFE_MODE
            fs.cause = "safe mode: " + str(self.record.count) + " crashes"
            self.scheduler.mode = MODE_FAILSAFE
            self.outbox.text(fl.SEVERITY_CRITICAL, "safe mode: defaults, no propulsion; REBOOT ends it")
            if error is None:
                self.supervisor.enabled = True
            else:
                self.commands.boot_error = error
            return
        if error is not None:
            self.commands.boot_error = error
            fs.cause = "boot: " + error
            self.scheduler.mode = MODE_FAILSAFE
            self.outbox.text(fl.SEVERITY_CRITICAL, "boot: " + error)
        else:
            self.supervisor.enabled = True
            self.outbox.text(fl.SEVERITY_INFO, "crankfish firmware ready")

    def _boot_step(self, step):
        """step() until it gives None, BOOT_TRIES times BOOT_RETRY_US apart (a servo still booting, a status lost
        on the line is not a dead servo): None, or the last reason."""
        clock = self.clock
        error = step()
        tries = 1
        while error is not None and tries < BOOT_TRIES:
            self.feed()
            clock.sleep_until(clock.ticks_add(clock.ticks_us(), BOOT_RETRY_US))
            error = step()
            tries += 1
        self.feed()
        return error

    # -- the cycle --------------------------------------------------------------------------------------------
    def run(self, max_cycles=-1):
        """Fixed rate on deadlines. A cycle past its deadline is an overrun (counted, the schedule restarts);
        one that takes WATCHDOG_PERIODS periods trips the watchdog failsafe."""
        clock = self.clock
        deadline = clock.ticks_add(clock.ticks_us(), self.period_us)
        n = 0
        dt_s = self.period_us / 1e6
        wdt = self.wdt
        # a boot after a crash ends the row of crashes once it has run this many cycles (not in safe mode)
        clean_at = CLEAN_MS * 1000 // self.period_us if self.record is not None and not self.safe_mode else -1
        while max_cycles < 0 or n < max_cycles:
            if wdt is not None:
                wdt.feed()
            period = self.period_us
            if period != self._dt_period_us:  # LOOP_HZ changed: one float per change, none per cycle
                self._dt_period_us = period
                dt_s = period / 1e6
            start = clock.ticks_us()
            self.step(dt_s)
            now = clock.ticks_us()
            n += 1
            long_work = self.commands.long_work or self.supervisor.recovered
            self.commands.long_work = False
            if long_work and self.commands.reboot:
                self.reboot_requested = True
                return
            if n == clean_at:
                self.record.clear()
            if clock.ticks_diff(now, start) > WATCHDOG_PERIODS * period and not long_work:
                self.failsafe.watchdog()
            if clock.ticks_diff(now, deadline) > 0:
                self.overruns += 1
                deadline = clock.ticks_add(now, period)
            else:
                clock.sleep_until(deadline)
                deadline = clock.ticks_add(deadline, period)

    def step(self, dt_s):
        """One control cycle: time, the host link, the servos' and the IMU's state, the heading sample, then _act.
        (No function of the cycle keeps more than 11 words of locals and stack, which MicroPython would take from
        the heap at every call: tests/test_firmware_cycle.py reads the frames from the build.)"""
        cpu0 = self.clock.cpu_us()
        now = self.uptime.update()
        step_ms = self.uptime.step_ms
        self.outbox.tick(step_ms)
        self.auth.tick(step_ms)
        self.link.poll(step_ms)
        self.master.request_state()  # servos and IMU are on separate UARTs: both requests out, then both answers
        self.imu.request()
        self.master.collect_state()
        self.imu.collect()
        self.slow_cycle = False
        if self.cycle % 100 == 50:
            self.imu.read_calibration()
            self.slow_cycle = True
        if self.master.fresh[0] and self.scheduler.sampler.update(self.master.pos[0], self.imu.yaw_mrad, now):
            self.on_sample()
            self.slow_cycle = True
        self._act(step_ms, dt_s)
        self.cycle = (self.cycle + 1) & 0x3FFFFFFF
        self.cycles_lo += 1
        if self.cycles_lo > 0xFFFF:
            self.cycles_lo = 0
            self.cycles_hi = (self.cycles_hi + 1) & 0xFFFF
        if self.gc_each_cycle and self.cycle % GC_EVERY == 0:
            gc.collect()  # at a fixed point of the cycle, so the pause is scheduled, never in the I/O
        self.cycle_us = self.clock.ticks_diff(self.clock.cpu_us(), cpu0)

    def _act(self, step_ms, dt_s):
        """The monitors and the failsafe, then the mode's goals to the servos, telemetry and parameter replies."""
        sch = self.scheduler
        self.imu_monitor.update(step_ms, self.imu, self.master.vel[0])
        stopped = self.supervisor.check(step_ms, sch.goal1, sch.goal2)
        if self.failsafe.check(step_ms, sch.mode, self.link.host_silent_ms, stopped):
            sch.failsafe()
            self.outbox.text(fl.SEVERITY_CRITICAL, "failsafe: " + self.failsafe.cause)
        sch.drive(dt_s)
        self.master.write_goals(sch.goal1, sch.goal2)
        self.telemetry.tick(step_ms)
        self.param_server.tick()

    def on_sample(self):
        s = self.scheduler.sampler
        use_avg = self.params.get("HDG_SOURCE") == 1
        self.sample_psi_mrad = s.average_mrad if use_avg else s.heading_mrad
        self.scheduler.on_sample(self.sample_psi_mrad)
        self.telemetry.heading_sample()
