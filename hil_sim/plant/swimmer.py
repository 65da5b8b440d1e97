"""The planar swimmer (reference/plant_model.md §3): rigid head (x, y, psi) plus the arc tail and caudal
fin, Lighthill's large-amplitude reactive force at the trailing edge, resistive strip drag, head form drag,
added mass; the two servos coupled both ways through the mechanism Jacobian.

State: body velocity xi = (u, v, r) at the head CoM in the head frame, pose (x, y, psi) in the world, the
motor angles and rates. The tail angle q = theta_a(theta1, theta2) is not a state of its own.

Per step (semi-implicit Euler) one linear system in (xi_dot, theta_ddot), solved by eliminating xi_dot:

    M xi_dot + B q_ddot = R_xi,                 q_ddot = G . theta_ddot + h
    J_m theta_ddot_i = tau_i + tau_fric_i - f_i G_i M_wire,   M_wire = B^T xi_dot + I_q q_ddot + R_q

with f_i = 1/eta when motor i drives the tail and eta when it is driven back, and the servo torque
tau = tau_stall (u V/12 - omega/omega_nl) whose back-EMF part is taken implicitly.

Speed: every shape-dependent quantity (M, B, I_q, their q-derivatives, M^-1, and the rows that turn
(u, v, r, q_dot) into each strip's normal and tangential speed) is tabulated on a q grid at start-up; a step
interpolates one row of that table and does a few small matrix products.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np

from hil_sim.plant.kinematics import Mechanism
from hil_sim.plant.tail import arc, param_values
from hil_sim.xc430 import LOOP_DT_S, NO_LOAD_SPEED_RADPS_12V, STALL_TORQUE_NM_12V

Q_MAX = 1.9
Q_STEP = 0.002
_BACK_EMF = STALL_TORQUE_NM_12V / NO_LOAD_SPEED_RADPS_12V


@dataclass
class SwimmerParams:
    """All numbers of the swimmer; defaults from hil_sim/plant/params.json."""

    values: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        merged = {}
        for group in ("tail", "swimmer", "drive"):
            merged.update(param_values(group))
        merged.update(self.values)
        self.values = merged

    def __getitem__(self, key: str):
        return self.values[key]


def _strips(p: SwimmerParams) -> dict:
    """Strip definitions: kind, coordinate, ds, body mass/length, added mass/length, drag depth, perimeter, Cdn."""
    rho = p["rho_kg_m3"]
    out = {k: [] for k in ("kind", "coord", "ds", "mu", "madd", "depth", "perim", "cdn")}

    def add(kind, coord, ds, mu, madd, depth, perim, cdn):
        for key, value in zip(out, (kind, coord, ds, mu, madd, depth, perim, cdn), strict=True):
            out[key].append(value)

    xb, xn = p["x_base_m"], p["x_nose_m"]
    nh = int(p["strips_head"])
    dx = (xn - xb) / nh
    hmax, wmax = p["head_depth_m"], p["head_width_m"]
    for k in range(nh):
        x = xb + (k + 0.5) * dx
        shape = math.sqrt(max(0.0, 1 - (x / (0.5 * (xn - xb) + 0.01)) ** 2))
        depth = max(hmax * shape, p["D_root_m"] if x < 0 else 0.02)
        width = max(wmax * shape, 0.02)
        add("head", x, dx, 0.0, p["beta_head"] * rho * math.pi * depth**2 / 4, depth,
            math.pi * (depth + width) / 2, p["Cdn_head"])
    nt = int(p["strips_tail"])
    length = p["L_m"]
    ds = length / nt
    masses = p["section_masses_kg"]
    for k in range(nt):
        s = (k + 0.5) * ds
        section = min(int(s / (length / len(masses))), len(masses) - 1)
        mu = masses[section] / (length / len(masses)) + p["spine_mass_kg"] / length
        depth = p["D_root_m"] + (p["D_tip_m"] - p["D_root_m"]) * s / length
        add("tail", s, ds, mu, p["beta_tail"] * rho * math.pi * depth**2 / 4, depth, math.pi * depth, p["Cdn_tail"])
    nf = int(p["strips_fin"])
    chord = p["fin_chord_m"]
    dsig = chord / nf
    for k in range(nf):
        sig = (k + 0.5) * dsig
        span = p["fin_span_root_m"] + (p["fin_span_te_m"] - p["fin_span_root_m"]) * sig / chord
        add("fin", sig, dsig, p["fin_mass_kg"] / chord, p["beta_fin"] * rho * math.pi * span**2 / 4, span, 2 * span,
            p["Cdn_fin"])
    return {k: np.array(v) if k != "kind" else v for k, v in out.items()}


class SwimmerTables:
    """Shape-dependent quantities on a q grid, interpolated linearly at run time."""

    def __init__(self, p: SwimmerParams):
        self.p = p
        st = _strips(p)
        self.n = len(st["ds"])
        kinds = st["kind"]
        self.head = np.array([k == "head" for k in kinds])
        self.tail = np.array([k == "tail" for k in kinds])
        self.fin = np.array([k == "fin" for k in kinds])
        self.strips = st
        rho = p["rho_kg_m3"]
        # drag coefficients per row: normal rows then tangential rows (forces = c |w| w)
        self.c_rows = np.concatenate([-0.5 * rho * st["cdn"] * st["depth"] * st["ds"],
                                      -0.5 * rho * p["C_f"] * st["perim"] * st["ds"]])
        self.grid = np.arange(-Q_MAX, Q_MAX + Q_STEP / 2, Q_STEP)
        rows = [self._row(q) for q in self.grid]
        table = np.array(rows)
        # q-derivatives of M (6), B (3), I_q (1) by central differences along the grid
        inertial = table[:, :10]
        deriv = np.gradient(inertial, Q_STEP, axis=0)
        self.table = np.concatenate([table, deriv], axis=1)
        self.delta = np.diff(self.table, axis=0)
        self.w_end = 26 + 8 * self.n  # strip rows are table[26:w_end]
        self.te_pos = 24  # TE position at te_pos, te_pos + 1
        self.d0 = self.w_end  # derivatives of M, B, I_q from here

    def geometry(self, q: float) -> dict:
        """Head-frame strip positions, normals, tangents and J = dr/dq; the trailing edge too."""
        p = self.p
        st = self.strips
        n = self.n
        x = np.zeros(n)
        y = np.zeros(n)
        nx = np.zeros(n)
        ny = np.ones(n)
        tx = -np.ones(n)
        ty = np.zeros(n)
        jx = np.zeros(n)
        jy = np.zeros(n)
        x[self.head] = st["coord"][self.head]
        length, xb = p["L_m"], p["x_base_m"]
        s = st["coord"][self.tail]
        ax, ay, ajx, ajy = arc(s, q, length)
        phi = q * s / length
        x[self.tail], y[self.tail] = xb - ax, ay
        jx[self.tail], jy[self.tail] = -ajx, ajy
        tx[self.tail], ty[self.tail] = -np.cos(phi), np.sin(phi)
        nx[self.tail], ny[self.tail] = np.sin(phi), np.cos(phi)
        ex, ey, ejx, ejy = arc(np.array([length]), q, length)
        end = (xb - ex[0], ey[0])
        jend = (-ejx[0], ejy[0])
        t_end = (-math.cos(q), math.sin(q))
        n_end = (math.sin(q), math.cos(q))
        sig = st["coord"][self.fin]
        x[self.fin] = end[0] + sig * t_end[0]
        y[self.fin] = end[1] + sig * t_end[1]
        jx[self.fin] = jend[0] + sig * n_end[0]  # d(tangent)/dq = normal
        jy[self.fin] = jend[1] + sig * n_end[1]
        tx[self.fin], ty[self.fin] = t_end
        nx[self.fin], ny[self.fin] = n_end
        c = p["fin_chord_m"]
        te = (end[0] + c * t_end[0], end[1] + c * t_end[1])
        jte = (jend[0] + c * n_end[0], jend[1] + c * n_end[1])
        return {"x": x, "y": y, "nx": nx, "ny": ny, "tx": tx, "ty": ty, "jx": jx, "jy": jy,
                "te": te, "jte": jte, "t_end": t_end, "n_end": n_end}

    def _row(self, q: float) -> np.ndarray:
        p = self.p
        st = self.strips
        g = self.geometry(q)
        x, y, nx, ny, tx, ty, jx, jy = (g[k] for k in ("x", "y", "nx", "ny", "tx", "ty", "jx", "jy"))
        ds, mu, madd = st["ds"], st["mu"], st["madd"]
        # K_i = ds (mu I + m n n^T); G_i = [[1, 0, -y], [0, 1, x]]
        kxx = ds * (mu + madd * nx * nx)
        kyy = ds * (mu + madd * ny * ny)
        kxy = ds * madd * nx * ny
        mh = p["head_mass_kg"]
        m = np.zeros((3, 3))
        m[0, 0] = mh * (1 + p["k_axial"]) + kxx.sum()
        m[1, 1] = mh + kyy.sum()
        m[0, 1] = m[1, 0] = kxy.sum()
        m[0, 2] = m[2, 0] = (-y * kxx + x * kxy).sum()
        m[1, 2] = m[2, 1] = (-y * kxy + x * kyy).sum()
        m[2, 2] = p["head_yaw_inertia_kgm2"] + (y * y * kxx - 2 * x * y * kxy + x * x * kyy).sum()
        kjx = kxx * jx + kxy * jy
        kjy = kxy * jx + kyy * jy
        b = np.array([kjx.sum(), kjy.sum(), (-y * kjx + x * kjy).sum()])
        iq = (ds * (mu * (jx * jx + jy * jy) + madd * (jx * nx + jy * ny) ** 2)).sum()
        minv = np.linalg.inv(m)
        # rows: (normal speed, tangential speed) of each strip as a function of (u, v, r, q_dot)
        wn = np.stack([nx, ny, -y * nx + x * ny, jx * nx + jy * ny], axis=1)
        wt = np.stack([tx, ty, -y * tx + x * ty, jx * tx + jy * ty], axis=1)
        te, jte = g["te"], g["jte"]
        tf = (-g["t_end"][0], -g["t_end"][1])  # forward tangent at the trailing edge
        ne = g["n_end"]
        a_te = [ne[0], ne[1], -te[1] * ne[0] + te[0] * ne[1], jte[0] * ne[0] + jte[1] * ne[1]]
        b_te = [tf[0], tf[1], -te[1] * tf[0] + te[0] * tf[1], jte[0] * tf[0] + jte[1] * tf[1]]
        # layout: M (6 packed) | B (3) | I_q | M^-1 (6 packed) | TE normal row (4) | TE tangent row (4) |
        #         TE position (2) | strip rows (2n x 4); the q-derivatives of the first 10 follow at the end
        return np.concatenate([
            [m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2]], b, [iq],
            [minv[0, 0], minv[1, 1], minv[2, 2], minv[0, 1], minv[0, 2], minv[1, 2]],
            a_te, b_te,
            [te[0], te[1]],
            np.concatenate([wn, wt]).ravel(),
        ])

    def lookup(self, q: float) -> np.ndarray:
        f = (q + Q_MAX) / Q_STEP
        k = int(f)
        if k < 0:
            k, f = 0, 0.0
        elif k >= len(self.grid) - 1:
            k, f = len(self.grid) - 2, float(len(self.grid) - 1)
        return self.table[k] + (f - k) * self.delta[k]


def _sym(a: np.ndarray, o: int) -> np.ndarray:
    """3x3 symmetric matrix from 6 packed entries (xx, yy, zz, xy, xz, yz) at offset o."""
    return np.array([[a[o], a[o + 3], a[o + 4]], [a[o + 3], a[o + 1], a[o + 5]], [a[o + 4], a[o + 5], a[o + 2]]])


class FishPlant:
    """The swimmer with its two servos (EmulatedServo objects: their loops, control tables and faults).

    `step(dt, now)` moves everything by dt; `bus.physics = plant.step` makes a ServoBus drive it. Ground
    truth of every step is kept in `history` (see COLUMNS) when `record` is on.
    """

    COLUMNS = ("t", "x", "y", "psi", "u", "v", "r", "theta1", "theta2", "omega1", "omega2", "tau1", "tau2",
               "theta_a", "theta_a_dot", "m_wire", "tip_x", "tip_y")

    def __init__(self, servos, mech: Mechanism | None = None, params: SwimmerParams | None = None,
                 battery=None, record: bool = True, tables: SwimmerTables | None = None):
        if len(servos) != 2:
            raise ValueError("servos: the fish has exactly two (motor 1, motor 2)")
        self.servos = servos
        self.mech = mech or Mechanism(**param_values("mechanism"))
        if params is not None and tables is not None and tables.p is not params:
            raise ValueError("params: give the parameters or tables built from them, not both")
        self.p = params or (tables.p if tables is not None else SwimmerParams())
        self.tab = tables or SwimmerTables(self.p)
        self.battery = battery if battery is not None else servos[0].battery
        p = self.p
        rho = p["rho_kg_m3"]
        self.m_te = p["beta_fin"] * rho * math.pi * p["fin_span_te_m"] ** 2 / 4 * p["TE_gain"]
        self.form_drag = 0.5 * rho * p["C_Dx"] * math.pi / 4 * p["head_width_m"] * p["head_depth_m"]
        self.k_eq, self.c_damp = p["K_eq_nm_per_rad"], p["C_damp_nms_per_rad"]
        self.j_m, self.b_m, self.tau_c = p["motor_inertia_kgm2"], p["motor_viscous_nms"], p["motor_coulomb_nm"]
        self.eta = p["efficiency"]
        self.n2 = 2 * self.tab.n
        self.x = self.y = self.psi = 0.0
        self.xi = np.zeros(3)
        self.theta = [servos[0].pos_rad, servos[1].pos_rad]
        self.omega = [servos[0].vel_radps, servos[1].vel_radps]
        self.m_wire = 0.0
        self.t = 0.0
        self.record = record
        self.history = array("d")  # ground truth, flat: len(COLUMNS) values per step (no per-step objects)
        self.q = self.mech.theta_a(*self.theta)
        self.qd = 0.0
        self._prev_gradient = (0.0, 0.0)
        self._have_prev = False
        self._servo_clock = LOOP_DT_S  # run the loops on the first step
        self.imu = None  # a Bno055 to feed with the yaw and yaw rate, if any

    def set_pose(self, x: float, y: float, psi: float) -> None:
        self.x, self.y, self.psi = x, y, psi

    def step(self, dt: float, now: float | None = None) -> None:
        tab, mech = self.tab, self.mech
        th1, th2 = self.theta
        w1, w2 = self.omega
        q, g1, g2 = mech.tail_angle_and_gradient(th1, th2)
        qd = g1 * w1 + g2 * w2
        # h = w^T H w: the change of the gradient along the last step's motion
        pg1, pg2 = self._prev_gradient
        h = ((g1 - pg1) * w1 + (g2 - pg2) * w2) / dt if self._have_prev else 0.0
        self._prev_gradient = (g1, g2)
        self._have_prev = True
        row = tab.lookup(q)
        (mxx, myy, mzz, mxy, mxz, myz, bx, by, bz, iq, ixx, iyy, izz, ixy, ixz, iyz,
         an0, an1, an2, an3, at0, at1, at2, at3, te_x, te_y) = row[:26].tolist()
        d0 = tab.d0
        dxx, dyy, dzz, dxy, dxz, dyz, dbx, dby, dbz, diq = row[d0 : d0 + 10].tolist()
        u, v, r = self.xi
        # resistive drag on every strip (normal and tangential), as generalized forces on (u, v, r, q)
        w_rows = row[26 : tab.w_end].reshape(self.n2, 4)
        speeds = w_rows @ np.array((u, v, r, qd))
        gx, gy, gz, gq = (w_rows.T @ (tab.c_rows * np.abs(speeds) * speeds)).tolist()
        # Lighthill's trailing-edge momentum flux
        w_te = an0 * u + an1 * v + an2 * r + an3 * qd
        u_f = at0 * u + at1 * v + at2 * r + at3 * qd
        kn = -self.m_te * w_te * u_f
        kt = 0.5 * self.m_te * w_te * w_te
        gx += kn * an0 + kt * at0 - self.form_drag * abs(u) * u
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
        r_q = 0.5 * diq * qd * qd - 0.5 * (u * dmx + v * dmy + r * dmz) + self.k_eq * q + self.c_damp * qd - gq
        # servos: their loops give a PWM duty; the motor line gives the torque (back-EMF part implicit)
        voltage = self.battery.voltage_v
        s0, s1 = self.servos
        s0.vel_radps, s0.pos_rad, s1.vel_radps, s1.pos_rad = w1, th1, w2, th2
        self._servo_clock += dt
        if self._servo_clock >= LOOP_DT_S - 1e-12:  # the servos' own loops run at 1 kHz whatever dt is
            self._servo_clock -= LOOP_DT_S
            s0.duty = s0.controller_duty()
            s1.duty = s1.controller_duty()
        duty1, duty2 = s0.duty, s1.duty
        k_v = STALL_TORQUE_NM_12V * voltage / 12.0
        damp1 = _BACK_EMF if s0.torque_on else 0.0
        damp2 = _BACK_EMF if s1.torque_on else 0.0
        tau1 = k_v * duty1 - _BACK_EMF * w1 if damp1 else 0.0
        tau2 = k_v * duty2 - _BACK_EMF * w2 if damp2 else 0.0
        tau_c, b_m = self.tau_c, self.b_m
        fric1 = -tau_c * math.tanh(w1 / 0.05) - b_m * w1
        fric2 = -tau_c * math.tanh(w2 / 0.05) - b_m * w2
        stalled1, stalled2 = s0.stall_fault, s1.stall_fault
        f1 = 1.0 / self.eta if g1 * self.m_wire * w1 > 0 else self.eta
        f2 = 1.0 / self.eta if g2 * self.m_wire * w2 > 0 else self.eta
        # eliminate xi_dot = M^-1 (R - B q_ddot): the tail inertia the motors feel is I_q - B^T M^-1 B
        mbx = ixx * bx + ixy * by + ixz * bz
        mby = ixy * bx + iyy * by + iyz * bz
        mbz = ixz * bx + iyz * by + izz * bz
        mrx = ixx * rx + ixy * ry + ixz * rz
        mry = ixy * rx + iyy * ry + iyz * rz
        mrz = ixz * rx + iyz * ry + izz * rz
        c_eff = iq - (bx * mbx + by * mby + bz * mbz)
        load = bx * mrx + by * mry + bz * mrz + iq * h + r_q
        a11 = self.j_m + dt * damp1 + f1 * g1 * c_eff * g1
        a12 = f1 * g1 * c_eff * g2
        a21 = f2 * g2 * c_eff * g1
        a22 = self.j_m + dt * damp2 + f2 * g2 * c_eff * g2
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
        self.m_wire = bx * udot + by * vdot + bz * rdot + iq * (qdd_g + h) + r_q
        # integrate (semi-implicit Euler)
        u += dt * udot
        v += dt * vdot
        r += dt * rdot
        self.xi = (u, v, r)
        o1 = 0.0 if stalled1 else w1 + dt * acc1
        o2 = 0.0 if stalled2 else w2 + dt * acc2
        self.omega = [o1, o2]
        self.theta = [th1 + dt * o1, th2 + dt * o2]
        c, s = math.cos(self.psi), math.sin(self.psi)
        self.x += dt * (u * c - v * s)
        self.y += dt * (u * s + v * c)
        self.psi += dt * r
        self.t += dt
        now = self.t if now is None else now
        s0.pos_rad, s0.vel_radps, s0.torque_nm = self.theta[0], o1, tau1 - damp1 * dt * acc1
        s1.pos_rad, s1.vel_radps, s1.torque_nm = self.theta[1], o2, tau2 - damp2 * dt * acc2
        s0.after_step(dt, now)
        s1.after_step(dt, now)
        self.q, self.qd = q, qd
        if self.imu is not None:
            self.imu.set_truth(self.psi, r, (udot - v * r, vdot + u * r))
        if self.record:
            self.history.extend((self.t, self.x, self.y, self.psi, u, v, r, self.theta[0], self.theta[1], o1, o2,
                                 s0.torque_nm, s1.torque_nm, q, qd, self.m_wire,
                                 self.x + c * te_x - s * te_y, self.y + s * te_x + c * te_y))

    def truth(self) -> dict[str, np.ndarray]:
        """The recorded ground truth as columns."""
        data = np.frombuffer(self.history, dtype=float).reshape(-1, len(self.COLUMNS)).copy()
        return {name: data[:, k] for k, name in enumerate(self.COLUMNS)}
