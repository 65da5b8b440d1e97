"""What the fish reports: TELEMETRY at TELEM_HZ, HEARTBEAT at 1 Hz, a HEADING_SAMPLE at each theta1 = 0
crossing. Everything reported is measured (the servos' present values and their Torque Enable and Bus
Watchdog as read back, the IMU's health and calibration), except the fields named as commands; times are the
uptime (u32 ms since boot, wraps at 2**32), built from its 16-bit halves."""

from array import array

from firmware_py.dxl_master import MOTOR2_HOMING_OFFSET
from firmware_py.fishlink import PayloadFrame
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.timebase import age_add
from firmware_py.units import MRADPS_PER_LSB_NUM, q8_to_mrad, to_i16, velocity_lsb_to_mhz, wrap_mrad

try:
    from firmware_py.viper import put_i16, put_pulses_mrad, put_speeds_mradps, put_u8, put_u16
except (ImportError, SyntaxError, NameError):
    from firmware_py.loops import put_i16, put_pulses_mrad, put_speeds_mradps, put_u8, put_u16

HEARTBEAT_OFFSET_MS = 50  # half the default telemetry period

# TelemetryPublisher._kept: a heading sample as it was at its crossing, by index (32-bit: an unwrapped heading passes
# 2**31 mrad after 340,000 turns; the build makes these const())
_KEPT_TIME_US = 0
_KEPT_COUNT = 1
_KEPT_HEADING_MRAD = 2
_KEPT_AVERAGE_MRAD = 3
_KEPT_PSI_MRAD = 4
_KEPT_TARGET_MRAD = 5
_KEPT_THETA2_Q8 = 6
_KEPT_N = 7


