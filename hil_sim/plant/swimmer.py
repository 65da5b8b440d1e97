"""The planar swimmer (docs/plant_model.md §3): rigid head (x, y, psi) plus the arc tail and caudal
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

import hashlib
import json
import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil_sim.cache import replaced
from hil_sim.jit import slot
from hil_sim.plant import core
from hil_sim.plant.kinematics import Mechanism
from hil_sim.plant.tail import arc, param_values
from hil_sim.xc430 import LOOP_DT_S

_NO_HISTORY = np.zeros((0, 18))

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

    def __init__(self, p: SwimmerParams, table: np.ndarray | None = None):
        """`table`: the grid's rows as made before for the same p (SwimmerTables.cached), or None to make them."""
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
        if table is None:
            rows = np.array([self._row(q) for q in self.grid])
            # q-derivatives of M (6), B (3), I_q (1) by central differences along the grid
            table = np.concatenate([rows, np.gradient(rows[:, :10], Q_STEP, axis=0)], axis=1)
        self.table = table
        self.delta = np.diff(self.table, axis=0)
        self.w_end = 26 + 8 * self.n  # strip rows are table[26:w_end]
        self.te_pos = 24  # TE position at te_pos, te_pos + 1
        self.d0 = self.w_end  # derivatives of M, B, I_q from here

    @classmethod
    def cached(cls, p: SwimmerParams, folder: Path) -> SwimmerTables:
        """The tables for p, their grid rows loaded from `folder` where an earlier process saved them (the same
        bytes; making the 1901 rows takes 0.2 s of every simulator's start), else made and saved there. The file's
        name is a digest of p, of the plant's code and of numpy's version: a change to any is a new file."""
        digest = hashlib.sha256(json.dumps(p.values, sort_keys=True).encode() + np.__version__.encode())
        for source in sorted(Path(__file__).parent.glob("*.py")):
            digest.update(source.read_bytes())
        path = folder / f"swimmer-{digest.hexdigest()[:16]}.npy"
        try:
            table = np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            table = None
        n = len(_strips(p)["ds"])
        grid_len = len(np.arange(-Q_MAX, Q_MAX + Q_STEP / 2, Q_STEP))
        if table is not None and (table.shape != (grid_len, 26 + 8 * n + 10) or table.dtype != np.float64):
            table = None  # not what this code makes (a partial file): make it again
        tables = cls(p, table)
        if table is None:
            try:
                with replaced(path, "wb") as f:
                    np.save(f, tables.table, allow_pickle=False)
            except OSError:
                pass  # a read-only cache: the tables are made each time, as before
        return tables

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

    `advance(n, dt, now)` moves everything by n steps; `bus.physics = plant` makes a ServoBus drive it. Ground
    truth of every step is kept in `history` (see COLUMNS) when `record` is on: all of it, or with `history_s`
    the last history_s seconds only (memory stays flat however long it runs).
    """

    COLUMNS = ("t", "x", "y", "psi", "u", "v", "r", "theta1", "theta2", "omega1", "omega2", "tau1", "tau2",
               "theta_a", "theta_a_dot", "m_wire", "tip_x", "tip_y")

    def __init__(self, servos, mech: Mechanism | None = None, params: SwimmerParams | None = None,
                 battery=None, record: bool = True, tables: SwimmerTables | None = None,
                 history_s: float | None = None):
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
        self.s = core.new_state()  # the whole state, flat, for the compiled step (core.S_* names the slots)
        self.c = self.mech.kernel_constants.copy()  # geometry, then the swimmer's and the drive's figures
        self.c[[core.C_M_TE, core.C_FORM_DRAG, core.C_K_EQ, core.C_C_DAMP]] = (self.m_te, self.form_drag, self.k_eq,
                                                                             self.c_damp)
        self.c[[core.C_J_M, core.C_B_M, core.C_TAU_C, core.C_ETA]] = self.j_m, self.b_m, self.tau_c, self.eta
        self.c[[core.C_Q_MAX, core.C_Q_STEP, core.C_N2, core.C_D0]] = Q_MAX, Q_STEP, 2 * self.tab.n, self.tab.d0
        self._table, self._delta = np.ascontiguousarray(self.tab.table), np.ascontiguousarray(self.tab.delta)
        self._c_rows = np.ascontiguousarray(self.tab.c_rows)
        self.advance_kernel = core.plant_advance  # .py_func: the same steps uncompiled (inner calls compiled)
        arrays = getattr(servos[0], "bus_arrays", None)
        if arrays is None or getattr(servos[1], "bus_arrays", None) is not arrays or arrays[0].shape[0] != 2 \
                or (servos[0].bus_index, servos[1].bus_index) != (0, 1):
            raise ValueError("servos: motor 1 and motor 2 of one two-servo ServoBus, in that order")
        self._inputs, self._loops, self._heat, self._shafts = arrays[:4]  # the compiled steps work on these
        self._history_buffer = np.zeros((64, len(self.COLUMNS)))
        s = self.s
        s[core.S_TH1], s[core.S_TH2] = servos[0].pos_rad, servos[1].pos_rad
        s[core.S_W1], s[core.S_W2] = servos[0].vel_radps, servos[1].vel_radps
        s[core.S_Q] = self.mech.theta_a(s[core.S_TH1], s[core.S_TH2])
        self.record = record
        self.history = array("d")  # ground truth, flat: len(COLUMNS) values per step (no per-step objects)
        self._history_cap = None if history_s is None else max(1, int(history_s / LOOP_DT_S)) * len(self.COLUMNS)
        s[core.S_SERVO_CLOCK] = LOOP_DT_S  # run the loops on the first step
        s[core.S_DUTY1], s[core.S_DUTY2] = servos[0].duty, servos[1].duty
        self.imu = None  # an EmulatedBno055 to feed with the yaw and yaw rate, if any

    # -- state, by name (views of the flat state vector) --------------------------------------------------
    x = slot("s", core.S_X, "head CoM x in the world (m)")
    y = slot("s", core.S_Y, "head CoM y in the world (m)")
    psi = slot("s", core.S_PSI, "heading, CCW from the world x axis (rad)")
    t = slot("s", core.S_T, "plant time (s)")
    q = slot("s", core.S_Q, "tail angle theta_a (rad)")
    qd = slot("s", core.S_QD, "tail angle rate (rad/s)")
    m_wire = slot("s", core.S_M_WIRE, "wire moment on the tail (N m)")

    @property
    def xi(self) -> tuple[float, float, float]:
        """Body velocity (u, v, r) at the head CoM, head frame."""
        s = self.s
        return float(s[core.S_U]), float(s[core.S_V]), float(s[core.S_R])

    @property
    def theta(self) -> list[float]:
        return [float(self.s[core.S_TH1]), float(self.s[core.S_TH2])]

    @property
    def omega(self) -> list[float]:
        return [float(self.s[core.S_W1]), float(self.s[core.S_W2])]

    def set_pose(self, x: float, y: float, psi: float) -> None:
        self.x, self.y, self.psi = x, y, psi

    def pose(self) -> tuple[float, float, float, float, float]:
        """(t, x, y, psi, tail angle theta_a) now: what a live view draws, without copying the history."""
        s = self.s
        return (float(s[core.S_T]), float(s[core.S_X]), float(s[core.S_Y]), float(s[core.S_PSI]),
                float(s[core.S_Q]))

    def advance(self, n: int, dt: float, now: float) -> float:
        """n steps of dt from time `now`: both servos (loops at 1 kHz, heat, overload, watchdog, shutdown), the
        swimmer and the battery; returns the time reached (now + n dt, added up step by step)."""
        if n <= 0:
            return now
        s = self.s
        s0, s1 = self.servos
        history = self._history_rows(n) if self.record else _NO_HISTORY
        battery = self.battery
        left = n
        while left > 0:
            s0.loop_inputs()
            s1.loop_inputs()
            done = self.advance_kernel(left, dt, now, s, self.c, self._table, self._delta, self._c_rows, self._inputs,
                                       self._loops, self._heat, self._shafts, battery.state, battery.settings, history)
            v = s.tolist()
            now = v[core.S_NOW]
            left -= done
            if self.record:
                self.history.frombytes(history[:done].tobytes())
                cap = self._history_cap
                if cap is not None and len(self.history) > 2 * cap:  # trimmed in halves: O(1) a step
                    del self.history[: len(self.history) - cap]
            event = int(v[core.S_EVENT])
            if event & core.EVENT_SERVO1:
                s0.protect(now)
            if event & core.EVENT_SERVO2:
                s1.protect(now)
        if self.imu is not None:
            u, vel, r = v[core.S_U], v[core.S_V], v[core.S_R]
            self.imu.set_truth(v[core.S_PSI], r, (v[core.S_UDOT] - vel * r, v[core.S_VDOT] + u * r))
        return now

    def warm_up(self) -> None:
        """Load (or compile, the first time on a machine) the compiled steps now, not at the first step: a
        real-time run must not stall for it while the firmware talks to the servos."""
        s0, s1 = self.servos
        self.advance_kernel(0, LOOP_DT_S, 0.0, self.s.copy(), self.c, self._table, self._delta, self._c_rows,
                            self._inputs.copy(), self._loops.copy(), self._heat.copy(), self._shafts.copy(),
                            self.battery.state.copy(), self.battery.settings, self._history_buffer)

    def step(self, dt: float, now: float | None = None) -> None:
        """One step of dt (see advance); `now` is the time at its end (default: the plant's own clock)."""
        end = self.t + dt if now is None else now
        self.advance(1, dt, end - dt)

    def _history_rows(self, n: int) -> np.ndarray:
        if self._history_buffer.shape[0] < n:
            self._history_buffer = np.zeros((max(n, 2 * self._history_buffer.shape[0]), len(self.COLUMNS)))
        return self._history_buffer

    def truth(self) -> dict[str, np.ndarray]:
        """The recorded ground truth as columns."""
        # the slice copies in one C call under the GIL: a view of the live array would be exporting its buffer
        # while the simulation thread appends to it (BufferError there, "cannot resize an array...")
        data = np.frombuffer(self.history[:], dtype=float).reshape(-1, len(self.COLUMNS))
        return {name: data[:, k] for k, name in enumerate(self.COLUMNS)}
