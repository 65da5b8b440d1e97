"""The servo supervisor: state reported is state measured. Each cycle it compares what the servos read back
(Torque Enable, Bus Watchdog, Operating Mode, Present Velocity and Position) with what they were told. A servo
that stopped obeying (its Bus Watchdog ran out after a stall of the board, its torque is off after a reboot or a
brown-out, or it does not follow its goal for FS_STALL_MS: a jam) is set up again once; if
that fails, or it stops obeying again within REARM_WINDOW_MS, it is reported stopped (FAULT SERVO_STOPPED, the
fish goes to FAILSAFE) with the cause. Hardware errors are not its business: the failsafe monitor trips on them
(a servo with a hardware error needs a reboot and CLEAR_FAULT)."""

from firmware_py.dxl_master import BUS_WATCHDOG_20MS, WATCHDOG_TRIPPED
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.gen.dxl_consts import MODE_POSITION, MODE_VELOCITY
from firmware_py.timebase import AGE_MAX_MS, age_add

REARM_WINDOW_MS = 10000  # a second stop within this long after a re-arm is a fault, not a hiccup
# ... except a Bus Watchdog that ran out while the board itself stalled (the cycle came after more than the
# watchdog's time): the servos did what they must, the re-arm is not counted against them (two 1.5 s stalls of
# the board 5 s apart ended in SERVO_STOPPED); STALL_GRACE cycles after such a gap
BUS_WATCHDOG_MS = BUS_WATCHDOG_20MS * 20
STALL_GRACE = 3
WATCHDOG_WHY = "bus watchdog ran out"
MIN_GOAL_LSB = 20  # below this Goal Velocity (0.08 Hz) a motor standing still is not disobeying
FOLLOW_FRACTION = 4  # turning at less than a quarter of the goal velocity is not following it
POSITION_SLACK = 300  # pulses (0.46 rad) a position-mode servo may lag its goal
# ... and off it by more than STILL_SLACK (0.08 rad) it must be moving towards it at STILL_LSB (0.7 rpm) at least: a
# servo that follows lags 2 pulses (median) to 125 (a mode switch's slew) and is then moving; a jammed one stands
# still off its goal (a jam in heading hold, the goal within the slack, was caught by the servo's OVERLOAD after
# 12-25 s or never)
STILL_SLACK = 30
STILL_LSB = 3


