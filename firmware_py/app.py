"""The fish's control loop: mode scheduler, drive, heading control, host-link server, failsafes.

One cycle (default 100 Hz, on deadlines): host link in; servo sync read; IMU read; heading sampler and
controller; failsafe checks; goals out (bulk write); telemetry, heartbeat, events out; gc.collect(); sleep
to the next deadline. Everything the hot path touches is made in __init__.
"""

import gc
import math

from firmware_py.control import HeadingController, HeadingSampler, wrap_rad
from firmware_py.dxl_master import MOTOR2_HOMING_OFFSET, ServoMaster
from firmware_py.fishlink import LinkEncoder, LinkReceiver, get_text, set_text
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.gen.dxl_consts import MODE_POSITION, MODE_VELOCITY
from firmware_py.imu import Bno055
from firmware_py.params import Params

MODE_IDLE = fl.MODE_IDLE
MODE_SYMMETRIC = fl.MODE_SYMMETRIC
MODE_ASYMMETRIC = fl.MODE_ASYMMETRIC
MODE_HEADING = fl.MODE_HEADING
MODE_FAILSAFE = fl.MODE_FAILSAFE
SWIMMING = (MODE_SYMMETRIC, MODE_ASYMMETRIC, MODE_HEADING)
MODE_NAMES = ("IDLE", "SYMMETRIC", "ASYMMETRIC", "HEADING", "FAILSAFE")

# legal transitions: from -> modes a command may switch to (FAILSAFE is entered by the firmware itself)
LEGAL = {
    MODE_IDLE: (MODE_IDLE, MODE_SYMMETRIC, MODE_ASYMMETRIC, MODE_HEADING),
    MODE_SYMMETRIC: (MODE_IDLE, MODE_SYMMETRIC, MODE_ASYMMETRIC, MODE_HEADING),
    MODE_ASYMMETRIC: (MODE_IDLE, MODE_SYMMETRIC, MODE_ASYMMETRIC, MODE_HEADING),
    MODE_HEADING: (MODE_IDLE, MODE_SYMMETRIC, MODE_ASYMMETRIC, MODE_HEADING),
    MODE_FAILSAFE: (),
}
CMD_TO_MODE = {fl.CMD_IDLE: MODE_IDLE, fl.CMD_STOP: MODE_IDLE, fl.CMD_SWIM: MODE_SYMMETRIC,
               fl.CMD_TURN: MODE_ASYMMETRIC, fl.CMD_HOLD_HEADING: MODE_HEADING}

RAD_PER_PULSE = 2 * math.pi / 4096
WATCHDOG_PERIODS = 10  # a cycle this many periods long means the loop is stuck
BOOT_TRIES = 5  # servos powered with the board may still be booting (~100 ms): try the start-up this often
BOOT_RETRY_US = 200000  # apart; a servo that does not answer within about a second is a boot failure
GC_EVERY = 10  # collect every 10th cycle: ~5 KB of garbage in between, the pause in a known cycle
LSB_PER_RADPS = 60.0 / (2 * math.pi) / 0.229  # Goal Velocity units per rad/s
VELOCITY_LIMIT_LSB = 460


def _mrad(x_rad):
    v = int(round(x_rad * 1000))
    return -32768 if v < -32768 else 32767 if v > 32767 else v


