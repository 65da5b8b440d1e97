"""What the fish reports: TELEMETRY at TELEM_HZ, HEARTBEAT at 1 Hz, a HEADING_SAMPLE at each theta1 = 0
crossing. Everything reported is measured (the servos' present values and their Torque Enable and Bus
Watchdog as read back, the IMU's health and calibration), except the fields named as commands; times are the
uptime (u32 ms since boot, wraps at 2**32), built from its 16-bit halves."""

from firmware_py.dxl_master import MOTOR2_HOMING_OFFSET
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.timebase import age_add
from firmware_py.units import (
    pulses_to_mrad,
    q8_to_mrad,
    to_i16,
    velocity_lsb_to_mhz,
    velocity_lsb_to_mradps,
    wrap_mrad,
    wrap_pulses,
)

HEARTBEAT_OFFSET_MS = 50  # half the default telemetry period


class TelemetryPublisher:
    """The fish's periodic frames, as jobs of at most one a cycle: a frame's fields are filled in one cycle and the
    frame is sent (packed, CRC, port) in the next, from the values of the cycle that filled it; the heartbeat is one
    job. A cycle that did slow work of its own already (the fish's `slow_cycle`: a heading sample's control step,
    the IMU's calibration read) runs none. Each costs 25k-50k instructions on the unix port; in one cycle together
    they made the slowest 1 % (a heading sample published in its crossing's cycle beside TELEMETRY: 392k, the plain
    cycle 235k). A job that waits keeps its due time: TELEMETRY keeps its rate. A loop of fewer than 4 cycles a
    telemetry period has no cycles to spare: it does all that is due in the cycle."""

    def __init__(self, fish):
        self.fish = fish
        self._values = fish.params.values  # TELEM_HZ by index (read every cycle)
        self._telem_hz_i = fish.params.index["TELEM_HZ"]
        self.m_tel = fl.Telemetry()
        self.m_hb = fl.Heartbeat()
        self.m_sample = fl.HeadingSample()
        self.m_hb.spec_version_major = fl.VERSION_MAJOR
        self.m_hb.spec_version_minor = fl.VERSION_MINOR
        self.m_hb.spec_hash_hi = fl.SPEC_HASH_HI
        self.m_hb.spec_hash_lo = fl.SPEC_HASH_LO
        self.sample_heading_mrad = 0  # the last sample's heading, wrapped
        self._telem_ms = 1 << 20  # due at once
        # the first HEARTBEAT HEARTBEAT_OFFSET_MS later: at the default 10 Hz telemetry they fall due apart
        self._beat_ms = 1000 - HEARTBEAT_OFFSET_MS
        self._filled = None  # the frame filled last cycle, sent this one
        self._sample_due = False  # a heading sample taken, its frame not filled yet
        self._sample_target_mrad = 0  # what the controller had at the crossing (a command may change it after)
        self._sample_theta2_q8 = 0

    def tick(self, step_ms):
        f = self.fish
        telem_hz = self._values[self._telem_hz_i]
        self._telem_ms = age_add(self._telem_ms, step_ms)
        self._beat_ms = age_add(self._beat_ms, step_ms)
        # one job a cycle while the loop has cycles to spare (4 or more a telemetry period); a slower loop (or one
        # with telemetry off) does all that is due at once, slow cycle or not. TELEMETRY first (its values are this
        # cycle's: at most a slow cycle and a waiting send delay them); a sample's frame has its time already
        jobs = 1 if telem_hz and 4 * step_ms * telem_hz <= 1000 else 6
        if jobs == 1 and f.slow_cycle:
            return
        while jobs:
            jobs -= 1
            if self._filled is not None:
                f.outbox.send(self._filled)
                self._filled = None
            elif telem_hz and self._telem_ms >= 1000 // telem_hz:
                self._telem_ms -= 1000 // telem_hz  # the due time kept: a frame that waited a cycle keeps the rate
                if self._telem_ms >= 1000 // telem_hz:  # (one more period behind: a stall, not a wait)
                    self._telem_ms = 0
                self.fill_telemetry()
                self._filled = self.m_tel
            elif self._sample_due:
                self._fill_sample()
            elif self._beat_ms >= 1000:
                self._beat_ms = 0
                hb = self.m_hb
                hb.uptime_ms_hi = f.uptime.hi
                hb.uptime_ms_lo = f.uptime.lo
                hb.mode = f.scheduler.mode
                hb.fault_flags = f.failsafe.flags()
                hb.auth = f.auth.state
                f.outbox.send(hb)
            else:
                return

    def heading_sample(self):
        """The sampler just saw a crossing and the controller took it: its frame is filled in a later cycle, from
        what the controller had now. A sample whose frame is still waiting goes out first, at once (crossings in
        consecutive cycles: motor 1 held at theta1 = 0)."""
        if self._sample_due or self._filled is self.m_sample:
            self.flush()
        sch = self.fish.scheduler
        self._sample_target_mrad = sch.heading_target_mrad
        self._sample_theta2_q8 = sch.controller.target_q8
        self._sample_due = True

    def flush(self):
        """Send what waits (a filled frame, a heading sample not filled yet) now: before a new sample, and for
        tests that read a frame right after the cycle that made it."""
        f = self.fish
        if self._filled is not None:
            f.outbox.send(self._filled)
            self._filled = None
        if self._sample_due:
            self._fill_sample()
            f.outbox.send(self._filled)
            self._filled = None

    def _fill_sample(self):
        """HEADING_SAMPLE's fields (time: the interpolated crossing instant, from this cycle's tick)."""
        f = self.fish
        s = f.scheduler.sampler
        e = self.m_sample
        ago_ms = f.clock.ticks_diff(f.uptime.last_ticks, s.time_us) // 1000
        f.uptime.stamp(ago_ms if 0 <= ago_ms < 65536 else 0)
        e.time_ms_hi = f.uptime.stamp_hi
        e.time_ms_lo = f.uptime.stamp_lo
        e.sample_count_hi = (s.count >> 16) & 0xFFFF
        e.sample_count_lo = s.count & 0xFFFF
        e.heading_mrad = self.sample_heading_mrad = wrap_mrad(s.heading_mrad)
        e.heading_avg_mrad = wrap_mrad(s.average_mrad)
        e.target_mrad = self._sample_target_mrad
        e.theta2_target_mrad = to_i16(q8_to_mrad(self._sample_theta2_q8))
        e.error_mrad = wrap_mrad(self._sample_target_mrad - f.sample_psi_mrad)
        self._sample_due = False
        self._filled = e

    def fill_telemetry(self):
        """TELEMETRY's fields, from this cycle's state (sent by the next cycle's tick)."""
        f = self.fish
        t = self.m_tel
        m = f.master
        sch = f.scheduler
        t.time_ms_hi = f.uptime.hi
        t.time_ms_lo = f.uptime.lo
        t.cycle_hi = f.cycles_hi
        t.cycle_lo = f.cycles_lo
        t.mode = sch.mode
        t.fault_flags = f.failsafe.flags()
        # integers only: TELEMETRY is sent every few cycles, it must not make floats
        t.theta1_mrad = pulses_to_mrad(wrap_pulses(m.pos[0]))
        t.theta2_mrad = pulses_to_mrad(wrap_pulses(m.pos[1] - MOTOR2_HOMING_OFFSET))
        t.omega1_mradps = to_i16(velocity_lsb_to_mradps(m.vel[0]))
        t.omega2_mradps = to_i16(velocity_lsb_to_mradps(m.vel[1]))
        t.load1_permille = m.load[0]
        t.load2_permille = m.load[1]
        t.voltage_mv = f.failsafe.voltage_mv
        t.heading_mrad = f.imu.heading_mrad
        t.yaw_rate_mradps = max(-32768, min(32767, f.imu.yaw_rate_mradps))
        t.sample_heading_mrad = self.sample_heading_mrad  # wrapped when the sample came (heading_sample)
        t.theta2_cmd_mrad = to_i16(q8_to_mrad(sch.theta2_cmd_q8))
        t.freq_mhz = sch.freq_mhz
        beat = sch.sampler.beat_mhz()  # the beat measured over the last revolution, else motor 1's speed now
        if beat >= 0:
            t.freq_meas_mhz = to_i16(beat if m.vel[0] >= 0 else -beat)
        else:
            t.freq_meas_mhz = to_i16(velocity_lsb_to_mhz(m.vel[0]))
        t.phase_error_mrad = pulses_to_mrad(sch.phase_error_pulses)
        t.dxl_errors = (m.timeouts + m.errors + m.stale + m.late + m.rx.crc_errors) & 0xFFFF
        t.imu_errors = f.imu.errors & 0xFFFF
        t.link_errors = f.link.rx.crc_errors & 0xFFFF
        t.link_discarded = f.link.discarded() & 0xFFFF
        t.loop_overruns = f.overruns & 0xFFFF
        t.cycle_us = min(f.cycle_us, 65535)
        t.hw_error1 = m.hw_error[0] & 0xFF
        t.hw_error2 = m.hw_error[1] & 0xFF
        t.servo_state = f.supervisor.take_servo_state()
        t.imu_health = f.imu_monitor.health
        t.imu_calib = f.imu.calib
        t.auth_rejected = f.auth.rejected