class ServoSupervisor:
    def __init__(self, master, outbox, params):
        self.master = master
        self.outbox = outbox
        self.params = params
        self._values = params.values  # FS_STALL_MS by index (read twice a cycle)
        self._stall_ms_i = params.index["FS_STALL_MS"]
        n = master.n
        self.stall_ms = [0] * n
        self.since_rearm_ms = [AGE_MAX_MS] * n
        self.rearms = 0
        self.stopped = 0  # bit k: servo k stopped obeying and could not be re-armed
        self.cause = ""
        self.enabled = False  # from the end of a clean boot
        self.recovered = False  # this cycle did a (long) re-arm
        # what was read since the last TELEMETRY took it, in SERVO_STATE's places: bit k servo k's torque read off,
        # bit 2 + k its Bus Watchdog read tripped (a servo re-armed in the cycle that saw it is still reported)
        self.faults_seen = 0
        self.stall_grace = 0  # cycles left after a stall of the board itself (a watchdog trip then is excused)

    def _problem(self, k, goal):
        """Why servo k is not doing what it was told, or None; `goal` is its goal register this cycle."""
        m = self.master
        if m.torque[k] != m.torque_wanted[k]:
            self.faults_seen |= 1 << k
            return "torque off (rebooted or browned out)"
        if m.watchdog[k] == WATCHDOG_TRIPPED:
            self.faults_seen |= 4 << k
            return WATCHDOG_WHY
        if self.stall_ms[k] >= self._values[self._stall_ms_i]:
            return "not following its goal " + str(goal) + " (jammed?)"
        return None

    def _following(self, k, goal):
        m = self.master
        if m.mode[k] == MODE_VELOCITY:
            if -MIN_GOAL_LSB < goal < MIN_GOAL_LSB:
                return True
            v = m.vel[k]
            return (v > 0) == (goal > 0) and FOLLOW_FRACTION * (v if v > 0 else -v) >= (goal if goal > 0 else -goal)
        if m.mode[k] == MODE_POSITION:
            d = m.pos[k] - goal
            if d > POSITION_SLACK or d < -POSITION_SLACK:
                return False
            if d > STILL_SLACK:
                return m.vel[k] <= -STILL_LSB
            if d < -STILL_SLACK:
                return m.vel[k] >= STILL_LSB
            return True
        return True

    def check(self, step_ms, goal1, goal2):
        """After this cycle's state read, with the goals of the last write. Returns FAULT_SERVO_STOPPED if a
        servo is (newly or still) stopped, else 0."""
        self.recovered = False
        if step_ms >= BUS_WATCHDOG_MS:
            self.stall_grace = STALL_GRACE
        elif self.stall_grace:
            self.stall_grace -= 1
        if not self.enabled:
            return self.stopped and fl.FAULT_SERVO_STOPPED
        k = -1
        while k < self.master.n - 1:  # (a `for` loop's iterator takes 4 words: the frame would be on the heap)
            k += 1
            self.since_rearm_ms[k] = age_add(self.since_rearm_ms[k], step_ms)
            if self.stopped & (1 << k) or not self.master.fresh[k] or self.master.hw_error[k] & 0xFF:
                continue
            if not self.master.torque_wanted[k]:  # released on purpose (the tail parked, PARK_TORQUE 0)
                self.stall_ms[k] = 0
                continue
            goal = goal1 if k == 0 else goal2
            if self._following(k, goal):
                self.stall_ms[k] = 0
            else:
                self.stall_ms[k] = age_add(self.stall_ms[k], step_ms)
            why = self._problem(k, goal)
            if why is not None:
                self._stopped(k, why)
        return fl.FAULT_SERVO_STOPPED if self.stopped else 0

    def _stopped(self, k, why):
        m = self.master
        name = "servo " + str(m.ids[k])
        excused = self.stall_grace > 0 and why == WATCHDOG_WHY  # the board stalled, not the servo
        if self.since_rearm_ms[k] >= REARM_WINDOW_MS or excused:
            # (a STATUS_TEXT is cut at 50 characters: "servo 1: bus watchdog ran out: re-arming (stall)" is 48)
            self.outbox.text(fl.SEVERITY_WARNING, name + ": " + why + ": re-arming" + (" (stall)" if excused else ""))
            self.recovered = True
            self.rearms += 1
            if not excused:
                self.since_rearm_ms[k] = 0
            self.stall_ms[k] = 0
            error = m.recover(k)
            if error is None:
                return
            why = why + "; re-arm: " + error
        self.stopped |= 1 << k
        self.cause = name + " stopped: " + why

    def take_servo_state(self):
        """TELEMETRY's servo_state: each servo's Torque Enable and Bus Watchdog as read this cycle, and a torque
        read off or a watchdog read tripped in any cycle since the last call (then forgotten)."""
        m = self.master
        seen = self.faults_seen
        self.faults_seen = 0
        return ((((m.torque[0] == 1) | ((m.torque[1] == 1) << 1)) & ~seen) | (seen & 0xC)
                | ((m.watchdog[0] == WATCHDOG_TRIPPED) << 2) | ((m.watchdog[1] == WATCHDOG_TRIPPED) << 3))

    def clear(self):
        """CLEAR_FAULT: set the stopped servos up again; True if none is left stopped."""
        m = self.master
        for k in range(m.n):
            if self.stopped & (1 << k):
                self.recovered = True
                if m.recover(k) is None:
                    self.stopped &= ~(1 << k)
                    self.stall_ms[k] = 0
                    self.since_rearm_ms[k] = AGE_MAX_MS
        return not self.stopped
