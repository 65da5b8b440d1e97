"""Heading sampler and heading controller (the paper's §IV-B, and docs/design.md §3 erratum 5).

Sampler: each time motor 1 crosses theta1 = 0 (mod one turn, either direction) the heading is interpolated
at the crossing instant and published; a revolution-averaged heading (the mean yaw over the last motor-1
turn) is kept too, which removes the head-recoil bias of the theta1 = 0 sample.

Controller: at each sample theta2 = sat(kp wrap(psi_t - psi) + ki I), I with anti-windup; between samples the
command moves towards that value at a slew limit.
"""

from firmware_py.gen.dxl_consts import PULSES_PER_REV
from firmware_py.units import rad_to_q8, to_milli, urad_to_q8, wrap_mrad

TURN = PULSES_PER_REV  # pulses per motor turn
AGE_MAX_US = 1 << 29  # a crossing's age saturates here (small ints; 537 s is "long ago")


class HeadingSampler:
    def __init__(self, clock):
        self.clock = clock  # its ticks_diff (the clock itself is kept: a bound method would be an allocation)
        self.count = 0
        self.time_us = 0  # interpolated crossing instant (clock ticks)
        self.heading_mrad = 0  # yaw at the crossing (unwrapped, CCW)
        self.average_mrad = 0  # mean yaw over the last revolution
        self.period_us = 0  # time between the last two crossings: the tail beat as measured (0: none yet)
        self.age_us = AGE_MAX_US  # time since the last crossing, saturating
        self._prev_pos = 0
        self._prev_yaw = 0
        self._prev_t = 0
        self._have = False
        self._sum = 0
        self._n = 0
        self._frac_num = 0  # the last crossing's interpolation (_crossing, then _interpolate)
        self._span = 1

    def reset(self):
        self._have = False
        self.period_us = 0
        self.age_us = AGE_MAX_US
        self._sum = 0
        self._n = 0

    def beat_mhz(self):
        """The tail-beat frequency from the last revolution's period (mHz), or -1 when there is none to trust
        (no two crossings yet, or the last one longer ago than two periods: the beat slowed or stopped)."""
        p = self.period_us
        if p <= 0 or self.age_us > 2 * p:
            return -1
        return 1000000000 // p

    def update(self, pos1, yaw_mrad, t_us):
        """Feed one control cycle: motor-1 Present Position (multi-turn pulses), unwrapped yaw, time (ticks of the
        clock given at construction); True when motor 1 crossed theta1 = 0 since the last cycle."""
        if not self._have:
            self._have = True
            self._prev_pos, self._prev_yaw, self._prev_t = pos1, yaw_mrad, t_us
            return False
        self._sum += yaw_mrad
        self._n += 1
        dt = self.clock.ticks_diff(t_us, self._prev_t)
        if dt > 0:
            self.age_us = min(self.age_us + dt, AGE_MAX_US)
        if self._prev_pos // TURN == pos1 // TURN:
            self._prev_pos, self._prev_yaw, self._prev_t = pos1, yaw_mrad, t_us
            return False
        self._crossing(pos1, yaw_mrad, t_us)  # once a turn: its own frame, the cycle's stays small
        self._prev_pos, self._prev_yaw, self._prev_t = pos1, yaw_mrad, t_us
        return True

    def _crossing(self, pos1, yaw_mrad, t_us):
        """Motor 1 crossed a multiple of a turn between the last cycle and this one: the sample, interpolated. (In
        two parts, so that each frame fits in the 11 words MicroPython keeps off the heap: the one function took
        17, a heap frame at every tail beat, ~20k instructions on the unix port.)"""
        p0 = self._prev_pos
        k = pos1 // TURN
        if k < p0 // TURN:
            k = p0 // TURN  # the multiple of a turn crossed: the start of the later of the two turns
        self._frac_num = k * TURN - p0  # the step's fraction before the crossing: _frac_num / _span
        self._span = pos1 - p0
        self._interpolate(yaw_mrad, t_us)

    def _interpolate(self, yaw_mrad, t_us):
        clock = self.clock
        dt = clock.ticks_diff(t_us, self._prev_t)
        crossing_us = (self._prev_t + dt * self._frac_num // self._span) & ((1 << 30) - 1)
        if self.count and self.age_us < AGE_MAX_US:
            self.period_us = clock.ticks_diff(crossing_us, self.time_us)
        self.age_us = clock.ticks_diff(t_us, crossing_us)
        self.time_us = crossing_us
        self.heading_mrad = self._prev_yaw + (yaw_mrad - self._prev_yaw) * self._frac_num // self._span
        if self._n:
            self.average_mrad = self._sum // self._n
        self._sum = 0
        self._n = 0
        self.count += 1


class HeadingController:
    """theta2 target and command in Q8 (1/256 pulse) integers. The control law runs once per heading sample: the
    paper's P law in integers (mrad, a milli-unit gain: a sample allocates nothing); with HDG_KI > 0 the integral
    term works in floats (a few per sample)."""

    def __init__(self, params):
        self.params = params
        self.integral = 0.0  # rad s
        self.target_q8 = 0  # theta2 the controller asks for
        self.command_q8 = 0  # slew-limited theta2 sent to motor 2
        self.error_mrad = 0
        self._last_sample_us = -1  # none yet (ticks are never negative)
        self._dt_us = -1  # from the last sample to this one (-1: none before)
        self._version = -1  # the parameters' version the gains below were taken at
        self._kp_milli = 0
        self._lim_q8 = 0
        self._lim_urad = 0

    def reset(self, theta2_now_q8=0):
        self.integral = 0.0
        self.target_q8 = theta2_now_q8
        self.command_q8 = theta2_now_q8
        self._last_sample_us = -1

    def on_sample(self, target_mrad, psi_mrad, t_us, clock):
        """A new heading sample (target and heading in mrad, the heading unwrapped): recompute the theta2 target
        (P, or PI with anti-windup); returns it (Q8). (The gains, the P law and the PI law each in a function of
        their own: each frame within the 11 words MicroPython keeps off the heap, where the one function took 21, a
        heap frame at every tail beat.)"""
        if self.params.version != self._version:  # floats only when a parameter changed
            self._take_gains()
        self.error_mrad = wrap_mrad(target_mrad - psi_mrad)
        self._dt_us = -1 if self._last_sample_us < 0 else clock.ticks_diff(t_us, self._last_sample_us)
        self._last_sample_us = t_us
        ki = self.params.get("HDG_KI")
        q8 = self._pi_q8(ki) if ki > 0 else self._p_q8()
        if q8 > self._lim_q8:
            q8 = self._lim_q8
        elif q8 < -self._lim_q8:
            q8 = -self._lim_q8
        self.target_q8 = q8
        return q8

    def _take_gains(self):
        p = self.params
        self._version = p.version
        self._kp_milli = to_milli(p.get("HDG_KP"))
        self._lim_q8 = rad_to_q8(p.get("THETA2_MAX"))
        self._lim_urad = to_milli(p.get("THETA2_MAX")) * 1000 + 1000  # beyond the exact limit (Q8) below

    def _p_q8(self):
        """The P law in integers: limited first, so that the Q8 conversion stays below 2**30 (no long int on a
        board)."""
        value = self._kp_milli * self.error_mrad  # exact in urad (KP 20 and pi: 62.8 million)
        if value > self._lim_urad:
            value = self._lim_urad
        elif value < -self._lim_urad:
            value = -self._lim_urad
        return urad_to_q8(value)

    def _pi_q8(self, ki):
        """The PI law in floats, as written (a few floats a sample), with conditional integration: no wind-up while
        saturated."""
        e = self.error_mrad / 1000
        value = self._kp_milli * self.error_mrad / 1e6  # the P term, rad
        if self._dt_us > 0:
            lim = self.params.get("THETA2_MAX")
            unsat = value + ki * self.integral
            if not ((unsat > lim and e > 0) or (unsat < -lim and e < 0)):
                self.integral += e * self._dt_us / 1e6
            lim = self.params.get("HDG_I_MAX") / ki  # the integral's bound
            if self.integral > lim:
                self.integral = lim
            elif self.integral < -lim:
                self.integral = -lim
        return rad_to_q8(value + ki * self.integral)

    def step(self, slew_q8):
        """Move the command towards the target by at most slew_q8 (this cycle's slew limit); returns it (Q8)."""
        delta = self.target_q8 - self.command_q8
        if delta > slew_q8:
            delta = slew_q8
        elif delta < -slew_q8:
            delta = -slew_q8
        self.command_q8 += delta
        return self.command_q8
