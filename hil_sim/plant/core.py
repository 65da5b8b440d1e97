"""The swimmer's per-step arithmetic as one compiled kernel (numba), the plant's hot path.

`swimmer_step` is the whole of one semi-implicit Euler step of FishPlant (swimmer.py explains the model):
the tail angle and its gradient from the crank-slider, one interpolated row of the shape tables, strip drag,
Lighthill's trailing-edge flux, the Coriolis/Munk terms, the 2x2 motor system with the tail inertia the
motors feel, and the integration. It works on flat float arrays (state S_*, constants C_*) so that a call
costs about a microsecond. Without numba the same function runs as plain Python: same results, slower;
`swimmer_step.py_func` is that plain version when numba is there (the tests compare the two).
"""

from __future__ import annotations

import math

import numpy as np

from hil_sim import xc430
from hil_sim.battery import B_VOLTAGE_V, battery_step
from hil_sim.jit import COMPILED, njit  # noqa: F401 - COMPILED is for callers
from hil_sim.xc430 import (
    BACK_EMF_NMS,
    LOOP_DT_S,
    SH_DUTY,
    SH_POS,
    SH_TORQUE,
    SH_VEL,
    after_step,
    loop_step,
    motor_current,
    motor_drive,
)

# state vector S: pose, body velocity, motors, wire moment, the last gradient, and per-step outputs
(S_X, S_Y, S_PSI, S_U, S_V, S_R, S_TH1, S_TH2, S_W1, S_W2, S_M_WIRE, S_PG1, S_PG2, S_HAVE_PREV, S_T, S_Q, S_QD,
 S_TAU1, S_TAU2, S_UDOT, S_VDOT, S_TIP_X, S_TIP_Y, S_SERVO_CLOCK, S_DUTY1, S_DUTY2, S_EVENT, S_NOW) = range(28)
STATE_SIZE = 28
# FishPlant.COLUMNS, the ground truth recorded per step, and where each comes from in S
HISTORY_SLOTS = (S_T, S_X, S_Y, S_PSI, S_U, S_V, S_R, S_TH1, S_TH2, S_W1, S_W2, S_TAU1, S_TAU2, S_Q, S_QD, S_M_WIRE,
                 S_TIP_X, S_TIP_Y)
# why a run of steps stopped early: the Python side of a servo has to act on its control table
EVENT_NONE, EVENT_SERVO1, EVENT_SERVO2 = 0, 1, 2
# constants C: mechanism geometry, swimmer and drive figures, table layout
(C_RA, C_RB, C_L1, C_L2, C_SIGN, C_K, C_M_TE, C_FORM_DRAG, C_K_EQ, C_C_DAMP, C_J_M, C_B_M, C_TAU_C, C_ETA,
 C_Q_MAX, C_Q_STEP, C_N2, C_D0) = range(18)
CONST_SIZE = 18


@njit
def tail_angle_and_gradient(c, t1, t2):
    """(theta_a, d theta_a/d theta1, d theta_a/d theta2) of the crank-slider (kinematics.py derives it; its
    Mechanism.tail_angle_and_gradient calls this)."""
    ra, rb, l1, l2, sign = c[C_RA], c[C_RB], c[C_L1], c[C_L2], c[C_SIGN]
    s1, c1, s2, c2 = math.sin(t1), math.cos(t1), math.sin(t2), math.cos(t2)
    s12, c12 = math.sin(t1 - t2), math.cos(t1 - t2)
    rarb = ra * rb
    a = rarb * (c1 - c2) + rb * (l1 + l2)
    b = rarb * (s2 - s1)
    cc = ra * ra * s12 - ra * (l2 * s1 + l1 * s2)
    ratio = sign * cc / math.hypot(a, b)
    t3 = math.asin(1.0 if ratio > 1.0 else -1.0 if ratio < -1.0 else ratio) - math.atan2(b, a)
    s3, c3 = math.sin(t3), math.cos(t3)
    f3 = a * c3 - b * s3
    f1 = -rarb * s1 * s3 - rarb * c1 * c3 - sign * (ra * ra * c12 - ra * l2 * c1)
    f2 = rarb * s2 * s3 + rarb * c2 * c3 - sign * (-ra * ra * c12 - ra * l1 * c2)
    k = c[C_K]
    return k * t3, -k * f1 / f3, -k * f2 / f3


