"""The elastic tail as a constant-curvature arc, and the paper's still-water Lagrangian for the wire moment
(eq. final) with the motor torques it needs: the motor-selection tool behind `crankfish model torque`.

    T = 1/2 qd^2 [ int m_a(s) |J|^2 ds + sum m_i |J_i|^2 ],  U = 1/2 K_eq q^2,   q = theta_a
    M_wire = I qdd + 1/2 I' qd^2 + K_eq q + C_damp qd + 1/2 rho C_d qd|qd| [ int D |J|^3 ds + A_fin |J(L)|^3 ]

Variants (docs/plant_model.md §3.5): 'paper' uses the added mass rho pi D^2/4 per length (the printed
rho D(s) is dimensionally wrong, erratum 4) and lumps the fin at J(L) as printed; 'paper_literal' keeps rho D;
'extended' adds the fin as strips beyond L with added mass rho pi span^2/4 and its own drag.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from hil_sim.plant.kinematics import Mechanism
from hil_sim.xc430 import NO_LOAD_SPEED_RADPS_12V, STALL_TORQUE_NM_12V

VARIANTS = ("paper", "paper_literal", "extended")


def load_params() -> dict:
    """plant parameters: {group: {name: {value, unit, provenance, doc}}}."""
    return json.loads(resources.files("hil_sim.plant").joinpath("params.json").read_text())


def param_values(group: str) -> dict:
    return {k: v["value"] for k, v in load_params()[group].items()}


def arc(s: np.ndarray, theta_a: float, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tail-local arc: position (X, Y) and its theta_a-derivative J = (JX, JY) at arc lengths s.
    X = (L/q) sin(q s/L), Y = (L/q)(1 - cos(q s/L)); series for |phi| < 1e-4."""
    phi = theta_a * s / length
    small = np.abs(phi) < 1e-4
    safe = np.where(small, 1.0, phi)
    sinc = np.where(small, 1 - phi**2 / 6, np.sin(safe) / safe)
    cosc = np.where(small, phi / 2 - phi**3 / 24, (1 - np.cos(safe)) / safe)
    dx = np.where(small, -phi / 3 + phi**3 / 30, (safe * np.cos(safe) - np.sin(safe)) / safe**2)
    dy = np.where(small, 0.5 - phi**2 / 8, (safe * np.sin(safe) - 1 + np.cos(safe)) / safe**2)
    return s * sinc, s * cosc, s * (s / length) * dx, s * (s / length) * dy


@dataclass
class TailModel:
    """The tail of the paper's dynamic model, with its parameters from params.json."""

    mech: Mechanism = field(default_factory=Mechanism)
    variant: str = "paper"
    n_strips: int = 200

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: {self.variant!r} is not one of {', '.join(VARIANTS)}")
        p = param_values("tail")
        self.rho = param_values("swimmer")["rho_kg_m3"]
        self.length = p["L_m"]
        self.k_eq = p["K_eq_nm_per_rad"]
        self.c_damp = p["C_damp_nms_per_rad"]
        self.c_d = p["C_d"]
        self.a_fin = p["fin_area_m2"]
        n = self.n_strips
        self.ds = self.length / n
        self.s = (np.arange(n) + 0.5) * self.ds
        self.depth = p["D_root_m"] + (p["D_tip_m"] - p["D_root_m"]) * self.s / self.length
        if self.variant == "paper_literal":
            self.added = self.rho * self.depth
        else:
            self.added = self.rho * math.pi * self.depth**2 / 4
        masses = p["section_masses_kg"]
        self.section_s = np.array([(k + 0.5) * self.length / len(masses) for k in range(len(masses))])
        self.section_m = np.array(masses, dtype=float)
        self.spine_mu = p["spine_mass_kg"] / self.length
        self.fin_mass = p["fin_mass_kg"]
        nf = 40
        self.fin_chord = p["fin_chord_m"]
        self.fin_dsig = self.fin_chord / nf
        self.fin_sig = (np.arange(nf) + 0.5) * self.fin_dsig
        self.fin_span = (
            p["fin_span_root_m"] + (p["fin_span_te_m"] - p["fin_span_root_m"]) * self.fin_sig / self.fin_chord
        )

    # -- generalized inertia and drag of the shape coordinate --------------------------------------------
    def _fin_jacobian(self, q: float) -> tuple[np.ndarray, np.ndarray]:
        _, _, jxl, jyl = arc(np.array([self.length]), q, self.length)
        nx, ny = math.sin(q), math.cos(q)  # d(tangent)/dq: the end normal
        return jxl[0] + self.fin_sig * nx, jyl[0] + self.fin_sig * ny

    def inertia(self, q: float) -> float:
        """I(q): the coefficient of 1/2 qd^2 in T."""
        _, _, jx, jy = arc(self.s, q, self.length)
        j2 = jx**2 + jy**2
        total = float(np.sum((self.added + self.spine_mu) * j2) * self.ds)
        _, _, sjx, sjy = arc(self.section_s, q, self.length)
        total += float(np.sum(self.section_m * (sjx**2 + sjy**2)))
        if self.variant == "extended":
            fjx, fjy = self._fin_jacobian(q)
            fin_added = self.rho * math.pi * self.fin_span**2 / 4
            fin_mu = self.fin_mass / self.fin_chord
            total += float(np.sum((fin_added + fin_mu) * (fjx**2 + fjy**2)) * self.fin_dsig)
        else:
            total += self.fin_mass * float(jx[-1] ** 2 + jy[-1] ** 2)
        return total

    def drag_integral(self, q: float) -> float:
        """The bracket of Q_drag: int D |J|^3 ds + A_fin |J(L)|^3 (fin strips instead, 'extended')."""
        _, _, jx, jy = arc(self.s, q, self.length)
        j = np.sqrt(jx**2 + jy**2)
        total = float(np.sum(self.depth * j**3) * self.ds)
        if self.variant == "extended":
            fjx, fjy = self._fin_jacobian(q)
            total += float(np.sum(self.fin_span * np.sqrt(fjx**2 + fjy**2) ** 3) * self.fin_dsig)
        else:
            _, _, jxl, jyl = arc(np.array([self.length]), q, self.length)
            total += self.a_fin * float(np.hypot(jxl[0], jyl[0]) ** 3)
        return total

    def wire_moment(self, q: float, qd: float, qdd: float) -> float:
        """M_wire from eq. (final)."""
        eps = 1e-5
        inertia = self.inertia(q)
        slope = (self.inertia(q + eps) - self.inertia(q - eps)) / (2 * eps)
        drag = 0.5 * self.rho * self.c_d * qd * abs(qd) * self.drag_integral(q)
        return inertia * qdd + 0.5 * slope * qd * qd + self.k_eq * q + self.c_damp * qd + drag


