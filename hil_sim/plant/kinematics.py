"""The 2-DoF crank-slider: reel angle theta3(theta1, theta2), rod geometry, reel rate, force transmission.

Frame: wheel 2 at (0, 0), reel at (L2, 0), wheel 1 at (L1 + L2, 0); pins P1 = (Ra cos t1 + L1 + L2,
Ra sin t1), P2 = (Ra cos t2, Ra sin t2); the reel pin P3 lies on the rod P1P2 at radius Rb from the reel.

Paper errata handled here (docs/plant_model.md §2, §7):
1. The printed closed form theta3 = asin(C/R) - atan2(B, A) solves A sin t3 + B cos t3 = +C, which is the
   collinearity condition for P3 = (L2 - Rb cos t3, -Rb sin t3): the pin on the wheel-2 side with theta3 from
   the -x axis (branch 'paper', the default). Branch 'plusx' takes the pin exactly as in eq. (line),
   P3 = (L2 + Rb cos t3, Rb sin t3), and theta3 = asin(-C/R) - atan2(B, A). atan2, not atan(B/A).
2. The printed reel rate has a sign error outside symmetric mode: the rod's normal velocity is linear along
   it, v3n = v2n + (v1n - v2n) s3/s1 (signed abscissas from P2), and theta3_dot = -+ v3n / (Rb cos(t3 - t_rod)).
3. The force transmission reads Ra tau / cos; it is tau / (Ra cos), the pin's normal force, which makes it
   equal to virtual work: tau_i = M_wire d(theta_a)/d(theta_i).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class Mechanism:
    """Geometry of the crank-slider (SI units) and the tail-angle map theta_a = sigma Rb theta3 / d."""

    Ra_m: float = 0.010  # noqa: N815 - the paper's symbols
    Rb_m: float = 0.012  # noqa: N815
    L1_m: float = 0.018  # noqa: N815
    L2_m: float = 0.072  # noqa: N815
    d_m: float = 0.009
    sigma: int = -1
    branch: str = "paper"

    def __post_init__(self) -> None:
        if self.branch not in ("paper", "plusx"):
            raise ValueError(f"branch: {self.branch!r} is not 'paper' or 'plusx'")
        if not self.Ra_m < self.Rb_m:
            raise ValueError("Ra_m: must be below Rb_m for the wheels to turn fully")

    # -- the paper's A, B, C and the closed form ---------------------------------------------------
    def abc(self, t1: float, t2: float) -> tuple[float, float, float]:
        ra, rb, l1, l2 = self.Ra_m, self.Rb_m, self.L1_m, self.L2_m
        a = ra * rb * (math.cos(t1) - math.cos(t2)) + rb * (l1 + l2)
        b = ra * rb * (math.sin(t2) - math.sin(t1))
        c = ra * ra * math.sin(t1 - t2) - ra * (l2 * math.sin(t1) + l1 * math.sin(t2))
        return a, b, c

    def theta3(self, t1: float, t2: float) -> float:
        """Reel angle (rad)."""
        a, b, c = self.abc(t1, t2)
        r = math.hypot(a, b)
        c_eff = c if self.branch == "paper" else -c
        return math.asin(max(-1.0, min(1.0, c_eff / r))) - math.atan2(b, a)

    def pins(self, t1: float, t2: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """P1, P2, P3 in the mechanism frame."""
        ra, rb, l1, l2 = self.Ra_m, self.Rb_m, self.L1_m, self.L2_m
        t3 = self.theta3(t1, t2)
        p1 = (ra * math.cos(t1) + l1 + l2, ra * math.sin(t1))
        p2 = (ra * math.cos(t2), ra * math.sin(t2))
        if self.branch == "paper":
            p3 = (l2 - rb * math.cos(t3), -rb * math.sin(t3))
        else:
            p3 = (l2 + rb * math.cos(t3), rb * math.sin(t3))
        return p1, p2, p3

    def collinearity_residual(self, t1: float, t2: float, t3: float, printed: bool = False) -> float:
        """(P1 - P2) x (P3 - P2) for a given theta3: zero when the three pins are on one line. printed=True
        places the pin as eq. (line) does, (L2 + Rb cos t3, Rb sin t3), whatever the branch."""
        ra, rb, l1, l2 = self.Ra_m, self.Rb_m, self.L1_m, self.L2_m
        p1 = (ra * math.cos(t1) + l1 + l2, ra * math.sin(t1))
        p2 = (ra * math.cos(t2), ra * math.sin(t2))
        if printed or self.branch == "plusx":
            p3 = (l2 + rb * math.cos(t3), rb * math.sin(t3))
        else:
            p3 = (l2 - rb * math.cos(t3), -rb * math.sin(t3))
        return (p1[0] - p2[0]) * (p3[1] - p2[1]) - (p1[1] - p2[1]) * (p3[0] - p2[0])

    # -- rod ---------------------------------------------------------------------------------------
    def rod(self, t1: float, t2: float) -> tuple[float, float, float, float]:
        """(theta_rod, d1, d2, s3/s1): rod angle, distances from the reel pin to pins 1 and 2, and where the
        reel pin sits along P2->P1 (0 at P2, 1 at P1; between the pins when 0 < s3/s1 < 1)."""
        p1, p2, p3 = self.pins(t1, t2)
        ex, ey = p1[0] - p2[0], p1[1] - p2[1]
        s1 = math.hypot(ex, ey)
        ex, ey = ex / s1, ey / s1
        s3 = (p3[0] - p2[0]) * ex + (p3[1] - p2[1]) * ey
        d1 = math.hypot(p3[0] - p1[0], p3[1] - p1[1])
        d2 = math.hypot(p3[0] - p2[0], p3[1] - p2[1])
        return math.atan2(ey, ex), d1, d2, s3 / s1

    # -- rates ---------------------------------------------------------------------------------------
    def jacobian3(self, t1: float, t2: float) -> tuple[float, float]:
        """(d theta3/d theta1, d theta3/d theta2), by implicit differentiation of F = A s3 + B c3 -+ C."""
        ra, rb, l1, l2 = self.Ra_m, self.Rb_m, self.L1_m, self.L2_m
        t3 = self.theta3(t1, t2)
        s3, c3 = math.sin(t3), math.cos(t3)
        a, b, _ = self.abc(t1, t2)
        sign = 1.0 if self.branch == "paper" else -1.0
        # partial derivatives of A, B, C
        a1, a2 = -ra * rb * math.sin(t1), ra * rb * math.sin(t2)
        b1, b2 = -ra * rb * math.cos(t1), ra * rb * math.cos(t2)
        c1 = ra * ra * math.cos(t1 - t2) - ra * l2 * math.cos(t1)
        c2 = -ra * ra * math.cos(t1 - t2) - ra * l1 * math.cos(t2)
        f3 = a * c3 - b * s3
        f1 = a1 * s3 + b1 * c3 - sign * c1
        f2 = a2 * s3 + b2 * c3 - sign * c2
        return -f1 / f3, -f2 / f3

    def reel_rate(self, t1: float, t2: float, w1: float, w2: float) -> float:
        """theta3_dot from the rod's normal velocities (the corrected eq. reel_omega)."""
        t3 = self.theta3(t1, t2)
        t_rod, _, _, frac = self.rod(t1, t2)
        v1n = w1 * self.Ra_m * math.cos(t1 - t_rod)
        v2n = w2 * self.Ra_m * math.cos(t2 - t_rod)
        v3n = v2n + (v1n - v2n) * frac
        if self.branch == "paper":
            # P3 moves along (Rb sin t3, -Rb cos t3) d(t3): normal component -Rb cos(t3 - t_rod)
            return -v3n / (self.Rb_m * math.cos(t3 - t_rod))
        return v3n / (self.Rb_m * math.cos(t3 - t_rod))

    def reel_rate_printed(self, t1: float, t2: float, w1: float, w2: float) -> float:
        """The paper's eq. (reel_omega) as printed: v1n + (v1n - v2n) d1/(d1+d2), over Rb cos(t3 - t_rod)."""
        t3 = self.theta3(t1, t2)
        t_rod, d1, d2, _ = self.rod(t1, t2)
        v1n = w1 * self.Ra_m * math.cos(t1 - t_rod)
        v2n = w2 * self.Ra_m * math.cos(t2 - t_rod)
        return (v1n + (v1n - v2n) * d1 / (d1 + d2)) / (self.Rb_m * math.cos(t3 - t_rod))

    # -- tail angle ------------------------------------------------------------------------------------
    def theta_a(self, t1: float, t2: float) -> float:
        """Tail attack (tip bending) angle theta_a = sigma Rb theta3 / d."""
        return self.sigma * self.Rb_m * self.theta3(t1, t2) / self.d_m

    @cached_property
    def kernel_constants(self) -> np.ndarray:
        """The geometry as the compiled plant takes it (hil_sim.plant.core's C_* slots; the rest zero)."""
        from hil_sim.plant import core

        c = np.zeros(core.CONST_SIZE)
        c[[core.C_RA, core.C_RB, core.C_L1, core.C_L2]] = self.Ra_m, self.Rb_m, self.L1_m, self.L2_m
        c[core.C_SIGN] = 1.0 if self.branch == "paper" else -1.0
        c[core.C_K] = self.sigma * self.Rb_m / self.d_m
        return c

    def tail_angle_and_gradient(self, t1: float, t2: float) -> tuple[float, float, float]:
        """(theta_a, d theta_a/d theta1, d theta_a/d theta2) in one pass: the plant's per-step call (the
        compiled function the plant runs, hil_sim.plant.core.tail_angle_and_gradient)."""
        from hil_sim.plant import core

        q, g1, g2 = core.tail_angle_and_gradient(self.kernel_constants, float(t1), float(t2))
        return float(q), float(g1), float(g2)

    def tail_gradient(self, t1: float, t2: float) -> tuple[float, float]:
        """(d theta_a/d theta1, d theta_a/d theta2): the virtual-work lever of each motor."""
        j1, j2 = self.jacobian3(t1, t2)
        k = self.sigma * self.Rb_m / self.d_m
        return k * j1, k * j2

    def tail_state(self, t1: float, t2: float, w1: float, w2: float) -> tuple[float, float, float, float, float]:
        """(theta_a, G1, G2, theta_a_dot, h): h = w^T H w, the velocity-squared part of theta_a_ddot (a
        directional finite difference of the gradient along the motion)."""
        ta = self.theta_a(t1, t2)
        g1, g2 = self.tail_gradient(t1, t2)
        speed = math.hypot(w1, w2)
        h = 0.0
        if speed > 0.0:
            eps = 1e-6
            e1, e2 = w1 / speed, w2 / speed
            g1p, g2p = self.tail_gradient(t1 + eps * e1, t2 + eps * e2)
            h = speed * speed * ((g1p - g1) * e1 + (g2p - g2) * e2) / eps
        return ta, g1, g2, g1 * w1 + g2 * w2, h

    # -- forces ------------------------------------------------------------------------------------------
    def motor_torques(self, t1: float, t2: float, m_wire_nm: float) -> tuple[float, float]:
        """Motor torques that hold a wire moment M_wire, by virtual work (tau_i = M_wire d theta_a/d theta_i)."""
        g1, g2 = self.tail_gradient(t1, t2)
        return m_wire_nm * g1, m_wire_nm * g2

    def motor_torques_transmission(self, t1: float, t2: float, m_wire_nm: float) -> tuple[float, float]:
        """The same from the paper's force-transmission equations, unit-corrected (tau/(Ra cos), not
        Ra tau/cos) and with signed lever arms: the reel pin's normal force T/cos(t3 - t_rod), T = M_wire/d,
        split between the pins by moments about the reel pin; tau_i = F_i Ra cos(t_i - t_rod)."""
        t3 = self.theta3(t1, t2)
        t_rod, _, _, frac = self.rod(t1, t2)
        tension = m_wire_nm / self.d_m
        # the reel turns by the wire: torque sigma*T*Rb on the reel balances the normal force on its pin
        reel_sign = -1.0 if self.branch == "paper" else 1.0
        f3 = self.sigma * reel_sign * tension / math.cos(t3 - t_rod)
        f1, f2 = f3 * frac, f3 * (1.0 - frac)
        return f1 * self.Ra_m * math.cos(t1 - t_rod), f2 * self.Ra_m * math.cos(t2 - t_rod)


def symmetric(mech: Mechanism, t: float, freq_hz: float) -> tuple[float, float, float, float]:
    """Mode f1: both motors at the same angle and speed, theta = 2 pi f t. (theta1, theta2, w1, w2)."""
    w = 2 * math.pi * freq_hz
    return w * t, w * t, w, w


def asymmetric(mech: Mechanism, t: float, freq_hz: float, theta2_rad: float) -> tuple[float, float, float, float]:
    """Mode f2: motor 1 turns at 2 pi f, motor 2 holds theta2."""
    w = 2 * math.pi * freq_hz
    return w * t, theta2_rad, w, 0.0