@njit
def swimmer_step(s, c, table, delta, c_rows, dt, voltage, duty1, duty2, on1, on2, stalled1, stalled2):
    """Advance state s by dt with the servos' PWM duties held; writes the new state and outputs into s."""
    th1, th2, w1, w2 = s[S_TH1], s[S_TH2], s[S_W1], s[S_W2]
    q, g1, g2 = tail_angle_and_gradient(c, th1, th2)
    qd = g1 * w1 + g2 * w2
    # h = w^T H w: the change of the gradient along the last step's motion
    h = ((g1 - s[S_PG1]) * w1 + (g2 - s[S_PG2]) * w2) / dt if s[S_HAVE_PREV] != 0.0 else 0.0
    s[S_PG1], s[S_PG2], s[S_HAVE_PREV] = g1, g2, 1.0
    # one row of the shape tables, interpolated linearly in q
    f = (q + c[C_Q_MAX]) / c[C_Q_STEP]
    k = int(f)
    n_grid = table.shape[0]
    if k < 0:
        k, f = 0, 0.0
    elif k >= n_grid - 1:
        k, f = n_grid - 2, float(n_grid - 1)
    frac = f - k
    row = table[k]
    drow = delta[k]
    mxx = row[0] + frac * drow[0]
    myy = row[1] + frac * drow[1]
    # row[2] is M_zz: only M^-1 (below) enters the step
    mxy = row[3] + frac * drow[3]
    mxz = row[4] + frac * drow[4]
    myz = row[5] + frac * drow[5]
    bx = row[6] + frac * drow[6]
    by = row[7] + frac * drow[7]
    bz = row[8] + frac * drow[8]
    iq = row[9] + frac * drow[9]
    ixx = row[10] + frac * drow[10]
    iyy = row[11] + frac * drow[11]
    izz = row[12] + frac * drow[12]
    ixy = row[13] + frac * drow[13]
    ixz = row[14] + frac * drow[14]
    iyz = row[15] + frac * drow[15]
    an0 = row[16] + frac * drow[16]
    an1 = row[17] + frac * drow[17]
    an2 = row[18] + frac * drow[18]
    an3 = row[19] + frac * drow[19]
    at0 = row[20] + frac * drow[20]
    at1 = row[21] + frac * drow[21]
    at2 = row[22] + frac * drow[22]
    at3 = row[23] + frac * drow[23]
    te_x = row[24] + frac * drow[24]
    te_y = row[25] + frac * drow[25]
    d0 = int(c[C_D0])
    dxx = row[d0] + frac * drow[d0]
    dyy = row[d0 + 1] + frac * drow[d0 + 1]
    dzz = row[d0 + 2] + frac * drow[d0 + 2]
    dxy = row[d0 + 3] + frac * drow[d0 + 3]
    dxz = row[d0 + 4] + frac * drow[d0 + 4]
    dyz = row[d0 + 5] + frac * drow[d0 + 5]
    dbx = row[d0 + 6] + frac * drow[d0 + 6]
    dby = row[d0 + 7] + frac * drow[d0 + 7]
    dbz = row[d0 + 8] + frac * drow[d0 + 8]
    diq = row[d0 + 9] + frac * drow[d0 + 9]
    u, v, r = s[S_U], s[S_V], s[S_R]
    # resistive drag on every strip (normal and tangential), as generalized forces on (u, v, r, q)
    gx = gy = gz = gq = 0.0
    for i in range(int(c[C_N2])):
        o = 26 + 4 * i
        r0 = row[o] + frac * drow[o]
        r1 = row[o + 1] + frac * drow[o + 1]
        r2 = row[o + 2] + frac * drow[o + 2]
        r3 = row[o + 3] + frac * drow[o + 3]
        speed = r0 * u + r1 * v + r2 * r + r3 * qd
        force = c_rows[i] * abs(speed) * speed
        gx += r0 * force
        gy += r1 * force
        gz += r2 * force
        gq += r3 * force
    # Lighthill's trailing-edge momentum flux
    m_te = c[C_M_TE]
    w_te = an0 * u + an1 * v + an2 * r + an3 * qd
    u_f = at0 * u + at1 * v + at2 * r + at3 * qd
    kn = -m_te * w_te * u_f
    kt = 0.5 * m_te * w_te * w_te
    gx += kn * an0 + kt * at0 - c[C_FORM_DRAG] * abs(u) * u
    gy += kn * an1 + kt * at1
    gz += kn * an2 + kt * at2
    gq += kn * an3 + kt * at3
    # momentum, Coriolis/Munk terms, and the rest of the wire moment
    px = mxx * u + mxy * v + mxz * r + bx * qd
    py = mxy * u + myy * v + myz * r + by * qd
    dmx = dxx * u + dxy * v + dxz * r
    dmy = dxy * u + dyy * v + dyz * r
    dmz = dxz * u + dyz * v + dzz * r
    rx = gx + r * py - (dmx + dbx * qd) * qd - bx * h
    ry = gy - r * px - (dmy + dby * qd) * qd - by * h
    rz = gz - (u * py - v * px) - (dmz + dbz * qd) * qd - bz * h
    r_q = 0.5 * diq * qd * qd - 0.5 * (u * dmx + v * dmy + r * dmz) + c[C_K_EQ] * q + c[C_C_DAMP] * qd - gq
    # servos: PWM duty -> torque on the speed-torque line (xc430's; its back-EMF part implicit)
    damp1 = BACK_EMF_NMS if on1 else 0.0
    damp2 = BACK_EMF_NMS if on2 else 0.0
    tau1 = motor_drive(duty1, voltage) - BACK_EMF_NMS * w1 if on1 else 0.0
    tau2 = motor_drive(duty2, voltage) - BACK_EMF_NMS * w2 if on2 else 0.0
    tau_c, b_m, eta = c[C_TAU_C], c[C_B_M], c[C_ETA]
    fric1 = -tau_c * math.tanh(w1 / 0.05) - b_m * w1
    fric2 = -tau_c * math.tanh(w2 / 0.05) - b_m * w2
    m_wire = s[S_M_WIRE]
    f1 = 1.0 / eta if g1 * m_wire * w1 > 0 else eta
    f2 = 1.0 / eta if g2 * m_wire * w2 > 0 else eta
    # eliminate xi_dot = M^-1 (R - B q_ddot): the tail inertia the motors feel is I_q - B^T M^-1 B
    mbx = ixx * bx + ixy * by + ixz * bz
    mby = ixy * bx + iyy * by + iyz * bz
    mbz = ixz * bx + iyz * by + izz * bz
    mrx = ixx * rx + ixy * ry + ixz * rz
    mry = ixy * rx + iyy * ry + iyz * rz
    mrz = ixz * rx + iyz * ry + izz * rz
    c_eff = iq - (bx * mbx + by * mby + bz * mbz)
    load = bx * mrx + by * mry + bz * mrz + iq * h + r_q
    j_m = c[C_J_M]
    a11 = j_m + dt * damp1 + f1 * g1 * c_eff * g1
    a12 = f1 * g1 * c_eff * g2
    a21 = f2 * g2 * c_eff * g1
    a22 = j_m + dt * damp2 + f2 * g2 * c_eff * g2
    rhs1 = tau1 + fric1 - f1 * g1 * load
    rhs2 = tau2 + fric2 - f2 * g2 * load
    if stalled1:
        a11, a12, rhs1 = 1.0, 0.0, 0.0
    if stalled2:
        a21, a22, rhs2 = 0.0, 1.0, 0.0
    det = a11 * a22 - a12 * a21
    acc1 = (rhs1 * a22 - a12 * rhs2) / det
    acc2 = (a11 * rhs2 - a21 * rhs1) / det
    qdd_g = g1 * acc1 + g2 * acc2  # q_ddot - h
    udot, vdot, rdot = mrx - mbx * qdd_g, mry - mby * qdd_g, mrz - mbz * qdd_g
    s[S_M_WIRE] = bx * udot + by * vdot + bz * rdot + iq * (qdd_g + h) + r_q
    # integrate (semi-implicit Euler)
    u += dt * udot
    v += dt * vdot
    r += dt * rdot
    s[S_U], s[S_V], s[S_R] = u, v, r
    o1 = 0.0 if stalled1 else w1 + dt * acc1
    o2 = 0.0 if stalled2 else w2 + dt * acc2
    s[S_W1], s[S_W2] = o1, o2
    s[S_TH1], s[S_TH2] = th1 + dt * o1, th2 + dt * o2
    psi = s[S_PSI]
    cp, sp = math.cos(psi), math.sin(psi)
    x = s[S_X] + dt * (u * cp - v * sp)
    y = s[S_Y] + dt * (u * sp + v * cp)
    s[S_X], s[S_Y] = x, y
    s[S_PSI] = psi + dt * r
    s[S_T] += dt
    s[S_Q], s[S_QD] = q, qd
    s[S_TAU1] = tau1 - damp1 * dt * acc1  # the torque the servo reports (its implicit back-EMF part included)
    s[S_TAU2] = tau2 - damp2 * dt * acc2
    s[S_UDOT], s[S_VDOT] = udot, vdot
    s[S_TIP_X] = x + cp * te_x - sp * te_y  # the fin's trailing edge in the world (heading before the step)
    s[S_TIP_Y] = y + sp * te_x + cp * te_y


