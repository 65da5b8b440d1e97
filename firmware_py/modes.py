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


class ModeScheduler:
    def __init__(self, master, params):
        self.master = master
        self.params = params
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

    def swimming(self):
        return self.mode in SWIMMING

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
        if want_position and (old not in (MODE_ASYMMETRIC, MODE_HEADING) or mode == MODE_FAILSAFE):
            self.theta2_cmd_q8 = wrap_pulses(m.pos[1] - MOTOR2_HOMING_OFFSET) * Q8_PER_PULSE  # from where it is
        self.controller.reset(self.theta2_cmd_q8)
        self.sampler.reset()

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
            if mode == MODE_ASYMMETRIC or mode == MODE_HEADING or mode == MODE_FAILSAFE:
                c = self.controller
                if mode == MODE_ASYMMETRIC:
                    c.target_q8 = self.theta2_target_q8
                elif mode == MODE_FAILSAFE:
                    c.target_q8 = 0
                    goal1 = 0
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

    def on_sample(self, psi_mrad):
        """A heading sample, mrad, unwrapped (the controller's input in HEADING mode)."""
        if self.mode == MODE_HEADING:
            s = self.sampler
            self.controller.on_sample(self.heading_target_mrad, psi_mrad, s.time_us, self.master.clock)
