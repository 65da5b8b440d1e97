"""The mode scheduler: IDLE, SYMMETRIC, ASYMMETRIC, HEADING, FAILSAFE; the legal transitions; the goals each
mode sends the servos (the paper's feedforward drive: motor 1 sets the beat frequency, motor 2 turns with it or
holds theta2; in HEADING mode theta2 comes from the heading controller)."""

from firmware_py.control import HeadingController, HeadingSampler, wrap_rad
from firmware_py.dxl_master import MOTOR2_HOMING_OFFSET
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.gen.dxl_consts import DEFAULT_VELOCITY_LIMIT, MODE_POSITION, MODE_VELOCITY
from firmware_py.units import hz_to_velocity_lsb, pulses_to_rad, rad_to_pulses, radps_to_velocity_lsb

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
        self.sampler = HeadingSampler()
        self.controller = HeadingController(params)
        self.mode = MODE_IDLE
        self.freq_hz = 0.0
        self.theta2_target_rad = 0.0  # TURN's theta2
        self.heading_target_rad = 0.0  # HOLD_HEADING's target
        self.theta2_cmd_rad = 0.0  # what motor 2 is sent (slew-limited)
        self.phase_error_rad = 0.0
        self.goal1 = 0  # the last goals written (register units)
        self.goal2 = 0

    def theta(self, k):
        """Motor angle (rad) as read back: motor 1 from 0, motor 2 from its homing offset; multi-turn."""
        pos = self.master.pos[k]
        if k == 1:
            pos -= MOTOR2_HOMING_OFFSET
        return pulses_to_rad(pos)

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
        theta2_now = wrap_rad(self.theta(1))
        if want_position and (old not in (MODE_ASYMMETRIC, MODE_HEADING) or mode == MODE_FAILSAFE):
            self.theta2_cmd_rad = theta2_now
        self.controller.reset(self.theta2_cmd_rad)
        if mode == MODE_HEADING:
            self.controller.theta2_target_rad = self.theta2_cmd_rad
        self.sampler.reset()

    def stop(self):
        """Propulsion off (IDLE; in FAILSAFE the mode stays)."""
        self.freq_hz = 0.0
        if self.mode != MODE_FAILSAFE:
            self.enter(MODE_IDLE)

    def command(self, mode, freq_hz, theta2_rad, heading_rad):
        """A validated command: set its targets and switch."""
        self.freq_hz = freq_hz if mode in SWIMMING else 0.0
        self.theta2_target_rad = theta2_rad
        self.heading_target_rad = wrap_rad(heading_rad)
        self.enter(mode)

    def failsafe(self):
        self.freq_hz = 0.0
        if self.mode != MODE_FAILSAFE:
            self.enter(MODE_FAILSAFE)

    def drive(self, dt_s):
        """Goals for this cycle: (motor-1 Goal Velocity, motor-2 goal) in register units."""
        goal1 = hz_to_velocity_lsb(self.freq_hz)  # one motor-1 turn per tail beat
        mode = self.mode
        if mode == MODE_SYMMETRIC:
            err = wrap_rad(self.theta(0) - self.theta(1))
            self.phase_error_rad = err
            goal2 = goal1 + radps_to_velocity_lsb(self.params.get("PHASE_KP") * err)  # motor 2 locked in phase
            if goal2 > VELOCITY_LIMIT_LSB:
                goal2 = VELOCITY_LIMIT_LSB
            elif goal2 < -VELOCITY_LIMIT_LSB:
                goal2 = -VELOCITY_LIMIT_LSB
        else:
            self.phase_error_rad = 0.0
            if mode in (MODE_ASYMMETRIC, MODE_HEADING, MODE_FAILSAFE):
                if mode == MODE_ASYMMETRIC:
                    self.controller.theta2_target_rad = self.theta2_target_rad
                elif mode == MODE_FAILSAFE:
                    self.controller.theta2_target_rad = 0.0
                    goal1 = 0
                self.theta2_cmd_rad = self.controller.step(dt_s)
                goal2 = MOTOR2_HOMING_OFFSET + rad_to_pulses(self.theta2_cmd_rad)
            elif self.master.mode[1] == MODE_POSITION:
                # IDLE: motor 1 stopped; motor 2 stopped where it is (velocity) or held (position)
                goal1 = 0
                goal2 = MOTOR2_HOMING_OFFSET + rad_to_pulses(self.theta2_cmd_rad)
            else:
                goal1 = 0
                goal2 = 0
        self.goal1 = goal1
        self.goal2 = goal2
        return goal1, goal2

    def on_sample(self, psi_rad):
        """A heading sample (the controller's input in HEADING mode)."""
        if self.mode == MODE_HEADING:
            s = self.sampler
            self.controller.on_sample(self.heading_target_rad, psi_rad, s.time_us, self.master.clock.ticks_diff)
