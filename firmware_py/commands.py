"""COMMAND handling: each command checked against the mode, its ranges and the fish's health, then acted on
and acknowledged with a result, a reason and a detail text. STOP is accepted in every mode and from every host
the link admits (it only ever makes the fish safer; with a signing key, only the key holder's): in FAILSAFE it
stops propulsion and the fault stays latched."""

from firmware_py.gen import fishlink_msgs as fl
from firmware_py.modes import (
    LEGAL,
    MODE_ASYMMETRIC,
    MODE_FAILSAFE,
    MODE_HEADING,
    MODE_IDLE,
    MODE_NAMES,
    MODE_SYMMETRIC,
    SWIMMING,
)
from firmware_py.units import from_milli, to_milli

CMD_TO_MODE = {fl.CMD_IDLE: MODE_IDLE, fl.CMD_STOP: MODE_IDLE, fl.CMD_SWIM: MODE_SYMMETRIC,
               fl.CMD_TURN: MODE_ASYMMETRIC, fl.CMD_HOLD_HEADING: MODE_HEADING}
_RID = fl.Command.MSG_ID


class CommandHandler:
    def __init__(self, outbox, scheduler, failsafe, supervisor, imu_monitor, master, params, imu=None):
        self.outbox = outbox
        self.scheduler = scheduler
        self.failsafe = failsafe
        self.supervisor = supervisor
        self.imu_monitor = imu_monitor
        self.imu = imu  # initialised again by a CLEAR_FAULT after a failed boot
        self.master = master
        self.params = params
        self.boot_error = None  # set by the boot when the servos never came up
        self.long_work = False  # this cycle did slow work on purpose (a servo reboot): not a stuck loop
        self.reboot = False  # a REBOOT was accepted: the loop ends after this cycle and the board resets

    def _ack(self, c, result, reason, detail):
        self.outbox.ack(c.token, _RID, c.command, result, reason, detail)

    def on_command(self, c, spec_ok):
        cmd = c.command
        if cmd == fl.CMD_STOP:
            failsafe = self.scheduler.mode == MODE_FAILSAFE
            self.scheduler.stop()
            self._ack(c, fl.RESULT_ACCEPTED, fl.REASON_NONE,
                      "stopped; failsafe stays latched" if failsafe else "IDLE")
            return
        if not spec_ok:
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_SPEC_MISMATCH, "host speaks another fishlink spec")
            return
        if cmd == fl.CMD_CLEAR_FAULT:
            self._clear_fault(c)
            return
        if cmd == fl.CMD_REBOOT:
            if self.scheduler.mode in SWIMMING:
                self._ack(c, fl.RESULT_REJECTED, fl.REASON_ILLEGAL_TRANSITION, "reboot: stop first")
                return
            self._ack(c, fl.RESULT_ACCEPTED, fl.REASON_NONE, "rebooting")
            self.reboot = True
            self.long_work = True  # (the loop reads it every cycle: the REBOOT costs it no other look)
            return
        target = CMD_TO_MODE.get(cmd, -1)
        if target < 0:
            self._ack(c, fl.RESULT_UNSUPPORTED, fl.REASON_UNKNOWN_COMMAND, "unknown command")
            return
        mode = self.scheduler.mode
        if target not in LEGAL[mode]:
            if mode == MODE_FAILSAFE:  # the refusal names what put the fish there (detail is 40 characters)
                self._ack(c, fl.RESULT_REJECTED, fl.REASON_FAILSAFE_ACTIVE,
                          "failsafe: " + (self.failsafe.cause or "cause unknown"))
            else:
                self._ack(c, fl.RESULT_REJECTED, fl.REASON_ILLEGAL_TRANSITION, MODE_NAMES[mode] + " -> "
                          + MODE_NAMES[target])
            return
        if target in SWIMMING and not 0 < c.freq_mhz <= to_milli(self.params.get("FREQ_MAX")):
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE,
                      "freq_hz must be in (0, " + str(self.params.get("FREQ_MAX")) + "]")
            return
        if target == MODE_ASYMMETRIC and abs(c.theta2_mrad) > to_milli(self.params.get("THETA2_MAX")):
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, "theta2 beyond THETA2_MAX")
            return
        if target == MODE_HEADING and not self.imu_monitor.trusted():
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT, "no trusted IMU heading")
            return
        self.scheduler.command(target, from_milli(c.freq_mhz), from_milli(c.theta2_mrad), from_milli(c.target_mrad))
        self._ack(c, fl.RESULT_ACCEPTED, fl.REASON_NONE, MODE_NAMES[target])

    def _clear_fault(self, c):
        fs = self.failsafe
        if self.scheduler.mode != MODE_FAILSAFE:
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_NOT_IN_FAILSAFE, "not in failsafe")
            return
        if fs.active & fl.FAULT_SERVO_HW and not self.recover_hardware():
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT, "servo hardware error persists after reboot")
            return
        if fs.active & fl.FAULT_SERVO_STOPPED or self.supervisor.stopped:
            self.long_work = True
            if not self.supervisor.clear():
                self._ack(c, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT, "servo still not obeying")
                return
            fs.active &= ~fl.FAULT_SERVO_STOPPED
        present = fs.active & ~(fl.FAULT_SERVO_HW | fl.FAULT_SERVO_STOPPED | fl.FAULT_WATCHDOG)
        if present:
            self._ack(c, fl.RESULT_REJECTED, fl.REASON_FAULT_PRESENT, "fault still present: " + fs.describe(present))
            return
        if self.boot_error is not None:  # the boot sequence's steps again, the IMU's too (it never ran if the
            self.long_work = True  # servos failed first; a chip back from silence is in CONFIG mode, no heading)
            error = self.master.startup()
            if error is None and self.imu is not None and not self.imu.ready:
                error = self.imu.init()
            if error is None:
                error = self.master.arm_watchdog()
            if error is not None:
                self._ack(c, fl.RESULT_FAILED, fl.REASON_FAULT_PRESENT, "boot still failing: " + error)
                return
            self.boot_error = None
            self.supervisor.enabled = True
        fs.clear()
        self.scheduler.enter(MODE_IDLE)
        self._ack(c, fl.RESULT_ACCEPTED, fl.REASON_NONE, "failsafe cleared")

    def recover_hardware(self):
        """A servo's hardware error stays until it reboots: reboot the ones with an error, set them up again,
        and read the state back. True when every servo is clean."""
        m = self.master
        self.long_work = True
        faulty = 0
        for k in range(m.n):
            if m.hw_error[k] & 0xFF:
                faulty |= 1 << k
        m.reboot(faulty)
        if m.startup() is not None or m.arm_watchdog() is not None or not m.read_state():
            return False
        if (m.hw_error[0] | m.hw_error[1]) & 0xFF:
            return False
        self.failsafe.active &= ~fl.FAULT_SERVO_HW
        return True
