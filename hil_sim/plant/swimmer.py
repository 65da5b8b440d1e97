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
from dataclasses import dataclass, field

import numpy as np

from hil_sim.plant.kinematics import Mechanism
from hil_sim.plant.tail import arc, param_values
from hil_sim.xc430 import NO_LOAD_SPEED_RADPS_12V, STALL_TORQUE_NM_12V

Q_MAX = 1.9
Q_STEP = 0.002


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
        self.w_end = 24 + 8 * self.n  # strip rows are table[24:w_end]
        self.te_pos = self.w_end  # TE position at te_pos, te_pos + 1
        self.d0 = self.w_end + 2  # derivatives of M, B, I_q from here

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
        #         strip rows (2n x 4) | TE position (2); the q-derivatives of the first 10 follow at the end
        return np.concatenate([
            [m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2]], b, [iq],
            [minv[0, 0], minv[1, 1], minv[2, 2], minv[0, 1], minv[0, 2], minv[1, 2]],
            a_te, b_te,
            np.concatenate([wn, wt]).ravel(),
            [te[0], te[1]],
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
        self.p = params or SwimmerParams()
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
        self.history: list[tuple] = []
        self.q = self.mech.theta_a(*self.theta)
        self.qd = 0.0

    def set_pose(self, x: float, y: float, psi: float) -> None:
        self.x, self.y, self.psi = x, y, psi

    def step(self, dt: float, now: float | None = None) -> None:
        tab, mech = self.tab, self.mech
        th1, th2 = self.theta
        w1, w2 = self.omega
        q, g1, g2, qd, h = mech.tail_state(th1, th2, w1, w2)
        row = tab.lookup(q)
        xi = self.xi
        u, v, r = xi
        m = _sym(row, 0)
        b = row[6:9]
        iq = row[9]
        minv = _sym(row, 10)
        d0 = tab.d0
        dm = _sym(row, d0)
        db = row[d0 + 6 : d0 + 9]
        diq = row[d0 + 9]
        qv = np.array((u, v, r, qd))
        w_rows = row[24 : tab.w_end].reshape(self.n2, 4)
        speeds = w_rows @ qv
        gen = w_rows.T @ (tab.c_rows * np.abs(speeds) * speeds)
        a_te, b_te = row[16:20], row[20:24]
        w_te = float(a_te @ qv)
        u_f = float(b_te @ qv)
        gen += (-self.m_te * w_te * u_f) * a_te + (0.5 * self.m_te * w_te * w_te) * b_te
        gen[0] -= self.form_drag * abs(u) * u
        pi = m @ xi + b * qd
        r_xi = gen[:3] - np.array((-r * pi[1], r * pi[0], u * pi[1] - v * pi[0])) - (dm @ xi + db * qd) * qd
        r_q = 0.5 * diq * qd * qd - 0.5 * float(xi @ dm @ xi) + self.k_eq * q + self.c_damp * qd - gen[3]
        # servos: their loops give a PWM duty; the motor line gives the torque (back-EMF part implicit)
        voltage = self.battery.voltage_v
        tau_exp, damp, fric, stalled = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [False, False]
        for i, servo in enumerate(self.servos):
            servo.vel_radps = self.omega[i]
            servo.pos_rad = self.theta[i]
            duty = servo.controller_duty()
            servo.duty = duty
            if servo.torque_on:
                damp[i] = STALL_TORQUE_NM_12V / NO_LOAD_SPEED_RADPS_12V
                tau_exp[i] = STALL_TORQUE_NM_12V * duty * voltage / 12.0 - damp[i] * self.omega[i]
            wi = self.omega[i]
            fric[i] = -self.tau_c * math.tanh(wi / 0.05) - self.b_m * wi
            stalled[i] = servo.stall_fault
        g = (g1, g2)
        f = [1.0 / self.eta if g[i] * self.m_wire * self.omega[i] > 0 else self.eta for i in range(2)]
        minv_b = minv @ b
        minv_r = minv @ (r_xi - b * h)
        c_eff = iq - float(b @ minv_b)
        bmr = float(b @ minv_r)
        a11 = self.j_m + dt * damp[0] + f[0] * g1 * c_eff * g1
        a12 = f[0] * g1 * c_eff * g2
        a21 = f[1] * g2 * c_eff * g1
        a22 = self.j_m + dt * damp[1] + f[1] * g2 * c_eff * g2
        rhs1 = tau_exp[0] + fric[0] - f[0] * g1 * (bmr + iq * h + r_q)
        rhs2 = tau_exp[1] + fric[1] - f[1] * g2 * (bmr + iq * h + r_q)
        if stalled[0]:
            a11, a12, rhs1 = 1.0, 0.0, 0.0
        if stalled[1]:
            a21, a22, rhs2 = 0.0, 1.0, 0.0
        det = a11 * a22 - a12 * a21
        acc1 = (rhs1 * a22 - a12 * rhs2) / det
        acc2 = (a11 * rhs2 - a21 * rhs1) / det
        qdd = g1 * acc1 + g2 * acc2 + h
        xi_dot = minv_r - minv_b * (qdd - h)
        self.m_wire = float(b @ xi_dot) + iq * qdd + r_q
        # integrate (semi-implicit Euler)
        self.xi = xi + dt * xi_dot
        u, v, r = self.xi
        self.omega = [w1 + dt * acc1, w2 + dt * acc2]
        if stalled[0]:
            self.omega[0] = 0.0
        if stalled[1]:
            self.omega[1] = 0.0
        self.theta = [th1 + dt * self.omega[0], th2 + dt * self.omega[1]]
        c, s = math.cos(self.psi), math.sin(self.psi)
        self.x += dt * (u * c - v * s)
        self.y += dt * (u * s + v * c)
        self.psi += dt * r
        self.t += dt
        now = self.t if now is None else now
        for i, servo in enumerate(self.servos):
            servo.pos_rad = self.theta[i]
            servo.vel_radps = self.omega[i]
            servo.torque_nm = tau_exp[i] - damp[i] * dt * (acc1, acc2)[i]
            servo.after_step(dt, now)
        self.q, self.qd = q, qd
        if self.record:
            te_x, te_y = row[tab.te_pos], row[tab.te_pos + 1]
            self.history.append((self.t, self.x, self.y, self.psi, u, v, r, self.theta[0], self.theta[1],
                                 self.omega[0], self.omega[1], self.servos[0].torque_nm, self.servos[1].torque_nm,
                                 q, qd, self.m_wire, self.x + c * te_x - s * te_y, self.y + s * te_x + c * te_y))

    def truth(self) -> dict[str, np.ndarray]:
        """The recorded ground truth as columns."""
        data = np.array(self.history) if self.history else np.zeros((0, len(self.COLUMNS)))
        return {name: data[:, k] for k, name in enumerate(self.COLUMNS)}