@njit
def _shafts_out(s, shafts):
    """The motors' state into the servos' own shaft rows (what their control tables report)."""
    shafts[0, SH_POS], shafts[0, SH_VEL], shafts[0, SH_TORQUE] = s[S_TH1], s[S_W1], s[S_TAU1]
    shafts[1, SH_POS], shafts[1, SH_VEL], shafts[1, SH_TORQUE] = s[S_TH2], s[S_W2], s[S_TAU2]
    shafts[0, SH_DUTY], shafts[1, SH_DUTY] = s[S_DUTY1], s[S_DUTY2]


@njit
def plant_advance(n, dt, now, s, c, table, delta, c_rows, ps, ls, hs, shafts, bs, bp, history):
    """Up to n steps of the plant with both servos (rows 0 and 1 of the bus's arrays: inputs, loops, heat,
    shafts) and the battery (what ServoBus.advance does per loop
    period, FishPlant.step for the swimmer, xc430's heat and overload). Stops after a
    step where a servo must act on its control table (s[S_EVENT] says which); returns the steps done and
    writes one row of ground truth per step into history (if it has rows)."""
    record = history.shape[0] >= n
    s[S_EVENT] = EVENT_NONE
    p1, p2, ls1, ls2, hs1, hs2 = ps[0], ps[1], ls[0], ls[1], hs[0], hs[1]
    for k in range(n):
        now += dt
        # the servos' loops see the shafts as they are, and run at 1 kHz whatever dt is
        s[S_SERVO_CLOCK] += dt
        if s[S_SERVO_CLOCK] >= LOOP_DT_S - 1e-12:
            s[S_SERVO_CLOCK] -= LOOP_DT_S
            s[S_DUTY1] = loop_step(p1, ls1, s[S_TH1], s[S_W1])
            s[S_DUTY2] = loop_step(p2, ls2, s[S_TH2], s[S_W2])
        on1, on2 = p1[xc430.P_TORQUE_ON] != 0.0, p2[xc430.P_TORQUE_ON] != 0.0
        swimmer_step(s, c, table, delta, c_rows, dt, bs[B_VOLTAGE_V], s[S_DUTY1], s[S_DUTY2], on1, on2,
                     p1[xc430.P_STALLED] != 0.0, p2[xc430.P_STALLED] != 0.0)
        voltage = bs[B_VOLTAGE_V]
        event = EVENT_NONE
        if after_step(p1, hs1, dt, now, s[S_TAU1], voltage):
            event = EVENT_SERVO1
        if after_step(p2, hs2, dt, now, s[S_TAU2], voltage):
            event |= EVENT_SERVO2
        # the battery after the servos, as the standalone bus does: their currents of this step
        battery_step(bs, bp, motor_current(s[S_TAU1], on1) + motor_current(s[S_TAU2], on2), dt)
        if record:
            for j in range(len(HISTORY_SLOTS)):
                history[k, j] = s[HISTORY_SLOTS[j]]
        if event != EVENT_NONE:
            s[S_EVENT] = event
            s[S_NOW] = now
            _shafts_out(s, shafts)
            return k + 1
    s[S_NOW] = now
    _shafts_out(s, shafts)
    return n


def new_state() -> np.ndarray:
    return np.zeros(STATE_SIZE)