@dataclass
class TorqueEstimate:
    """Motor torques over one tail-beat period."""

    mode: str
    freq_hz: float
    theta2_rad: float
    variant: str
    t_s: np.ndarray
    theta1_rad: np.ndarray
    theta_a_rad: np.ndarray
    m_wire_nm: np.ndarray
    tau1_nm: np.ndarray
    tau2_nm: np.ndarray

    @property
    def peak_tau1_nm(self) -> float:
        return float(np.max(np.abs(self.tau1_nm)))

    @property
    def peak_tau2_nm(self) -> float:
        return float(np.max(np.abs(self.tau2_nm)))

    def envelope_share(self) -> tuple[float, float]:
        """Peak torque over what the XC430's speed-torque line (12 V) gives at each motor's speed."""
        omega1 = 2 * math.pi * self.freq_hz
        omega2 = omega1 if self.mode == "symmetric" else 0.0
        avail1 = STALL_TORQUE_NM_12V * (1 - omega1 / NO_LOAD_SPEED_RADPS_12V)
        avail2 = STALL_TORQUE_NM_12V * (1 - omega2 / NO_LOAD_SPEED_RADPS_12V)
        return self.peak_tau1_nm / avail1, self.peak_tau2_nm / avail2

    def summary(self) -> dict:
        share1, share2 = self.envelope_share()
        return {
            "mode": self.mode,
            "freq_hz": self.freq_hz,
            "theta2_deg": math.degrees(self.theta2_rad),
            "variant": self.variant,
            "peak_tau1_nm": self.peak_tau1_nm,
            "peak_tau2_nm": self.peak_tau2_nm,
            "peak_m_wire_nm": float(np.max(np.abs(self.m_wire_nm))),
            "theta_a_amplitude_rad": float((np.max(self.theta_a_rad) - np.min(self.theta_a_rad)) / 2),
            "envelope_share_motor1": share1,
            "envelope_share_motor2": share2,
            "stall_torque_nm": STALL_TORQUE_NM_12V,
        }


def estimate_torque(
    mode: str,
    freq_hz: float,
    theta2_rad: float = math.pi / 2,
    variant: str = "paper",
    samples: int = 720,
    mech: Mechanism | None = None,
) -> TorqueEstimate:
    """The paper's Fig. 'required motor torque': one period of symmetric (f1) or asymmetric (f2) mode."""
    if mode not in ("symmetric", "asymmetric"):
        raise ValueError(f"mode: {mode!r} is not 'symmetric' or 'asymmetric'")
    if not 0 < freq_hz <= 10:
        raise ValueError(f"freq_hz: {freq_hz} is not in (0, 10]")
    mech = mech or Mechanism(**{k: v for k, v in param_values("mechanism").items()})
    tail = TailModel(mech, variant)
    period = 1.0 / freq_hz
    t = np.arange(samples) * period / samples
    omega = 2 * math.pi * freq_hz
    th1 = omega * t
    th2 = th1 if mode == "symmetric" else np.full_like(t, theta2_rad)
    w2 = omega if mode == "symmetric" else 0.0
    qa = np.empty(samples)
    qd = np.empty(samples)
    g = np.empty((samples, 2))
    for k in range(samples):
        qa[k] = mech.theta_a(th1[k], th2[k])
        g[k] = mech.tail_gradient(th1[k], th2[k])
        qd[k] = g[k, 0] * omega + g[k, 1] * w2
    dt = period / samples
    qdd = (np.roll(qd, -1) - np.roll(qd, 1)) / (2 * dt)  # periodic
    m_wire = np.array([tail.wire_moment(qa[k], qd[k], qdd[k]) for k in range(samples)])
    return TorqueEstimate(
        mode,
        freq_hz,
        theta2_rad if mode == "asymmetric" else 0.0,
        variant,
        t,
        th1,
        qa,
        m_wire,
        m_wire * g[:, 0],
        m_wire * g[:, 1],
    )
