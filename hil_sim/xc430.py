"""The XC430-T150BB-T's electromechanics and its own control loops, shared by the bus emulator and the plant.

Motor: a DC motor behind a 159.6:1 gearbox, seen at the output shaft. At supply V and PWM duty u in
[-1, 1] its torque is the speed-torque line of the datasheet,

    tau = tau_stall * (u * V / 12 - omega / omega_nl),   tau_stall = 1.6 N m, omega_nl = 106 rpm at 12 V,

which gives 1.48 N m / 98 rpm at 11.1 V (datasheet: 1.4 / 99). Current I = |tau| / k_t + I_standby with
k_t = 1.6 N m / 1.4 A. Loops, as ROBOTIS documents them (1 kHz): velocity PI and position PID producing PWM
(KVP = gain/128, KVI = gain/65536, KPP = gain/128, KPI = gain/65536, KPD = gain/16, errors in register units
per millisecond), behind a velocity-based profile (Profile Acceleration in 214.577 rev/min^2, Profile
Velocity in 0.229 rpm, 0 = unlimited).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

STALL_TORQUE_NM_12V = 1.6
NO_LOAD_SPEED_RADPS_12V = 106.0 * 2 * math.pi / 60
STALL_CURRENT_A_12V = 1.4
STANDBY_CURRENT_A = 0.046
KT_NM_PER_A = STALL_TORQUE_NM_12V / STALL_CURRENT_A_12V
WINDING_OHM = 12.0 / STALL_CURRENT_A_12V
PULSES_PER_REV = 4096
RAD_PER_PULSE = 2 * math.pi / PULSES_PER_REV
RADPS_PER_VEL_LSB = 0.229 * 2 * math.pi / 60
RADPS2_PER_ACC_LSB = 214.577 * 2 * math.pi / 3600.0
PWM_FULL = 885
LOOP_DT_S = 0.001

_ACC_LSB_PER_MS = RADPS2_PER_ACC_LSB / RADPS_PER_VEL_LSB * LOOP_DT_S

MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_PWM = 16


def motor_torque(duty: float, omega_radps: float, voltage_v: float) -> float:
    """Output torque of the geared motor at PWM duty u (-1..1), speed omega and supply voltage."""
    return STALL_TORQUE_NM_12V * (duty * voltage_v / 12.0 - omega_radps / NO_LOAD_SPEED_RADPS_12V)


def motor_current(torque_nm: float) -> float:
    return abs(torque_nm) / KT_NM_PER_A + STANDBY_CURRENT_A


@dataclass
class LoopGains:
    """Register values of the loop gains (the servo's own units)."""

    velocity_p: int = 100
    velocity_i: int = 1920
    position_p: int = 460
    position_i: int = 0
    position_d: int = 0
    feedforward_1st: int = 0
    feedforward_2nd: int = 0


class ServoLoops:
    """Profile generator + velocity PI / position PID -> PWM duty, run every millisecond."""

    def __init__(self) -> None:
        self.vel_integral = 0.0  # velocity LSB * ms
        self.pos_integral = 0.0  # pulse * ms
        self.prev_pos_error = 0.0
        self.traj_vel_lsb = 0.0  # profile output: velocity trajectory (LSB)
        self.traj_pos_pulse: float | None = None  # profile output: position trajectory (pulses)
        self.profile_active = False

    def reset(self, present_pos_pulse: float, present_vel_lsb: float) -> None:
        self.vel_integral = 0.0
        self.pos_integral = 0.0
        self.prev_pos_error = 0.0
        self.traj_vel_lsb = present_vel_lsb
        self.traj_pos_pulse = present_pos_pulse
        self.profile_active = False

    def duty(self, mode: int, gains: LoopGains, goal: float, pos_pulse: float, vel_lsb: float,
             profile_vel: int, profile_acc: int, pwm_limit: int) -> float:
        """One loop step. `goal` is Goal PWM, Goal Velocity or Goal Position in register units."""
        limit = pwm_limit if 0 <= pwm_limit <= PWM_FULL else (0 if pwm_limit < 0 else PWM_FULL)
        if mode == MODE_PWM:
            pwm = max(-limit, min(limit, goal))
            return pwm / PWM_FULL
        if mode == MODE_VELOCITY:
            step = goal - self.traj_vel_lsb
            if profile_acc:
                acc_lsb_per_ms = profile_acc * _ACC_LSB_PER_MS
                if abs(step) > acc_lsb_per_ms:
                    step = math.copysign(acc_lsb_per_ms, step)
                    self.profile_active = True
                else:
                    self.profile_active = False
            else:
                self.profile_active = False
            self.traj_vel_lsb += step
            error = self.traj_vel_lsb - vel_lsb
            kp, ki = gains.velocity_p / 128.0, gains.velocity_i / 65536.0
            pwm = kp * error + ki * (self.vel_integral + error)
            if abs(pwm) < limit or (pwm > 0) != (error > 0):
                self.vel_integral += error  # conditional integration: no wind-up at the PWM limit
            return max(-limit, min(limit, pwm)) / PWM_FULL
        # position modes: trapezoidal profile towards the goal, then PID
        if self.traj_pos_pulse is None:
            self.traj_pos_pulse = pos_pulse
        vmax = profile_vel * RADPS_PER_VEL_LSB / RAD_PER_PULSE * LOOP_DT_S if profile_vel else math.inf  # pulse/ms
        amax = profile_acc * RADPS2_PER_ACC_LSB / RAD_PER_PULSE * LOOP_DT_S * LOOP_DT_S if profile_acc else math.inf
        remaining = goal - self.traj_pos_pulse
        if math.isinf(vmax) and math.isinf(amax):
            self.traj_pos_pulse = float(goal)
            self.traj_vel_lsb = 0.0
            self.profile_active = False
        else:
            v = self.traj_vel_lsb * RADPS_PER_VEL_LSB / RAD_PER_PULSE * LOOP_DT_S  # pulse/ms
            v_stop = math.sqrt(2 * amax * abs(remaining)) if not math.isinf(amax) else math.inf
            v_target = math.copysign(min(vmax, v_stop), remaining) if remaining else 0.0
            dv = v_target - v
            if abs(dv) > amax:
                dv = math.copysign(amax, dv)
            v += dv
            if abs(v) >= abs(remaining) and (v > 0) == (remaining > 0):
                v = remaining
            self.traj_pos_pulse += v
            self.traj_vel_lsb = v / (RADPS_PER_VEL_LSB / RAD_PER_PULSE * LOOP_DT_S)
            self.profile_active = abs(goal - self.traj_pos_pulse) > 0.5
        error = self.traj_pos_pulse - pos_pulse
        kp, ki, kd = gains.position_p / 128.0, gains.position_i / 65536.0, gains.position_d / 16.0
        self.pos_integral += error
        derivative = error - self.prev_pos_error
        self.prev_pos_error = error
        ff = gains.feedforward_1st / 4.0 * self.traj_vel_lsb
        pwm = kp * error + ki * self.pos_integral + kd * derivative + ff
        return max(-limit, min(limit, pwm)) / PWM_FULL


@dataclass
class InertiaLoad:
    """The standalone load on the shaft: reflected rotor inertia plus a wheel, with friction."""

    inertia_kgm2: float = 1.0e-3
    viscous_nms: float = 0.01
    coulomb_nm: float = 0.03

    def torque(self, pos_rad: float, vel_radps: float, t_s: float) -> float:
        """External torque on the shaft (N m), positive in the positive direction."""
        return -self.viscous_nms * vel_radps - self.coulomb_nm * math.tanh(vel_radps / 0.05)
