"""IMU health: is the heading the BNO055 gives one to steer by?

- silent: no good read for `silent_ms` (the failsafe monitor's IMU_LOSS uses it);
- frozen: the fused heading and the gyro give the very same raw values for IMU_FREEZE_MS while the tail beats
  (a swimming head always yaws, so a real sensor's output changes); then frozen until the output changes;
- magnetically disturbed: the change of the magnetic heading disagrees with the integrated gyro by more than
  IMU_DIST_MRAD. The residual r = heading - integral of the gyro is followed by a fast filter (0.1 s, it
  smooths the heading's noise) and a slow one (5 s, it absorbs a slow gyro bias); their difference is how far
  the magnetometer has moved away from the gyro lately. A disturbance switched on (a magnet, a steel hull) or a
  hard-iron offset (the heading then swings less, or more, than the head really does) shows there. While
  disturbed the slow filter is held: the disturbance is present until the heading agrees with the gyro's
  reckoning from before it (CLEAR_FAULT is refused till then; a read gap restarts the comparison). A constant
  offset present from power-on is indistinguishable from north and is not detected (no IMU can).

All in integer micro- and milliradians: nothing here allocates.
"""

from firmware_py.gen import fishlink_msgs as fl
from firmware_py.timebase import age_add

TAU_FAST_MS = 100
TAU_SLOW_MS = 5000
DISTURBED_MS = 100  # the disagreement must last this long
GAP_MS = 100  # a read gap longer than this restarts the comparison (its integral would be meaningless)
BEAT_MIN_LSB = 20  # motor 1 Present Velocity above this: the tail beats
RECENTRE_URAD = 1 << 27


class ImuMonitor:
    def __init__(self, params):
        self.params = params
        self._values = params.values  # read by index every cycle (a get() by name costs a call and a lookup)
        ix = params.index
        self._freeze_ms_i, self._dist_mrad_i, self._imu_ms_i = ix["IMU_FREEZE_MS"], ix["IMU_DIST_MRAD"], ix["FS_IMU_MS"]
        self.health = fl.IMU_HEALTH_NOT_READY
        self.silent_ms = 0
        self.seen = False
        self.same_ms = 0
        self.beat_ms = 0
        self.frozen = False
        self.disturbed = False
        self.deviation_urad = 0
        self._dist_ms = 0
        self._prev_heading = -1
        self._prev_gyro = 0
        self._prev_yaw_mrad = 0
        self._r = 0  # heading minus integrated gyro (urad), and its fast and slow filters
        self._fast = 0
        self._slow = 0
        self._have = False

    def update(self, step_ms, imu, motor1_vel_lsb):
        if motor1_vel_lsb > BEAT_MIN_LSB or motor1_vel_lsb < -BEAT_MIN_LSB:
            self.beat_ms = age_add(self.beat_ms, step_ms)
        else:
            self.beat_ms = 0
        if not imu.fresh:
            self.silent_ms = age_add(self.silent_ms, step_ms)
            if self.silent_ms > GAP_MS:
                self._have = False
            self._set_health()
            return
        gap = self.silent_ms if self.silent_ms > step_ms else step_ms  # a stalled loop is a gap too
        self.silent_ms = 0
        self.seen = True
        # frozen: the same raw output while the head must be moving
        if imu.heading_lsb == self._prev_heading and imu.gyro_lsb == self._prev_gyro:
            self.same_ms = age_add(self.same_ms, step_ms)
        else:
            self.same_ms = 0
        self._prev_heading = imu.heading_lsb
        self._prev_gyro = imu.gyro_lsb
        limit = self._values[self._freeze_ms_i]
        # frozen once the tail beat through it; then until the output changes (in FAILSAFE the tail is still)
        self.frozen = self.same_ms >= limit and (self.beat_ms >= limit or self.frozen)
        if self.frozen:  # a frozen output says nothing against the gyro: compared again once it moves
            self._have = False
            self._dist_ms = 0
            self.disturbed = False
        else:
            self._against_gyro(step_ms, imu, gap)
        self._set_health()

    def _against_gyro(self, step_ms, imu, gap):
        """Disturbed: the magnetic heading against the gyro (update's second half, in its own frame)."""
        dt = step_ms if step_ms < GAP_MS else GAP_MS
        if not self._have or gap > GAP_MS:
            self._have = True
            self._r = self._fast = self._slow = 0
        else:
            self._r += (imu.yaw_mrad - self._prev_yaw_mrad) * 1000 - imu.yaw_rate_mradps * dt
            self._fast += (self._r - self._fast) * dt // TAU_FAST_MS
            if not self.disturbed:  # held while disturbed: the reference from before it (a disturbance that
                self._slow += (self._r - self._slow) * dt // TAU_SLOW_MS  # stays is present until it is gone)
            if self._r > RECENTRE_URAD or self._r < -RECENTRE_URAD:  # keep every value a small int
                self._recentre()
        self._prev_yaw_mrad = imu.yaw_mrad
        self.deviation_urad = self._fast - self._slow
        bound = self._values[self._dist_mrad_i] * 1000
        if self.deviation_urad > bound or self.deviation_urad < -bound:
            self._dist_ms = age_add(self._dist_ms, step_ms)
        else:
            self._dist_ms = 0
        self.disturbed = self._dist_ms >= DISTURBED_MS

    def _recentre(self):
        c = self._r
        self._r -= c
        self._fast -= c
        self._slow -= c

    def _set_health(self):
        if not self.seen:
            self.health = fl.IMU_HEALTH_NOT_READY
        elif self.silent_ms > self._values[self._imu_ms_i]:
            self.health = fl.IMU_HEALTH_NO_DATA
        elif self.frozen:
            self.health = fl.IMU_HEALTH_FROZEN
        elif self.disturbed:
            self.health = fl.IMU_HEALTH_MAG_DISTURBED
        else:
            self.health = fl.IMU_HEALTH_OK

    def faults(self):
        """FAULT bits of what is wrong right now (IMU_LOSS, IMU_FROZEN, MAG_DISTURBED)."""
        bits = 0
        if self.silent_ms > self._values[self._imu_ms_i]:
            bits |= fl.FAULT_IMU_LOSS
        if self.frozen:
            bits |= fl.FAULT_IMU_FROZEN
        if self.disturbed:
            bits |= fl.FAULT_MAG_DISTURBED
        return bits

    def trusted(self):
        return self.health == fl.IMU_HEALTH_OK