class TelemetryPublisher:
    """The fish's periodic frames, as jobs of at most one a cycle: TELEMETRY's status (mode, faults, counters) in one
    cycle, its time and measurements in the next, the frame sent (CRC, port) in the one after; a heading sample's
    fields in two cycles, its frame sent in the next; the heartbeat's in one, sent in the next. All three are
    written where they lie in their payload (fishlink.PayloadFrame). A cycle that did slow work of its own (the
    fish's `slow_cycle`: a heading sample's control step, the IMU's calibration read) runs none. Done in one
    cycle, a heading sample's frame beside TELEMETRY's made the slowest 1 % (392k instructions on the unix port,
    the plain cycle 235k). A job that waits keeps its due time: TELEMETRY keeps its rate. A loop of fewer than 8
    cycles a telemetry period has no cycles to spare: it does all that is due in the cycle."""

    def __init__(self, fish):
        self.fish = fish
        self._values = fish.params.values  # TELEM_HZ by index (read every cycle)
        self._telem_hz_i = fish.params.index["TELEM_HZ"]
        self.tel = PayloadFrame(fl.Telemetry)  # written in place (fill_status, then fill_measured)
        self.hb = PayloadFrame(fl.Heartbeat)  # written in place; the spec's version and hash once, here
        self.sample = PayloadFrame(fl.HeadingSample)  # written in place
        put_u8(self.hb.payload, fl.HEARTBEAT_SPEC_VERSION_MAJOR_AT, fl.VERSION_MAJOR)
        put_u8(self.hb.payload, fl.HEARTBEAT_SPEC_VERSION_MINOR_AT, fl.VERSION_MINOR)
        put_u16(self.hb.payload, fl.HEARTBEAT_SPEC_HASH_HI_AT, fl.SPEC_HASH_HI)
        put_u16(self.hb.payload, fl.HEARTBEAT_SPEC_HASH_LO_AT, fl.SPEC_HASH_LO)
        self.sample_heading_mrad = 0  # the last sample's heading, wrapped
        self._telem_ms = 1 << 20  # due at once
        # the first HEARTBEAT HEARTBEAT_OFFSET_MS later: at the default 10 Hz telemetry they fall due apart
        self._beat_ms = 1000 - HEARTBEAT_OFFSET_MS
        self._filled = None  # the frame filled last cycle, sent this one
        self._status_taken = False  # TELEMETRY's status is in its payload, its measurements come next cycle
        self._acks_seen = 0  # the outbox's ACK count when the frame's state was taken
        self._sample_stage = 0  # a heading sample taken: 1 its frame's first job due, 2 its second
        # the last sample as the sampler and the controller had it at the crossing (heading_sample), _KEPT_* by index:
        # one attribute, not seven (the heading scenario's least heap)
        self._kept = array("i", bytearray(4 * _KEPT_N))

    def tick(self, step_ms):
        f = self.fish
        telem_hz = self._values[self._telem_hz_i]
        self._telem_ms = age_add(self._telem_ms, step_ms)
        self._beat_ms = age_add(self._beat_ms, step_ms)
        # one job a cycle while the loop has cycles to spare (8 or more a telemetry period: TELEMETRY takes 3, a
        # sample 3, the heartbeat 2); a slower loop (or one with telemetry off) does all that is due at once, slow
        # cycle or not. TELEMETRY first (its values are this cycle's: at most a slow cycle and a waiting send delay
        # them); a sample's frame has its time already
        jobs = 1 if telem_hz and 8 * step_ms * telem_hz <= 1000 else 8
        if jobs == 1 and f.slow_cycle:
            return
        while jobs:
            jobs -= 1
            if self._filled is not None:
                self._send_filled()
            elif self._status_taken:
                self.fill_measured()
                self._status_taken = False
                self._filled = self.tel
            elif telem_hz and self._telem_ms >= 1000 // telem_hz:
                self._telem_ms -= 1000 // telem_hz  # the due time kept: a frame that waited a cycle keeps the rate
                if self._telem_ms >= 1000 // telem_hz:  # (one more period behind: a stall, not a wait)
                    self._telem_ms = 0
                self.fill_status()
                self._status_taken = True
            elif self._sample_stage == 1:
                self._fill_sample_time()
            elif self._sample_stage == 2:
                self._fill_sample_rest()
            elif self._beat_ms >= 1000:
                self._beat_ms = 0
                self._fill_heartbeat()
                self._filled = self.hb
            else:
                return

    def _send_filled(self):
        """Send the frame filled before. If an ACK went out since its state was taken (a command in between),
        take that state again first: no HEARTBEAT or TELEMETRY sent after an ACK shows the fish as it was before
        the command (a host reads the mode it set from the next frame)."""
        f = self.fish
        if self._filled is not self.sample and f.outbox.acks_sent != self._acks_seen:
            if self._filled is self.tel:
                # servo_state's latch was handed over at the first take: kept (a torque seen off, a watchdog seen
                # tripped stay so)
                seen = self.tel.payload[fl.TELEMETRY_SERVO_STATE_AT]
                self.fill_status()
                now = self.tel.payload[fl.TELEMETRY_SERVO_STATE_AT]
                self.tel.payload[fl.TELEMETRY_SERVO_STATE_AT] = (now & seen & 0x3) | ((now | seen) & 0xC)
            else:
                self._fill_heartbeat()
        f.outbox.send(self._filled)
        self._filled = None

    def _fill_heartbeat(self):
        f = self.fish
        b = self.hb.payload
        self._acks_seen = f.outbox.acks_sent
        put_u16(b, fl.HEARTBEAT_UPTIME_MS_HI_AT, f.uptime.hi)
        put_u16(b, fl.HEARTBEAT_UPTIME_MS_LO_AT, f.uptime.lo)
        put_u8(b, fl.HEARTBEAT_MODE_AT, f.scheduler.mode)
        put_u16(b, fl.HEARTBEAT_FAULT_FLAGS_AT, f.failsafe.flags())
        put_u8(b, fl.HEARTBEAT_AUTH_AT, f.auth.state)

    def heading_sample(self):
        """The sampler just saw a crossing and the controller took it: its frame is filled in later cycles, from
        what the sampler and the controller have now (kept here). A sample whose frame is still waiting goes out
        first, at once (crossings in consecutive cycles: motor 1 held at theta1 = 0)."""
        if self._sample_stage or self._filled is self.sample:
            self.flush()
        f = self.fish
        sch = f.scheduler
        s = sch.sampler
        k = self._kept  # the sampler's and the fish's values are the next sample's by the time it is filled
        k[_KEPT_TIME_US] = s.time_us
        k[_KEPT_COUNT] = s.count
        k[_KEPT_HEADING_MRAD] = s.heading_mrad
        k[_KEPT_AVERAGE_MRAD] = s.average_mrad
        k[_KEPT_PSI_MRAD] = f.sample_psi_mrad
        k[_KEPT_TARGET_MRAD] = sch.heading_target_mrad
        k[_KEPT_THETA2_Q8] = sch.controller.target_q8
        self._sample_stage = 1

    def flush(self):
        """Send what waits (a filled frame, a heading sample not filled yet) now: a new sample came before the last
        one's frame was out."""
        if self._filled is not None:
            self._send_filled()
        if self._status_taken:
            self.fill_measured()
            self._status_taken = False
            self._filled = self.tel
            self._send_filled()
        if self._sample_stage == 1:
            self._fill_sample_time()
        if self._sample_stage == 2:
            self._fill_sample_rest()
            self._send_filled()

    def _fill_sample_time(self):
        """HEADING_SAMPLE's first job: its time (the interpolated crossing instant, stamped from this cycle's
        tick), count and headings."""
        f = self.fish
        b = self.sample.payload
        k = self._kept
        ago_ms = f.clock.ticks_diff(f.uptime.last_ticks, k[_KEPT_TIME_US]) // 1000
        f.uptime.stamp(ago_ms if 0 <= ago_ms < 65536 else 0)
        put_u16(b, fl.HEADING_SAMPLE_TIME_MS_HI_AT, f.uptime.stamp_hi)
        put_u16(b, fl.HEADING_SAMPLE_TIME_MS_LO_AT, f.uptime.stamp_lo)
        put_u16(b, fl.HEADING_SAMPLE_SAMPLE_COUNT_HI_AT, (k[_KEPT_COUNT] >> 16) & 0xFFFF)
        put_u16(b, fl.HEADING_SAMPLE_SAMPLE_COUNT_LO_AT, k[_KEPT_COUNT] & 0xFFFF)
        self.sample_heading_mrad = wrap_mrad(k[_KEPT_HEADING_MRAD])
        put_i16(b, fl.HEADING_SAMPLE_HEADING_MRAD_AT, self.sample_heading_mrad)
        put_i16(b, fl.HEADING_SAMPLE_HEADING_AVG_MRAD_AT, wrap_mrad(k[_KEPT_AVERAGE_MRAD]))
        self._sample_stage = 2

    def _fill_sample_rest(self):
        """HEADING_SAMPLE's second job: what the controller had at the crossing; the frame is sent next cycle."""
        b = self.sample.payload
        k = self._kept
        put_i16(b, fl.HEADING_SAMPLE_TARGET_MRAD_AT, k[_KEPT_TARGET_MRAD])
        put_i16(b, fl.HEADING_SAMPLE_THETA2_TARGET_MRAD_AT, q8_to_mrad(k[_KEPT_THETA2_Q8]))
        put_i16(b, fl.HEADING_SAMPLE_ERROR_MRAD_AT, wrap_mrad(k[_KEPT_TARGET_MRAD] - k[_KEPT_PSI_MRAD]))
        self._sample_stage = 0
        self._filled = self.sample

    def fill_status(self):
        """TELEMETRY's first job: the mode and what was commanded with it, the faults, counters and the servos'
        state, written where they lie in its payload. put_* saturate to the field's range."""
        f = self.fish
        b = self.tel.payload
        m = f.master
        self._acks_seen = f.outbox.acks_sent
        put_u8(b, fl.TELEMETRY_MODE_AT, f.scheduler.mode)
        put_u16(b, fl.TELEMETRY_FREQ_MHZ_AT, f.scheduler.freq_mhz)
        put_u16(b, fl.TELEMETRY_FAULT_FLAGS_AT, f.failsafe.flags())
        # counters: modulo 2**16 on the wire
        put_u16(b, fl.TELEMETRY_DXL_ERRORS_AT,
                (m.timeouts + m.errors + m.stale + m.late + m.rx.crc_errors) & 0xFFFF)
        put_u16(b, fl.TELEMETRY_IMU_ERRORS_AT, f.imu.errors & 0xFFFF)
        put_u16(b, fl.TELEMETRY_LINK_ERRORS_AT, f.link.rx.crc_errors & 0xFFFF)
        put_u16(b, fl.TELEMETRY_LINK_DISCARDED_AT, f.link.discarded() & 0xFFFF)
        put_u16(b, fl.TELEMETRY_LOOP_OVERRUNS_AT, f.overruns & 0xFFFF)
        put_u16(b, fl.TELEMETRY_AUTH_REJECTED_AT, f.auth.rejected & 0xFFFF)
        put_u8(b, fl.TELEMETRY_HW_ERROR1_AT, m.hw_error[0] & 0xFF)
        put_u8(b, fl.TELEMETRY_HW_ERROR2_AT, m.hw_error[1] & 0xFF)
        put_u8(b, fl.TELEMETRY_SERVO_STATE_AT, f.supervisor.take_servo_state())

    def fill_measured(self):
        """TELEMETRY's second job, the next cycle: its time and cycle, and what was measured in that cycle (the
        motors' angles, speeds and loads, the voltage, heading and yaw rate, the beat) with theta2's command. The
        angles and speeds are converted in viper from the registers as they are (wrapped or clamped first); the
        beat from motor 1's speed is saturated in bytecode, by to_i16, before its write (a velocity times its scale
        can pass a machine word, which viper would refuse)."""
        f = self.fish
        b = self.tel.payload
        m = f.master
        sch = f.scheduler
        put_u16(b, fl.TELEMETRY_TIME_MS_HI_AT, f.uptime.hi)
        put_u16(b, fl.TELEMETRY_TIME_MS_LO_AT, f.uptime.lo)
        put_u16(b, fl.TELEMETRY_CYCLE_HI_AT, f.cycles_hi)
        put_u16(b, fl.TELEMETRY_CYCLE_LO_AT, f.cycles_lo)
        # integers only: TELEMETRY is sent every few cycles, it must not make floats
        put_pulses_mrad(b, fl.TELEMETRY_THETA1_MRAD_AT, m.pos[0], 0)
        put_pulses_mrad(b, fl.TELEMETRY_THETA2_MRAD_AT, m.pos[1], MOTOR2_HOMING_OFFSET)
        put_speeds_mradps(b, m.vel[0], m.vel[1], MRADPS_PER_LSB_NUM)
        put_i16(b, fl.TELEMETRY_LOAD1_PERMILLE_AT, m.load[0])
        put_i16(b, fl.TELEMETRY_LOAD2_PERMILLE_AT, m.load[1])
        put_u16(b, fl.TELEMETRY_VOLTAGE_MV_AT, f.failsafe.voltage_mv)
        put_i16(b, fl.TELEMETRY_HEADING_MRAD_AT, f.imu.heading_mrad)
        put_i16(b, fl.TELEMETRY_YAW_RATE_MRADPS_AT, f.imu.yaw_rate_mradps)
        put_i16(b, fl.TELEMETRY_THETA2_CMD_MRAD_AT, q8_to_mrad(sch.theta2_cmd_q8))
        v = sch.sampler.beat_mhz()  # the beat measured over the last revolution, else motor 1's speed now
        if v >= 0:
            put_i16(b, fl.TELEMETRY_FREQ_MEAS_MHZ_AT, v if m.vel[0] >= 0 else -v)
        else:
            v = to_i16(velocity_lsb_to_mhz(m.vel[0]))
            put_i16(b, fl.TELEMETRY_FREQ_MEAS_MHZ_AT, v)
        put_pulses_mrad(b, fl.TELEMETRY_PHASE_ERROR_MRAD_AT, sch.phase_error_pulses, 0)  # (wrapped already)
        put_u16(b, fl.TELEMETRY_CYCLE_US_AT, f.cycle_us)
        # (and three that change slowly, here so that the two jobs cost about the same)
        put_i16(b, fl.TELEMETRY_SAMPLE_HEADING_MRAD_AT, self.sample_heading_mrad)  # wrapped when the sample came
        put_u8(b, fl.TELEMETRY_IMU_HEALTH_AT, f.imu_monitor.health)
        put_u8(b, fl.TELEMETRY_IMU_CALIB_AT, f.imu.calib)
