"""The mode scheduler: IDLE, SYMMETRIC, ASYMMETRIC, HEADING, FAILSAFE; the legal transitions; the goals each
mode sends the servos (the paper's feedforward drive: motor 1 sets the beat frequency, motor 2 turns with it or
holds theta2; in HEADING mode theta2 comes from the heading controller)."""

from firmware_py.control import HeadingController, HeadingSampler
from firmware_py.dxl_master import MOTOR2_HOMING_OFFSET
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.gen.dxl_consts import DEFAULT_VELOCITY_LIMIT, MODE_POSITION, MODE_VELOCITY
from firmware_py.units import (
    PHASE_DEN,
    PHASE_NUM,
    Q8_PER_PULSE,
    RAD_PER_PULSE,
    div_round_even,
    hz_to_velocity_lsb,
    rad_to_q8,
    to_milli,
    wrap_mrad,
    wrap_pulses,
)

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

VELOCITY_LIMIT_LSB = DEFAULT_VELOCITY_LIMIT  # the servos' Velocity Limit (left at its default)
# The safe state parks the tail straight (IDLE after STOP, or FAILSAFE, from a swimming mode): motor 2 to theta2 = 0
# (position mode, slewed at HDG_SLEW), motor 1 to the nearer crank angle where the reel is centred, 0 or pi (the
# tail angle is 0 at theta1 in {0, pi} when theta2 = 0: hil_sim.plant.kinematics), at no more than PARK_LSB. A
# tail left at its stroke's end is a rudder: the fish swung round 108-157 degrees while it coasted. Straight is not
# enough (the coasting body is unstable in yaw: 40-100 degrees from the yaw rate a STOP leaves), so for COAST_S
# after a STOP, with the IMU trusted, motor 1 steers: the crank off straight by COAST_KP times the error from the
# course swum (_start_coast), at most COAST_MAX, its sign by the half turn (the tail angle's slope in theta1 is
# opposite at 0 and pi); then straight. Once parked, PARK_TORQUE 0 releases both servos' torque.
HALF_TURN_PULSES = 2048
HALF_PULSES = 1024  # half of that: the rounding to the nearer half turn
PARK_LSB = 200  # 46 rpm: the park and the coast steering take a quarter of a beat at most
PARK_DEADBAND = 12  # pulses (1 degree of crank): parked
PARK_GAIN_NUM, PARK_GAIN_SHIFT = 5, 4  # Goal Velocity per pulse of error, 5/16: about 0.2 s to close the error


