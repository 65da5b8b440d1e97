"""The XC430-T150BB-T's electromechanics and its own control loops: the one model of the servo, compiled, run by
the standalone bus emulator (`bus_advance`, what `crankfish sim bus` serves) and by the plant
(hil_sim.plant.core.plant_advance, the SIL) alike.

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

from hil_sim.battery import B_VOLTAGE_V, battery_step
from hil_sim.jit import njit, slot
from protocol import dynamixel2_spec, units

_MOTOR = dynamixel2_spec()["motor"]
STALL_TORQUE_NM_12V = _MOTOR["stall_torque_nm_12v"]
NO_LOAD_SPEED_RADPS_12V = _MOTOR["no_load_speed_rpm_12v"] * 2 * math.pi / 60
STALL_CURRENT_A_12V = 1.4
STANDBY_CURRENT_A = 0.046
KT_NM_PER_A = STALL_TORQUE_NM_12V / STALL_CURRENT_A_12V
WINDING_OHM = 12.0 / STALL_CURRENT_A_12V
PULSES_PER_REV = units.PULSES_PER_REV
RAD_PER_PULSE = units.register_scale("PRESENT_POSITION")[0]
RADPS_PER_VEL_LSB = units.register_scale("PRESENT_VELOCITY")[0]
RADPS2_PER_ACC_LSB = dynamixel2_spec()["items"]["PROFILE_ACCELERATION"]["scale"] * 2 * math.pi / 3600.0  # rev/min^2
PWM_FULL = dynamixel2_spec()["items"]["PWM_LIMIT"]["max"]  # register value of 100 % duty
LOOP_DT_S = 0.001

_ACC_LSB_PER_MS = RADPS2_PER_ACC_LSB / RADPS_PER_VEL_LSB * LOOP_DT_S

_MODES = {m["name"]: m["value"] for m in dynamixel2_spec()["operating_modes"]}
MODE_VELOCITY = _MODES["VELOCITY"]
MODE_POSITION = _MODES["POSITION"]
MODE_EXTENDED_POSITION = _MODES["EXTENDED_POSITION"]
MODE_PWM = _MODES["PWM"]


BACK_EMF_NMS = STALL_TORQUE_NM_12V / NO_LOAD_SPEED_RADPS_12V  # the speed-torque line's slope (N m s/rad)


@njit
def motor_drive(duty, voltage_v):
    """The speed-independent part of the output torque at PWM duty u (-1..1) and supply voltage."""
    return STALL_TORQUE_NM_12V * voltage_v / 12.0 * duty


@njit
def motor_torque(duty, omega_radps, voltage_v):
    """Output torque of the geared motor at PWM duty u (-1..1), speed omega and supply voltage."""
    return motor_drive(duty, voltage_v) - BACK_EMF_NMS * omega_radps


@njit
def motor_current(torque_nm, torque_on):
    """Supply current of one servo: the winding's share of its output torque plus standby (only standby with
    torque off)."""
    if torque_on:
        return abs(torque_nm) / KT_NM_PER_A + STANDBY_CURRENT_A
    return STANDBY_CURRENT_A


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

    def __init__(self, state: np.ndarray | None = None) -> None:
        self.state = np.zeros(LOOP_STATE_SIZE) if state is None else state  # a row of the bus's array
        self.state[:] = 0.0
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
    current = motor_current(torque_nm, torque_on)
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


@njit
def loop_step(p, ls, pos_rad, vel_radps):
    """One millisecond of a servo's loops on its inputs p (P_*) and loop state ls: PWM duty (0, and the loops
    reset, with torque off)."""
    if p[P_TORQUE_ON] == 0.0:
        loop_reset(ls, pos_rad / RAD_PER_PULSE, vel_radps / RADPS_PER_VEL_LSB)
        return 0.0
    return loop_duty(ls, p[P_MODE], p[P_GOAL], pos_rad / RAD_PER_PULSE, vel_radps / RADPS_PER_VEL_LSB,
                     p[P_PROFILE_VEL], p[P_PROFILE_ACC], p[P_PWM_LIMIT], p[P_VELOCITY_P], p[P_VELOCITY_I],
                     p[P_POSITION_P], p[P_POSITION_I], p[P_POSITION_D], p[P_FEEDFORWARD_1ST])


@njit
def needs_table(p, hs, now, voltage_v):
    """True when the servo must act on its control table (EmulatedServo.protect): the bus watchdog has run out,
    or torque is on with a hardware error the Shutdown mask covers."""
    if p[P_TORQUE_ON] == 0.0:
        return False
    watchdog = p[P_WATCHDOG]
    if 0 < watchdog <= 127 and now - p[P_LAST_COMM_S] > watchdog * 0.020:
        return True
    voltage_dv = voltage_v * 10
    live = 0 if p[P_MIN_VOLTAGE_DV] <= voltage_dv <= p[P_MAX_VOLTAGE_DV] else HW_INPUT_VOLTAGE
    hw_error = int(hs[H_LATCHED]) | int(p[P_FORCED_HW]) | live
    return (hw_error & int(p[P_SHUTDOWN_MASK])) != 0


@njit
def after_step(p, hs, dt, now, torque_nm, voltage_v):
    """The rest of a servo's step once its output torque is known: winding heat and overload, then whether it
    must act on its control table (needs_table)."""
    heat_and_overload(hs, dt, p[P_TORQUE_ON] != 0.0, torque_nm, voltage_v, p[P_FORCED_HW], p[P_TEMPERATURE_LIMIT_C],
                      p[P_OVERLOAD_LIMIT_S])
    return needs_table(p, hs, now, voltage_v)


# a standalone servo's shaft (its state, as a float array) and the load on it (InertiaLoad's figures)
SH_POS, SH_VEL, SH_TORQUE, SH_DUTY = range(4)
SHAFT_STATE_SIZE = 4
LD_INERTIA, LD_VISCOUS, LD_COULOMB = range(3)
LOAD_SIZE = 3


@njit
def bus_advance(n, dt, now, ps, lss, hss, shafts, loads, bs, bp):
    """Up to n steps of dt of servos on their own loads, no plant (the standalone bus): for each servo i its
    loops (every step: dt is the 1 ms loop period), the speed-torque line with its back-EMF taken implicitly
    (as the plant does), its load, heat and overload; then the battery with their currents. Stops after a
    step where a servo must act on its control table; returns (steps done, bit i set for each such servo)."""
    k = ps.shape[0]
    for step in range(n):
        now += dt
        voltage = bs[B_VOLTAGE_V]
        current = 0.0
        event = 0
        for i in range(k):
            p, sh, ld = ps[i], shafts[i], loads[i]
            on = p[P_TORQUE_ON] != 0.0
            duty = loop_step(p, lss[i], sh[SH_POS], sh[SH_VEL])
            w = sh[SH_VEL]
            drive = motor_drive(duty, voltage) if on else 0.0
            damp = BACK_EMF_NMS if on else 0.0
            load = -ld[LD_VISCOUS] * w - ld[LD_COULOMB] * math.tanh(w / 0.05)
            if p[P_STALLED] != 0.0:
                acc = 0.0
                sh[SH_VEL] = 0.0
                torque = drive - damp * w
            else:
                acc = (drive - damp * w + load) / (ld[LD_INERTIA] + dt * damp)
                torque = drive - damp * (w + dt * acc)  # what the servo reports: its back-EMF part included
                sh[SH_VEL] = w + dt * acc
                sh[SH_POS] += dt * sh[SH_VEL]
            sh[SH_TORQUE] = torque
            sh[SH_DUTY] = duty
            if after_step(p, hss[i], dt, now, torque, voltage):
                event |= 1 << i
            current += motor_current(torque, on)
        battery_step(bs, bp, current, dt)
        if event:
            return step + 1, event
    return n, 0


@dataclass
class InertiaLoad:
    """The standalone load on the shaft: reflected rotor inertia plus a wheel, with friction."""

    inertia_kgm2: float = 1.0e-3
    viscous_nms: float = 0.01
    coulomb_nm: float = 0.03

    def torque(self, pos_rad: float, vel_radps: float, t_s: float) -> float:
        """External torque on the shaft (N m), positive in the positive direction."""
        return -self.viscous_nms * vel_radps - self.coulomb_nm * math.tanh(vel_radps / 0.05)
