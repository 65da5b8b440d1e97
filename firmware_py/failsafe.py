"""The failsafe monitor: which faults are present, which of them put the fish in FAILSAFE, and what stays
latched. Every timer is an age in milliseconds that saturates (firmware_py.timebase), so a fault never clears
itself by a clock wrapping around.

| fault          | present while                                        | trips FAILSAFE in         |
| LINK_LOSS      | no frame from the host for FS_LINK_MS, swimming      | swimming modes            |
| SERVO_COMM     | FS_SERVO_MISS servo reads in a row failed            | every mode                |
| SERVO_HW       | a servo reports Hardware Error Status bits           | every mode                |
| IMU_LOSS       | no good IMU read for FS_IMU_MS                       | swimming modes            |
| LOW_BATTERY    | the measured voltage below FS_BATT_MV for FS_BATT_MS | every mode                |
| WATCHDOG       | (set by the loop: a cycle took 10 periods)           | every mode                |
| SERVO_STOPPED  | a servo stopped obeying and could not be re-armed    | every mode                |
| IMU_FROZEN     | identical IMU output while the tail beats            | HEADING (steers by it)    |
| MAG_DISTURBED  | magnetic heading disagrees with the gyro             | HEADING                   |
| SAFE_MODE      | this boot is a safe-mode boot (firmware_py.crash)    | every mode                |

A trip latches its bit until CLEAR_FAULT, which is accepted only when nothing is present any more.
"""

from firmware_py.dxl_master import hw_error_text
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.modes import MODE_HEADING, SWIMMING
from firmware_py.timebase import age_add

ANY_MODE = (fl.FAULT_SERVO_COMM | fl.FAULT_SERVO_HW | fl.FAULT_LOW_BATTERY | fl.FAULT_WATCHDOG | fl.FAULT_SERVO_STOPPED
            | fl.FAULT_SAFE_MODE)
STICKY = fl.FAULT_WATCHDOG | fl.FAULT_SAFE_MODE  # set from outside the monitor (the loop, the boot): they stay
SWIMMING_ONLY = fl.FAULT_LINK_LOSS | fl.FAULT_IMU_LOSS
HEADING_ONLY = fl.FAULT_IMU_FROZEN | fl.FAULT_MAG_DISTURBED
_ORDER = (fl.FAULT_SAFE_MODE,
          fl.FAULT_SERVO_HW, fl.FAULT_SERVO_STOPPED, fl.FAULT_SERVO_COMM, fl.FAULT_LOW_BATTERY, fl.FAULT_IMU_LOSS,
          fl.FAULT_IMU_FROZEN, fl.FAULT_MAG_DISTURBED, fl.FAULT_LINK_LOSS, fl.FAULT_WATCHDOG)


class FailsafeMonitor:
    def __init__(self, params, master, imu_monitor, supervisor):
        self.params = params
        self.master = master
        self.imu_monitor = imu_monitor
        self.supervisor = supervisor
        self._values = params.values  # read by index every cycle (a get() by name costs a call and a lookup)
        ix = params.index
        self._servo_miss_i, self._batt_mv_i = ix["FS_SERVO_MISS"], ix["FS_BATT_MV"]
        self._batt_ms_i, self._link_ms_i = ix["FS_BATT_MS"], ix["FS_LINK_MS"]
        self.latched = 0
        self.active = 0
        self.batt_low_ms = 0
        self.voltage_mv = 0
        self.cause = ""  # the text of the last trip

    def flags(self):
        return self.latched | self.active

    def check(self, step_ms, mode, host_silent_ms, servo_stopped):
        """This cycle's present faults; returns the bits that newly trip FAILSAFE (0: nothing new)."""
        active = servo_stopped
        if self.master.consecutive_failures >= self._values[self._servo_miss_i]:
            active |= fl.FAULT_SERVO_COMM
        if (self.master.hw_error[0] | self.master.hw_error[1]) & 0xFF:
            active |= fl.FAULT_SERVO_HW
        active |= self.imu_monitor.faults()
        volts = self.master.voltage_dv[0] * 100
        self.voltage_mv = volts
        if 0 < volts < self._values[self._batt_mv_i]:
            self.batt_low_ms = age_add(self.batt_low_ms, step_ms)
            if self.batt_low_ms >= self._values[self._batt_ms_i]:
                active |= fl.FAULT_LOW_BATTERY
        else:
            self.batt_low_ms = 0
        if mode in SWIMMING and host_silent_ms > self._values[self._link_ms_i]:
            active |= fl.FAULT_LINK_LOSS
        active |= self.active & STICKY  # set by the loop and the boot: WATCHDOG until cleared, SAFE_MODE all boot
        self.active = active
        return self._trip(active, mode)

    def _trip(self, active, mode):
        """The faults of `active` that trip FAILSAFE in this mode and were not latched: latched now, the first
        one's text in `cause`; returns them."""
        trips = active & ANY_MODE
        if mode in SWIMMING:
            trips |= active & SWIMMING_ONLY
        if mode == MODE_HEADING:
            trips |= active & HEADING_ONLY
        new = trips & ~self.latched
        if new:
            self.latched |= trips
            self.cause = self.describe(new)
        return new

    def watchdog(self):
        """The loop saw a cycle take too long."""
        self.active |= fl.FAULT_WATCHDOG

    def describe(self, bits):
        """One line for the first fault in `bits` (allocates: on a trip only)."""
        for bit in _ORDER:
            if bits & bit:
                if bit == fl.FAULT_SERVO_HW:
                    m = self.master
                    for k in range(m.n):
                        if m.hw_error[k] & 0xFF:
                            return ("servo hardware error (servo " + str(m.ids[k]) + ": "
                                    + hw_error_text(m.hw_error[k] & 0xFF) + ")")
                if bit == fl.FAULT_SERVO_STOPPED:
                    return self.supervisor.cause
                if bit == fl.FAULT_LOW_BATTERY:
                    return "low battery " + str(self.voltage_mv) + " mV"
                return _NAMES[bit]
        return "fault " + str(bits)

    def clear(self):
        """CLEAR_FAULT, once the caller has checked nothing is present: unlatch everything."""
        self.latched = 0
        self.active &= ~fl.FAULT_WATCHDOG


_NAMES = {
    fl.FAULT_LINK_LOSS: "link lost",
    fl.FAULT_SERVO_COMM: "servo comm lost",
    fl.FAULT_IMU_LOSS: "IMU lost",
    fl.FAULT_WATCHDOG: "loop watchdog",
    fl.FAULT_IMU_FROZEN: "IMU frozen",
    fl.FAULT_MAG_DISTURBED: "heading disturbed (magnetic)",
    fl.FAULT_SAFE_MODE: "safe mode (crashes)",
}