class ModeScheduler:
    def __init__(self, master, params, imu=None, imu_monitor=None):
        """`imu` and `imu_monitor` steer the coast after a STOP (without them the tail is parked straight at once)."""
        self.master = master
        self.params = params
        self.imu = imu
        self.imu_monitor = imu_monitor
        self.sampler = HeadingSampler(master.clock)
        self.controller = HeadingController(params)
        self.mode = MODE_IDLE
        self.freq_hz = 0.0
        self.freq_mhz = 0  # the same, as TELEMETRY carries it
        self.theta2_target_rad = 0.0  # TURN's theta2
        self.heading_target_mrad = 0  # HOLD_HEADING's target, wrapped into [-pi, pi)
        # the cycle works in integers (no float is made per cycle): theta2 in Q8 (1/256 pulse), the phase error
        # in pulses, the goals in register units
        self.theta2_target_q8 = 0
        self.theta2_cmd_q8 = 0  # what motor 2 is sent (slew-limited)
        self.phase_error_pulses = 0
        self.goal1_lsb = 0  # motor 1's Goal Velocity for freq_hz
        self.goal1 = 0  # the last goals written (register units)
        self.goal2 = 0
        self._dt_s = -1.0  # the cycle the derived integers were made for, and the parameters' version
        self._params_version = -1
        self._phase_kp_milli = 0
        self._slew_q8 = 0
        self.parking = False  # IDLE or FAILSAFE entered from a swimming mode: the tail is being parked straight
        self.parked = False  # ... and it is (both motors where a straight tail wants them, the coast steered)
        self.released = False  # parked with the torque released (PARK_TORQUE 0)
        self.coast_cycles = 0  # cycles of coast steering left
        self.coast_hold_mrad = 0  # the heading the coast is steered to (unwrapped, as the IMU's yaw)
        self._coast_kp_q8 = 0  # derived: crank pulses per mrad of heading error, Q8; the largest offset, pulses
        self._coast_max_pulses = 0

    def swimming(self):
        return self.mode in SWIMMING

    def enter(self, mode):
        """Switch mode; motor 2 changes operating mode where needed, from where it is (no jump)."""
        old = self.mode
        self.mode = mode
        if mode in (MODE_IDLE, MODE_FAILSAFE):
            if old in SWIMMING:
                self.parking = True
                self.parked = False
                self._start_coast(mode, old)
        else:
            self.parking = False
            self.coast_cycles = 0
            if self.released:
                self.released = False
                self.master.set_torque(0, 1)
                self.master.set_torque(1, 1)
        want_position = mode in (MODE_ASYMMETRIC, MODE_HEADING, MODE_FAILSAFE) or self.parking
        m = self.master
        if want_position and m.mode[1] != MODE_POSITION:
            m.set_mode(1, MODE_POSITION)
            m.read_state()
        elif mode == MODE_SYMMETRIC and m.mode[1] != MODE_VELOCITY:
            m.set_mode(1, MODE_VELOCITY)
        if want_position and (old not in (MODE_ASYMMETRIC, MODE_HEADING) or mode in (MODE_FAILSAFE, MODE_IDLE)):
            self.theta2_cmd_q8 = wrap_pulses(m.pos[1] - MOTOR2_HOMING_OFFSET) * Q8_PER_PULSE  # from where it is
        self.controller.reset(self.theta2_cmd_q8)
        self.sampler.reset()

    def _start_coast(self, mode, old):
        """After a STOP from swimming with a trusted IMU: steer for COAST_S to the course swum: HOLD_HEADING's
        target; a straight swim's mean heading over its last revolution (the recoil's swing averaged out: the yaw
        at the STOP is up to 20 degrees off it); a turn's yaw now (a turn's mean lags the fish)."""
        self.coast_cycles = 0
        if mode != MODE_IDLE or self.imu is None or not self.imu_monitor.trusted():
            return
        dt_s = self._dt_s if self._dt_s > 0 else 0.01
        self.coast_cycles = int(self.params.get("COAST_S") / dt_s)
        if old == MODE_HEADING:
            self.coast_hold_mrad = self.heading_target_mrad  # wrapped: the error is taken wrapped
        elif old == MODE_SYMMETRIC and self.sampler.beat_mhz() > 0:
            self.coast_hold_mrad = self.sampler.average_mrad
        else:
            self.coast_hold_mrad = self.imu.yaw_mrad

    def limit(self):
        """FREQ_MAX or THETA2_MAX lowered: the command running is brought within them now, not at the next
        command. True if it was."""
        p = self.params
        limited = False
        fmax = p.get("FREQ_MAX")
        if self.freq_hz > fmax:
            self._set_freq(fmax)
            limited = True
        tmax = p.get("THETA2_MAX")
        if self.theta2_target_rad > tmax or self.theta2_target_rad < -tmax:
            self.theta2_target_rad = tmax if self.theta2_target_rad > 0 else -tmax
            self.theta2_target_q8 = rad_to_q8(self.theta2_target_rad)
            limited = True
        return limited

    def _set_freq(self, freq_hz):
        self.freq_hz = freq_hz
        self.freq_mhz = to_milli(freq_hz)
        self.goal1_lsb = hz_to_velocity_lsb(freq_hz)  # one motor-1 turn per tail beat

    def stop(self):
        """Propulsion off (IDLE; in FAILSAFE the mode stays)."""
        self._set_freq(0.0)
        if self.mode != MODE_FAILSAFE:
            self.enter(MODE_IDLE)

    def command(self, mode, freq_hz, theta2_rad, heading_rad):
        """A validated command: set its targets and switch."""
        self._set_freq(freq_hz if mode in SWIMMING else 0.0)
        self.theta2_target_rad = theta2_rad
        self.theta2_target_q8 = rad_to_q8(theta2_rad)
        self.heading_target_mrad = wrap_mrad(to_milli(heading_rad))
        self.enter(mode)

    def failsafe(self):
        self._set_freq(0.0)
        if self.mode != MODE_FAILSAFE:
            self.enter(MODE_FAILSAFE)

    def _derive(self, dt_s):
        """The integers the cycle uses, from the parameters and the cycle length (again when either changes)."""
        p = self.params
        self._dt_s = dt_s
        self._params_version = p.version
        self._phase_kp_milli = to_milli(p.get("PHASE_KP"))  # exact: parameters travel in milli-units
        self._slew_q8 = int(p.get("HDG_SLEW") * dt_s / RAD_PER_PULSE * Q8_PER_PULSE)
        self._coast_kp_q8 = int(p.get("COAST_KP") / 1000 / RAD_PER_PULSE * 256)
        self._coast_max_pulses = int(p.get("COAST_MAX") / RAD_PER_PULSE)

    def drive(self, dt_s):
        """This cycle's goals into goal1 (motor-1 Goal Velocity) and goal2 (motor 2's goal), register units; in
        integers (floats only when the parameters or dt_s change)."""
        if dt_s != self._dt_s or self.params.version != self._params_version:
            self._derive(dt_s)
        goal1 = self.goal1_lsb
        mode = self.mode
        if mode == MODE_SYMMETRIC:
            pos = self.master.pos
            self.phase_error_pulses = wrap_pulses(pos[0] - (pos[1] - MOTOR2_HOMING_OFFSET))
            # motor 2 locked in phase: goal1 + round(PHASE_KP * error), as an exact ratio of integers (the error
            # read back, not kept in a local: one more and this frame would be on the heap)
            goal2 = goal1 + div_round_even(self.phase_error_pulses * self._phase_kp_milli * PHASE_NUM, PHASE_DEN)
            if goal2 > VELOCITY_LIMIT_LSB:
                goal2 = VELOCITY_LIMIT_LSB
            elif goal2 < -VELOCITY_LIMIT_LSB:
                goal2 = -VELOCITY_LIMIT_LSB
        else:
            self.phase_error_pulses = 0
            if mode == MODE_ASYMMETRIC or mode == MODE_HEADING or mode == MODE_FAILSAFE or self.parking:
                c = self.controller
                if mode == MODE_ASYMMETRIC:
                    c.target_q8 = self.theta2_target_q8
                elif mode != MODE_HEADING:  # FAILSAFE, or IDLE parking: the tail straight
                    c.target_q8 = 0
                    goal1 = self.park_goal1() if self.parking else 0
                self.theta2_cmd_q8 = c.step(self._slew_q8)
                goal2 = MOTOR2_HOMING_OFFSET + ((self.theta2_cmd_q8 + (Q8_PER_PULSE >> 1)) >> 8)
            elif self.master.mode[1] == MODE_POSITION:
                # IDLE: motor 1 stopped; motor 2 stopped where it is (velocity) or held (position)
                goal1 = 0
                goal2 = MOTOR2_HOMING_OFFSET + ((self.theta2_cmd_q8 + (Q8_PER_PULSE >> 1)) >> 8)
            else:
                goal1 = 0
                goal2 = 0
        self.goal1 = goal1
        self.goal2 = goal2

    def park_goal1(self):
        """Motor 1's Goal Velocity towards the nearer straight-tail crank angle (a multiple of half a turn), off it
        by the coast steering while that lasts; 0 once there, `parked` when motor 2 is at theta2 = 0 too."""
        if self.released or not self.master.fresh[0]:  # a position not read this cycle is no position to steer by
            return 0
        pos = self.master.pos[0]
        e = ((pos + HALF_PULSES) & (HALF_TURN_PULSES - 1)) - HALF_PULSES  # pulses from straight
        if self.coast_cycles > 0:
            self.coast_cycles -= 1
            e -= self.coast_pulses(pos)
        elif -PARK_DEADBAND <= e <= PARK_DEADBAND:
            if self.theta2_cmd_q8 == 0 and not self.parked:
                self.on_parked()
            return 0
        e = -((e * PARK_GAIN_NUM) >> PARK_GAIN_SHIFT)
        return PARK_LSB if e > PARK_LSB else -PARK_LSB if e < -PARK_LSB else e

    def coast_pulses(self, pos):
        """The coast steering's crank offset from straight (pulses): COAST_KP times the heading error, clamped,
        its sign by the half turn motor 1 parks at; 0 (and the steering over) once the IMU is not trusted."""
        if not self.imu_monitor.trusted():
            self.coast_cycles = 0
            return 0
        e = (wrap_mrad(self.coast_hold_mrad - self.imu.yaw_mrad) * self._coast_kp_q8) >> 8
        m = self._coast_max_pulses
        e = m if e > m else -m if e < -m else e
        return -e if (pos + HALF_PULSES) // HALF_TURN_PULSES & 1 else e

    def on_parked(self):
        """The tail is straight: torque held or released (PARK_TORQUE)."""
        self.parked = True
        if self.params.get("PARK_TORQUE") == 0:
            self.master.set_torque(0, 0)
            self.master.set_torque(1, 0)
            self.released = True

    def on_sample(self, psi_mrad):
        """A heading sample, mrad, unwrapped (the controller's input in HEADING mode)."""
        if self.mode == MODE_HEADING:
            s = self.sampler
            self.controller.on_sample(self.heading_target_mrad, psi_mrad, s.time_us, self.master.clock)
