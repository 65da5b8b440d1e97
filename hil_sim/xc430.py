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

import numpy as np

from hil_sim.jit import njit, slot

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


# the loops' state, a float array (compiled code works on it): integrals, last error, profile outputs
L_VEL_INTEGRAL, L_POS_INTEGRAL, L_PREV_POS_ERROR, L_TRAJ_VEL, L_TRAJ_POS, L_PROFILE_ACTIVE = range(6)
LOOP_STATE_SIZE = 6  # L_TRAJ_POS is NaN until the position profile starts from the present position


@njit
def loop_reset(ls, present_pos_pulse, present_vel_lsb):
    ls[L_VEL_INTEGRAL] = 0.0
    ls[L_POS_INTEGRAL] = 0.0
    ls[L_PREV_POS_ERROR] = 0.0
    ls[L_TRAJ_VEL] = present_vel_lsb
    ls[L_TRAJ_POS] = present_pos_pulse
    ls[L_PROFILE_ACTIVE] = 0.0


@njit
def loop_duty(ls, mode, goal, pos_pulse, vel_lsb, profile_vel, profile_acc, pwm_limit, velocity_p, velocity_i,
              position_p, position_i, position_d, feedforward_1st):
    """One 1 ms step of the loops on state ls: PWM duty in [-1, 1]. `goal` is Goal PWM, Goal Velocity or Goal
    Position in register units (pulses for the position modes), gains are register values."""
    limit = pwm_limit if 0 <= pwm_limit <= PWM_FULL else (0.0 if pwm_limit < 0 else float(PWM_FULL))
    if mode == MODE_PWM:
        pwm = max(-limit, min(limit, goal))
        return pwm / PWM_FULL
    if mode == MODE_VELOCITY:
        step = goal - ls[L_TRAJ_VEL]
        if profile_acc:
            acc_lsb_per_ms = profile_acc * _ACC_LSB_PER_MS
            if abs(step) > acc_lsb_per_ms:
                step = math.copysign(acc_lsb_per_ms, step)
                ls[L_PROFILE_ACTIVE] = 1.0
            else:
                ls[L_PROFILE_ACTIVE] = 0.0
        else:
            ls[L_PROFILE_ACTIVE] = 0.0
        ls[L_TRAJ_VEL] += step
        error = ls[L_TRAJ_VEL] - vel_lsb
        kp, ki = velocity_p / 128.0, velocity_i / 65536.0
        pwm = kp * error + ki * (ls[L_VEL_INTEGRAL] + error)
        if abs(pwm) < limit or (pwm > 0) != (error > 0):
            ls[L_VEL_INTEGRAL] += error  # conditional integration: no wind-up at the PWM limit
        return max(-limit, min(limit, pwm)) / PWM_FULL
    # position modes: trapezoidal profile towards the goal, then PID
    if math.isnan(ls[L_TRAJ_POS]):
        ls[L_TRAJ_POS] = pos_pulse
    vmax = profile_vel * RADPS_PER_VEL_LSB / RAD_PER_PULSE * LOOP_DT_S if profile_vel else math.inf  # pulse/ms
    amax = profile_acc * RADPS2_PER_ACC_LSB / RAD_PER_PULSE * LOOP_DT_S * LOOP_DT_S if profile_acc else math.inf
    remaining = goal - ls[L_TRAJ_POS]
    if math.isinf(vmax) and math.isinf(amax):
        ls[L_TRAJ_POS] = goal
        ls[L_TRAJ_VEL] = 0.0
        ls[L_PROFILE_ACTIVE] = 0.0
    else:
        v = ls[L_TRAJ_VEL] * RADPS_PER_VEL_LSB / RAD_PER_PULSE * LOOP_DT_S  # pulse/ms
        v_stop = math.sqrt(2 * amax * abs(remaining)) if not math.isinf(amax) else math.inf
        v_target = math.copysign(min(vmax, v_stop), remaining) if remaining else 0.0
        dv = v_target - v
        if abs(dv) > amax:
            dv = math.copysign(amax, dv)
        v += dv
        if abs(v) >= abs(remaining) and (v > 0) == (remaining > 0):
            v = remaining
        ls[L_TRAJ_POS] += v
        ls[L_TRAJ_VEL] = v / (RADPS_PER_VEL_LSB / RAD_PER_PULSE * LOOP_DT_S)
        ls[L_PROFILE_ACTIVE] = 1.0 if abs(goal - ls[L_TRAJ_POS]) > 0.5 else 0.0
    error = ls[L_TRAJ_POS] - pos_pulse
    kp, ki, kd = position_p / 128.0, position_i / 65536.0, position_d / 16.0
    ls[L_POS_INTEGRAL] += error
    derivative = error - ls[L_PREV_POS_ERROR]
    ls[L_PREV_POS_ERROR] = error
    ff = feedforward_1st / 4.0 * ls[L_TRAJ_VEL]
    pwm = kp * error + ki * ls[L_POS_INTEGRAL] + kd * derivative + ff
    return max(-limit, min(limit, pwm)) / PWM_FULL