class Fish:
    def __init__(self, hal, config):
        self.hal = hal
        self.clock = hal.clock
        self.config = config
        self.params = Params(hal.storage)
        ids = config.get("servo_ids", [1, 2])
        p = self.params
        self.master = ServoMaster(hal.open_port("dxl"), self.clock, ids, p.get("DXL_TIMEOUT_US"), p.get("DXL_RETRIES"))
        self.imu = Bno055(hal.open_port("imu"), self.clock, p.get("IMU_TIMEOUT_US"))
        self.link_port = hal.open_port("link")
        self.link_rx = LinkReceiver()
        self.link_tx = LinkEncoder()
        self._chunk = bytearray(128)
        self.sampler = HeadingSampler()
        self.controller = HeadingController(p)
        # messages, made once
        self.m_cmd = fl.Command()
        self.m_ack = fl.CommandAck()
        self.m_pget = fl.ParamGet()
        self.m_pset = fl.ParamSet()
        self.m_plist = fl.ParamList()
        self.m_pstore = fl.ParamStore()
        self.m_pval = fl.ParamValue()
        self.m_tel = fl.Telemetry()
        self.m_hb = fl.Heartbeat()
        self.m_hb_in = fl.Heartbeat()
        self.m_sample = fl.HeadingSample()
        self.m_text = fl.StatusText()
        self.m_hb.spec_version_major = fl.VERSION_MAJOR
        self.m_hb.spec_version_minor = fl.VERSION_MINOR
        self.m_hb.spec_hash = fl.SPEC_HASH
        self.m_hb.sender = fl.SENDER_FISH
        # state
        self.mode = MODE_IDLE
        self.freq_hz = 0.0
        self.theta2_target_rad = 0.0
        self.heading_target_rad = 0.0
        self.theta2_cmd_rad = 0.0
        self.phase_error_rad = 0.0
        self.fault_latched = 0
        self.fault_active = 0
        self.cycle = 0
        self.overruns = 0
        self.watchdog_trips = 0
        self.long_cycle_expected = False  # set by deliberate long work (servo recovery): not a stuck loop
        self.cycle_us = 0
        self.link_errors_seen = 0
        self.last_host_us = 0
        self.host_seen = False
        self.batt_low_since = None
        self.voltage_mv = 0
        self._param_queue = -1  # next index to send for PARAM_LIST, or -1
        self._param_token = 0
        self.boot_error = None
        self.heartbeat_us = 0
        self.telemetry_us = 0
        self.gc_each_cycle = True

    # -- output ------------------------------------------------------------------------------------------
    def send(self, msg):
        self.link_port.send(self.link_tx.encode(msg))

    def text(self, severity, message):
        self.m_text.severity = severity
        set_text(self.m_text.text, message[:50])
        self.send(self.m_text)

    def ack(self, token, request_id, command, result, reason, detail=""):
        a = self.m_ack
        a.token, a.request_msg_id, a.command, a.result, a.reason = token, request_id, command, result, reason
        set_text(a.detail, detail[:40])
        self.send(a)

    # -- boot ----------------------------------------------------------------------------------------------
    def boot(self):
        clock = self.clock
        error = self.master.startup()
        tries = 1
        while error is not None and tries < BOOT_TRIES:
            clock.sleep_until(clock.ticks_add(clock.ticks_us(), BOOT_RETRY_US))
            error = self.master.startup()
            tries += 1
        if error is None:
            error = self.imu.init()
            if error is not None:
                self.fault_latched |= fl.FAULT_IMU_LOSS
            else:
                error = self.master.arm_watchdog()  # now the cyclic traffic starts (the IMU reset takes 0.7 s)
                if error is not None:
                    self.fault_latched |= fl.FAULT_SERVO_COMM
        else:
            self.fault_latched |= fl.FAULT_SERVO_COMM
        if error is not None:
            self.boot_error = error
            self.mode = MODE_FAILSAFE
            self.text(fl.SEVERITY_CRITICAL, "boot: " + error)
        else:
            self.text(fl.SEVERITY_INFO, "crankfish firmware ready")
        self.last_host_us = self.clock.ticks_us()

    # -- host link ---------------------------------------------------------------------------------------------
    def poll_link(self):
        rx = self.link_rx
        n = self.link_port.recv_into(self._chunk)
        while n:
            rx.feed(self._chunk, n)
            n = self.link_port.recv_into(self._chunk)
        while True:
            mid = rx.poll_message()
            if mid < 0:
                break
            self.last_host_us = self.clock.ticks_us()
            self.host_seen = True
            if mid == fl.Command.MSG_ID:
                self.on_command(rx.decode_into(self.m_cmd))
            elif mid == fl.ParamGet.MSG_ID:
                self.on_param_get(rx.decode_into(self.m_pget))
            elif mid == fl.ParamSet.MSG_ID:
                self.on_param_set(rx.decode_into(self.m_pset))
            elif mid == fl.ParamList.MSG_ID:
                self._param_token = rx.decode_into(self.m_plist).token
                self._param_queue = 0
            elif mid == fl.ParamStore.MSG_ID:
                self.on_param_store(rx.decode_into(self.m_pstore))
            elif mid == fl.Heartbeat.MSG_ID:
                rx.decode_into(self.m_hb_in)

    def on_command(self, c):
        cmd = c.command
        rid = fl.Command.MSG_ID
        if cmd == fl.CMD_CLEAR_FAULT:
            if self.mode != MODE_FAILSAFE:
                self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_NOT_IN_FAILSAFE, "not in failsafe")
            elif self.fault_active == fl.FAULT_SERVO_HW and not self.recover_servos():
                self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT,
                         "servo hardware error persists after reboot")
            elif self.fault_active & ~fl.FAULT_SERVO_HW:
                self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT,
                         "fault still present: " + str(self.fault_active))
            elif self.boot_error is not None and (self.master.startup() is not None
                                                  or self.master.arm_watchdog() is not None):
                self.ack(c.token, rid, cmd, fl.RESULT_FAILED, fl.REASON_FAULT_PRESENT, "servos still not answering")
            else:
                self.boot_error = None
                self.fault_latched = 0
                self.enter(MODE_IDLE)
                self.ack(c.token, rid, cmd, fl.RESULT_ACCEPTED, fl.REASON_NONE, "failsafe cleared")
            return
        if cmd == fl.CMD_REBOOT:
            self.ack(c.token, rid, cmd, fl.RESULT_UNSUPPORTED, fl.REASON_UNKNOWN_COMMAND, "reboot: not on this HAL")
            return
        target = CMD_TO_MODE.get(cmd, -1)
        if target < 0:
            self.ack(c.token, rid, cmd, fl.RESULT_UNSUPPORTED, fl.REASON_UNKNOWN_COMMAND, "unknown command")
            return
        if target not in LEGAL[self.mode]:
            self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_FAILSAFE_ACTIVE if self.mode == MODE_FAILSAFE
                     else fl.REASON_ILLEGAL_TRANSITION, MODE_NAMES[self.mode] + " -> " + MODE_NAMES[target])
            return
        freq = c.freq_mhz / 1000.0
        if target in SWIMMING and not 0.0 < freq <= self.params.get("FREQ_MAX"):
            self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE,
                     "freq_hz must be in (0, " + str(self.params.get("FREQ_MAX")) + "]")
            return
        theta2 = c.theta2_mrad / 1000.0
        if target == MODE_ASYMMETRIC and abs(c.theta2_mrad) > int(self.params.get("THETA2_MAX") * 1000 + 0.5):
            self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, "theta2 beyond THETA2_MAX")
            return
        if target == MODE_HEADING and not self.imu.ok:
            self.ack(c.token, rid, cmd, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT, "no IMU heading")
            return
        self.freq_hz = freq if target in SWIMMING else 0.0
        self.theta2_target_rad = theta2
        self.heading_target_rad = wrap_rad(c.target_mrad / 1000.0)
        self.enter(target)
        self.ack(c.token, rid, cmd, fl.RESULT_ACCEPTED, fl.REASON_NONE, MODE_NAMES[target])

    def recover_servos(self):
        """A servo's hardware error stays until it reboots: reboot the ones with an error, set them up again,
        and read the error status back. True when every servo is clean."""
        m = self.master
        clock = self.clock
        self.long_cycle_expected = True
        for k in range(m.n):
            if m.hw_error[k]:
                m.port.send(m.enc.view(m.enc.reboot(m.ids[k])))
                m._status_ok(m.ids[k])
        clock.sleep_until(clock.ticks_add(clock.ticks_us(), 300000))  # the servos boot (~100 ms)
        for k in range(m.n):
            m.hw_error[k] = 0
        if m.startup() is not None or m.arm_watchdog() is not None or not m.read_slow(0):
            return False
        if m.hw_error[0] | m.hw_error[1]:
            return False
        self.fault_active &= ~fl.FAULT_SERVO_HW
        return True

    def _param_index(self, index, name_field):
        if index >= 0:
            return index if index < len(self.params) else -1
        return self.params.find(get_text(name_field))

    def send_param(self, k, token):
        name, kind, value, lo, hi, default, unit = self.params.describe(k)
        m = self.m_pval
        m.token, m.index, m.count, m.type = token, k, len(self.params), kind
        set_text(m.name, name)
        m.value_milli = int(round(value * 1000))
        m.min_milli = int(round(lo * 1000))
        m.max_milli = int(round(hi * 1000))
        m.default_milli = int(round(default * 1000))
        set_text(m.unit, unit[:8])
        self.send(m)

    def on_param_get(self, g):
        k = self._param_index(g.index, g.name)
        if k < 0:
            self.ack(g.token, fl.ParamGet.MSG_ID, 0, fl.RESULT_REJECTED, fl.REASON_UNKNOWN_PARAM, "unknown parameter")
            return
        self.send_param(k, g.token)

    def on_param_set(self, s):
        k = self._param_index(s.index, s.name)
        if k < 0:
            self.ack(s.token, fl.ParamSet.MSG_ID, 0, fl.RESULT_REJECTED, fl.REASON_UNKNOWN_PARAM, "unknown parameter")
            return
        name = self.params.describe(k)[0]
        try:
            self.params.set(name, s.value_milli / 1000.0)
        except ValueError as exc:
            self.ack(s.token, fl.ParamSet.MSG_ID, 0, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, str(exc)[:40])
            return
        self.ack(s.token, fl.ParamSet.MSG_ID, 0, fl.RESULT_ACCEPTED, fl.REASON_NONE, name)
        self.send_param(k, s.token)

    def on_param_store(self, s):
        try:
            if s.action == fl.PARAM_ACTION_SAVE:
                self.params.save()
            elif s.action == fl.PARAM_ACTION_LOAD:
                fresh = Params(self.hal.storage)
                self.params.values = fresh.values
            elif s.action == fl.PARAM_ACTION_RESET_DEFAULTS:
                self.params.reset()
            else:
                self.ack(s.token, fl.ParamStore.MSG_ID, 0, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, "action")
                return
        except OSError as exc:
            self.ack(s.token, fl.ParamStore.MSG_ID, 0, fl.RESULT_FAILED, fl.REASON_STORAGE_ERROR, str(exc)[:40])
            return
        self.ack(s.token, fl.ParamStore.MSG_ID, 0, fl.RESULT_ACCEPTED, fl.REASON_NONE, "parameters stored")

    # -- modes and drive ------------------------------------------------------------------------------------------
    def theta(self, k):
        """Motor angle (rad): motor 1 from 0, motor 2 from its homing offset; multi-turn."""
        pos = self.master.pos[k]
        if k == 1:
            pos -= MOTOR2_HOMING_OFFSET
        return pos * RAD_PER_PULSE

    def enter(self, mode):
        """Switch mode; motor 2 changes operating mode where needed, from where it is (no jump)."""
        old = self.mode
        self.mode = mode
        want_position = mode in (MODE_ASYMMETRIC, MODE_HEADING, MODE_FAILSAFE)
        m = self.master
        if want_position and m.mode[1] != MODE_POSITION:
            m.set_mode(1, MODE_POSITION)
            m.read_state()
        elif mode == MODE_SYMMETRIC and m.mode[1] != MODE_VELOCITY:
            m.set_mode(1, MODE_VELOCITY)
        theta2_now = wrap_rad(self.theta(1))
        if want_position and (old not in (MODE_ASYMMETRIC, MODE_HEADING) or mode == MODE_FAILSAFE):
            self.theta2_cmd_rad = theta2_now
        self.controller.reset(self.theta2_cmd_rad)
        if mode == MODE_HEADING:
            self.controller.target_rad = self.theta2_cmd_rad
        self.sampler.reset()

    def trip(self, cause, message):
        newly = cause & ~self.fault_latched
        self.fault_latched |= cause
        if self.mode != MODE_FAILSAFE:
            self.freq_hz = 0.0
            self.enter(MODE_FAILSAFE)
        if newly:
            self.text(fl.SEVERITY_CRITICAL, "failsafe: " + message)

    def drive(self, dt_s):
        """Goals for this cycle: (motor-1 Goal Velocity, motor-2 goal) in register units."""
        omega = 2 * math.pi * self.freq_hz
        goal1 = int(round(omega * LSB_PER_RADPS))
        mode = self.mode
        if mode == MODE_SYMMETRIC:
            err = wrap_rad(self.theta(0) - self.theta(1))
            self.phase_error_rad = err
            w2 = omega + self.params.get("PHASE_KP") * err
            goal2 = int(round(w2 * LSB_PER_RADPS))
            if goal2 > VELOCITY_LIMIT_LSB:
                goal2 = VELOCITY_LIMIT_LSB
            elif goal2 < -VELOCITY_LIMIT_LSB:
                goal2 = -VELOCITY_LIMIT_LSB
            return goal1, goal2
        self.phase_error_rad = 0.0
        if mode in (MODE_ASYMMETRIC, MODE_HEADING, MODE_FAILSAFE):
            if mode == MODE_ASYMMETRIC:
                self.controller.target_rad = self.theta2_target_rad
            elif mode == MODE_FAILSAFE:
                self.controller.target_rad = 0.0
                goal1 = 0
            self.theta2_cmd_rad = self.controller.step(dt_s)
            pulses = MOTOR2_HOMING_OFFSET + int(round(self.theta2_cmd_rad / RAD_PER_PULSE))
            return goal1, pulses
        # IDLE: motor 1 stopped; motor 2 stopped where it is (velocity) or held (position)
        if self.master.mode[1] == MODE_POSITION:
            return 0, MOTOR2_HOMING_OFFSET + int(round(self.theta2_cmd_rad / RAD_PER_PULSE))
        return 0, 0

    # -- failsafes --------------------------------------------------------------------------------------------------
    def check_failsafes(self, now):
        p = self.params
        clock = self.clock
        active = 0
        m = self.master
        if m.consecutive_failures >= p.get("FS_SERVO_MISS"):
            active |= fl.FAULT_SERVO_COMM
        if (m.hw_error[0] | m.hw_error[1]) & 0xFF:
            active |= fl.FAULT_SERVO_HW
        if clock.ticks_diff(now, self.imu.last_ok_us) > p.get("FS_IMU_MS") * 1000:
            active |= fl.FAULT_IMU_LOSS
        volts = m.voltage_dv[0] * 100
        self.voltage_mv = volts
        if 0 < volts < p.get("FS_BATT_MV"):
            if self.batt_low_since is None:
                self.batt_low_since = now
            if clock.ticks_diff(now, self.batt_low_since) >= p.get("FS_BATT_MS") * 1000:
                active |= fl.FAULT_LOW_BATTERY
        else:
            self.batt_low_since = None
        swimming = self.mode in SWIMMING
        if swimming and clock.ticks_diff(now, self.last_host_us) > p.get("FS_LINK_MS") * 1000:
            active |= fl.FAULT_LINK_LOSS
        # a swimming-only condition does not stay active once stopped
        self.fault_active = active & ~(fl.FAULT_LINK_LOSS if not swimming else 0)
        trip = active & (fl.FAULT_SERVO_COMM | fl.FAULT_SERVO_HW | fl.FAULT_LOW_BATTERY | fl.FAULT_LINK_LOSS
                         | (fl.FAULT_IMU_LOSS if swimming else 0))
        if trip and (swimming or self.mode == MODE_IDLE) and trip & ~self.fault_latched:
            names = ("link lost", "servo comm lost", "servo hardware error", "IMU lost", "low battery")
            for k in range(5):
                if trip & (1 << k):
                    self.trip(trip, names[k])
                    break

    # -- the cycle --------------------------------------------------------------------------------------------------
    def run(self, max_cycles=-1):
        """Fixed rate on deadlines. A cycle past its deadline is an overrun (counted, the schedule restarts);
        one that takes WATCHDOG_PERIODS periods trips the watchdog failsafe."""
        clock = self.clock
        period = 1000000 // self.params.get("LOOP_HZ")
        deadline = clock.ticks_add(clock.ticks_us(), period)
        while max_cycles < 0 or self.cycle < max_cycles:
            start = clock.ticks_us()
            self.step(period / 1e6)
            now = clock.ticks_us()
            if clock.ticks_diff(now, start) > WATCHDOG_PERIODS * period and not self.long_cycle_expected:
                self.watchdog_trips += 1
                self.trip(fl.FAULT_WATCHDOG, "loop watchdog")
            self.long_cycle_expected = False
            if clock.ticks_diff(now, deadline) > 0:
                self.overruns += 1
                deadline = clock.ticks_add(now, period)
            else:
                clock.sleep_until(deadline)
                deadline = clock.ticks_add(deadline, period)

    def step(self, dt_s):
        clock = self.clock
        cpu0 = clock.cpu_us()
        now = clock.ticks_us()
        self.poll_link()
        m = self.master
        m.request_state()  # servos and IMU are on separate UARTs: both requests out, then both answers
        self.imu.request()
        m.collect_state()
        self.imu.collect()
        if self.cycle % 10 == 0:
            m.read_slow((self.cycle // 10) & 1)
        if self.cycle % 100 == 50:
            self.imu.read_calibration()
        if m.fresh[0]:
            if self.sampler.update(m.pos[0], self.imu.yaw_mrad, now, clock.ticks_diff):
                self.on_sample()
        self.check_failsafes(now)
        goal1, goal2 = self.drive(dt_s)
        m.write_goals(goal1, goal2)
        self.outputs(now)
        self.cycle += 1
        if self.gc_each_cycle and self.cycle % GC_EVERY == 0:
            gc.collect()  # at a fixed point of the cycle, so the pause is scheduled, never in the I/O
        self.cycle_us = clock.ticks_diff(clock.cpu_us(), cpu0)

    def on_sample(self):
        s = self.sampler
        use_avg = self.params.get("HDG_SOURCE") == 1
        psi = (s.average_mrad if use_avg else s.heading_mrad) / 1000.0
        if self.mode == MODE_HEADING:
            self.controller.on_sample(self.heading_target_rad, psi, s.time_us, self.clock.ticks_diff)
        e = self.m_sample
        e.time_ms = (s.time_us // 1000) & 0xFFFFFFFF
        e.sample_count = s.count
        e.heading_mrad = _mrad(wrap_rad(s.heading_mrad / 1000.0))
        e.heading_avg_mrad = _mrad(wrap_rad(s.average_mrad / 1000.0))
        e.target_mrad = _mrad(self.heading_target_rad)
        e.theta2_cmd_mrad = _mrad(self.controller.target_rad)
        e.error_mrad = _mrad(wrap_rad(self.heading_target_rad - psi))
        self.send(e)

    def outputs(self, now):
        clock = self.clock
        telem_hz = self.params.get("TELEM_HZ")
        if telem_hz and clock.ticks_diff(now, self.telemetry_us) >= 1000000 // telem_hz:
            self.telemetry_us = now
            self.send_telemetry(now)
        if clock.ticks_diff(now, self.heartbeat_us) >= 1000000:
            self.heartbeat_us = now
            hb = self.m_hb
            hb.uptime_ms = (now // 1000) & 0xFFFFFFFF
            hb.mode = self.mode
            hb.fault_flags = self.fault_latched | self.fault_active
            self.send(hb)
        if self._param_queue >= 0:
            for _ in range(2):
                self.send_param(self._param_queue, self._param_token)
                self._param_queue += 1
                if self._param_queue >= len(self.params):
                    self._param_queue = -1
                    break

    def send_telemetry(self, now):
        t = self.m_tel
        m = self.master
        t.time_ms = (now // 1000) & 0xFFFFFFFF
        t.cycle = self.cycle & 0xFFFFFFFF
        t.mode = self.mode
        t.fault_flags = self.fault_latched | self.fault_active
        t.theta1_mrad = _mrad(wrap_rad(self.theta(0)))
        t.theta2_mrad = _mrad(wrap_rad(self.theta(1)))
        t.omega1_mradps = _mrad(m.vel[0] / LSB_PER_RADPS)
        t.omega2_mradps = _mrad(m.vel[1] / LSB_PER_RADPS)
        t.load1_permille = m.load[0]
        t.load2_permille = m.load[1]
        t.voltage_mv = self.voltage_mv
        t.heading_mrad = self.imu.heading_mrad
        t.yaw_rate_mradps = max(-32768, min(32767, self.imu.yaw_rate_mradps))
        t.sample_heading_mrad = _mrad(wrap_rad(self.sampler.heading_mrad / 1000.0))
        t.theta2_cmd_mrad = _mrad(self.theta2_cmd_rad)
        t.freq_mhz = int(round(self.freq_hz * 1000))
        t.phase_error_mrad = _mrad(self.phase_error_rad)
        t.dxl_errors = (m.timeouts + m.errors + m.stale + m.rx.crc_errors) & 0xFFFF
        t.imu_errors = self.imu.errors & 0xFFFF
        t.link_errors = (self.link_rx.crc_errors + self.link_rx.garbage_bytes) & 0xFFFF
        t.loop_overruns = self.overruns & 0xFFFF
        t.cycle_us = min(self.cycle_us, 65535)
        t.hw_error1 = m.hw_error[0] & 0xFF
        t.hw_error2 = m.hw_error[1] & 0xFF
        self.send(t)