class ServoLoops:
    """Profile generator + velocity PI / position PID -> PWM duty, run every millisecond (loop_duty on a
    state array; the attributes below read and write that array)."""

    def __init__(self) -> None:
        self.state = np.zeros(LOOP_STATE_SIZE)
        self.state[L_TRAJ_POS] = math.nan

    vel_integral = slot("state", L_VEL_INTEGRAL, "velocity LSB * ms")
    pos_integral = slot("state", L_POS_INTEGRAL, "pulse * ms")
    prev_pos_error = slot("state", L_PREV_POS_ERROR)
    traj_vel_lsb = slot("state", L_TRAJ_VEL, "profile output: velocity trajectory (LSB)")
    profile_active = slot("state", L_PROFILE_ACTIVE, "the profile is still moving the trajectory", bool)

    @property
    def traj_pos_pulse(self) -> float | None:
        """Profile output: position trajectory (pulses), None before a position profile has run."""
        value = float(self.state[L_TRAJ_POS])
        return None if math.isnan(value) else value

    def reset(self, present_pos_pulse: float, present_vel_lsb: float) -> None:
        loop_reset(self.state, float(present_pos_pulse), float(present_vel_lsb))

    def duty(self, mode: int, gains: LoopGains, goal: float, pos_pulse: float, vel_lsb: float,
             profile_vel: int, profile_acc: int, pwm_limit: int) -> float:
        """One loop step. `goal` is Goal PWM, Goal Velocity or Goal Position in register units."""
        return loop_duty(self.state, float(mode), float(goal), float(pos_pulse), float(vel_lsb), float(profile_vel),
                         float(profile_acc), float(pwm_limit), float(gains.velocity_p), float(gains.velocity_i),
                         float(gains.position_p), float(gains.position_i), float(gains.position_d),
                         float(gains.feedforward_1st))


# hardware error bits the electromechanics set (Hardware Error Status, address 70)
HW_INPUT_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_OVERLOAD = 0x20
# the winding's thermal model: resistance to ambient (K/W), time constant (s), ambient (deg C)
THERMAL_R_K_PER_W, THERMAL_TAU_S, AMBIENT_C = 4.0, 120.0, 30.0
# a servo's heat and overload state, a float array: latched hardware errors, winding temperature, overload time
H_LATCHED, H_TEMPERATURE_C, H_OVERLOAD_S = range(3)
HEAT_STATE_SIZE = 3


# what the compiled plant needs of a servo for a run of steps (EmulatedServo.loop_inputs fills it)
(P_TORQUE_ON, P_MODE, P_GOAL, P_PROFILE_VEL, P_PROFILE_ACC, P_PWM_LIMIT, P_VELOCITY_P, P_VELOCITY_I, P_POSITION_P,
 P_POSITION_I, P_POSITION_D, P_FEEDFORWARD_1ST, P_STALLED, P_FORCED_HW, P_TEMPERATURE_LIMIT_C, P_OVERLOAD_LIMIT_S,
 P_WATCHDOG, P_LAST_COMM_S, P_SHUTDOWN_MASK, P_MIN_VOLTAGE_DV, P_MAX_VOLTAGE_DV) = range(21)
SERVO_INPUT_SIZE = 21


@njit
def heat_and_overload(hs, dt, torque_on, torque_nm, voltage_v, forced_hw, temperature_limit_c, overload_limit_s):
    """One step of winding heat and overload timing; latches forced errors, overheating and overload."""
    latched = int(hs[H_LATCHED]) | (int(forced_hw) & ~HW_INPUT_VOLTAGE)  # a hardware error stays until reboot
    current = abs(torque_nm) / KT_NM_PER_A + STANDBY_CURRENT_A if torque_on else STANDBY_CURRENT_A
    heat = current * current * WINDING_OHM
    temperature = hs[H_TEMPERATURE_C]
    temperature += (AMBIENT_C + heat * THERMAL_R_K_PER_W - temperature) * dt / THERMAL_TAU_S
    hs[H_TEMPERATURE_C] = temperature
    if temperature > temperature_limit_c:
        latched |= HW_OVERHEATING
    if torque_on and abs(torque_nm) >= 0.9 * STALL_TORQUE_NM_12V * voltage_v / 12.0:
        hs[H_OVERLOAD_S] += dt
        if hs[H_OVERLOAD_S] >= overload_limit_s:
            latched |= HW_OVERLOAD
    else:
        hs[H_OVERLOAD_S] = 0.0
    hs[H_LATCHED] = latched


@dataclass
class InertiaLoad:
    """The standalone load on the shaft: reflected rotor inertia plus a wheel, with friction."""

    inertia_kgm2: float = 1.0e-3
    viscous_nms: float = 0.01
    coulomb_nm: float = 0.03

    def torque(self, pos_rad: float, vel_radps: float, t_s: float) -> float:
        """External torque on the shaft (N m), positive in the positive direction."""
        return -self.viscous_nms * vel_radps - self.coulomb_nm * math.tanh(vel_radps / 0.05)
