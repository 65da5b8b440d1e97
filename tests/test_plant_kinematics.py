"""Crank-slider kinematics and the paper's tail model, against numeric solves and finite differences; the
paper's errata are checked to be errata."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from hil_sim.plant.kinematics import Mechanism
from hil_sim.plant.tail import TailModel, arc, estimate_torque

MECH = Mechanism()
RNG = random.Random(42)
GRID = [(a, b) for a in np.linspace(-math.pi, math.pi, 13) for b in np.linspace(-math.pi, math.pi, 13)]
RANDOM = [(RNG.uniform(-math.pi, math.pi), RNG.uniform(-math.pi, math.pi)) for _ in range(100)]
POINTS = GRID + RANDOM


def numeric_theta3(mech: Mechanism, t1: float, t2: float, near: float) -> float:
    """Scan the collinearity residual for sign changes and bisect; the root nearest the closed form."""
    f = lambda t3: mech.collinearity_residual(t1, t2, t3)  # noqa: E731
    xs = np.linspace(-math.pi, math.pi, 721)
    roots = []
    for a, b in zip(xs[:-1], xs[1:], strict=True):
        fa, fb = f(a), f(b)
        if fa == 0:
            roots.append(a)
        elif fa * fb < 0:
            for _ in range(80):
                m = 0.5 * (a + b)
                if f(a) * f(m) <= 0:
                    b = m
                else:
                    a = m
            roots.append(0.5 * (a + b))
    return min(roots, key=lambda r: abs(math.remainder(r - near, 2 * math.pi)))


@pytest.mark.parametrize("branch", ["paper", "plusx"])
def test_closed_form_matches_a_numeric_solve(branch):
    mech = Mechanism(branch=branch)
    for t1, t2 in POINTS:
        t3 = mech.theta3(t1, t2)
        assert abs(mech.collinearity_residual(t1, t2, t3)) < 1e-15
        root = numeric_theta3(mech, t1, t2, t3)
        assert abs(math.remainder(root - t3, 2 * math.pi)) < 1e-9


def test_erratum_1_printed_form_needs_theta3_plus_pi():
    worst_printed = max(abs(MECH.collinearity_residual(a, b, MECH.theta3(a, b), printed=True)) for a, b in POINTS)
    worst_fixed = max(
        abs(MECH.collinearity_residual(a, b, MECH.theta3(a, b) + math.pi, printed=True)) for a, b in POINTS
    )
    assert worst_printed > 1e-3  # the printed closed form does not satisfy the printed eq. (line)
    assert worst_fixed < 1e-15  # theta3 + pi does


def test_symmetric_mode_is_a_scotch_yoke():
    for t in np.linspace(0, 2 * math.pi, 50):
        # theta3 = -asin(Ra/Rb sin theta) on the 'paper' branch (+asin on 'plusx')
        assert MECH.theta3(t, t) == pytest.approx(-math.asin(MECH.Ra_m / MECH.Rb_m * math.sin(t)), abs=1e-12)
        assert Mechanism(branch="plusx").theta3(t, t) == pytest.approx(-MECH.theta3(t, t), abs=1e-12)
    amplitude = max(abs(MECH.theta_a(t, t)) for t in np.linspace(0, 2 * math.pi, 2000))
    assert amplitude == pytest.approx(MECH.Rb_m * math.asin(10 / 12) / MECH.d_m, rel=1e-4)  # 1.313 rad


def test_branches_differ_in_asymmetric_mode():
    assert MECH.theta3(0.5, -math.pi / 2) == pytest.approx(0.084, abs=5e-4)
    assert Mechanism(branch="plusx").theta3(0.5, -math.pi / 2) == pytest.approx(0.213, abs=5e-4)


@pytest.mark.parametrize("branch", ["paper", "plusx"])
def test_jacobian_and_corrected_reel_rate_against_finite_differences(branch):
    mech = Mechanism(branch=branch)
    eps = 1e-6
    for t1, t2 in POINTS:
        fd1 = (mech.theta3(t1 + eps, t2) - mech.theta3(t1 - eps, t2)) / (2 * eps)
        fd2 = (mech.theta3(t1, t2 + eps) - mech.theta3(t1, t2 - eps)) / (2 * eps)
        j1, j2 = mech.jacobian3(t1, t2)
        assert (j1, j2) == pytest.approx((fd1, fd2), abs=1e-7)
        w1, w2 = RNG.uniform(-6, 6), RNG.uniform(-6, 6)
        assert mech.reel_rate(t1, t2, w1, w2) == pytest.approx(fd1 * w1 + fd2 * w2, abs=1e-6)


def test_erratum_2_printed_reel_rate_is_wrong_outside_symmetric_mode():
    errors = [abs(MECH.reel_rate_printed(t1, t2, 1.0, 0.0) - MECH.jacobian3(t1, t2)[0]) for t1, t2 in POINTS]
    assert max(errors) > 0.5
    # ... and right in symmetric mode (up to the branch's sign convention)
    for t in np.linspace(0, 2 * math.pi, 40):
        assert abs(MECH.reel_rate_printed(t, t, 2.0, 2.0)) == pytest.approx(
            abs(MECH.reel_rate(t, t, 2.0, 2.0)), abs=1e-9
        )


def test_erratum_3_transmission_equals_virtual_work():
    for t1, t2 in POINTS:
        m_wire = RNG.uniform(-1, 1)
        vw = MECH.motor_torques(t1, t2, m_wire)
        tr = MECH.motor_torques_transmission(t1, t2, m_wire)
        assert tr == pytest.approx(vw, abs=1e-12)
        # power balance: tau . w = M_wire theta_a_dot
        w1, w2 = RNG.uniform(-6, 6), RNG.uniform(-6, 6)
        g1, g2 = MECH.tail_gradient(t1, t2)
        assert vw[0] * w1 + vw[1] * w2 == pytest.approx(m_wire * (g1 * w1 + g2 * w2), abs=1e-12)


def test_tail_state_second_derivative_term():
    t1, t2, w1, w2 = 0.7, -0.4, 6.0, 0.0
    _, _, _, qd, h = MECH.tail_state(t1, t2, w1, w2)
    dt = 1e-5
    qd_next = MECH.tail_state(t1 + w1 * dt, t2 + w2 * dt, w1, w2)[3]
    assert h == pytest.approx((qd_next - qd) / dt, rel=1e-3)


def test_tail_arc_jacobian_and_small_angle_series():
    tail = TailModel()
    s = tail.s
    for q in (-1.2, -0.3, 1e-6, 0.0, 0.4, 1.3):
        x0, y0, jx, jy = arc(s, q, tail.length)
        eps = 1e-6
        xp, yp, _, _ = arc(s, q + eps, tail.length)
        xm, ym, _, _ = arc(s, q - eps, tail.length)
        assert np.allclose(jx, (xp - xm) / (2 * eps), atol=1e-7) and np.allclose(jy, (yp - ym) / (2 * eps), atol=1e-7)
        assert np.allclose(np.hypot(np.diff(x0), np.diff(y0)), tail.ds, rtol=1e-6)  # inextensible


def test_torque_estimate_figures_and_variants():
    """The paper's model at 1 Hz (its Fig. 'required motor torque'). The paper says 1.6 N m is twice the
    estimate (~0.8 N m); the printed model with geometry consistent with a 0.25 m tail amplitude gives less
    (docs/plant_model.md §5, §7.5): these are the independent prototype's numbers, to 5 %, for its
    geometry (the Mechanism defaults: L1 18 mm, L2 72 mm, d 9 mm)."""
    expected = {"paper": (0.32, 0.17), "paper_literal": (0.25, 0.14), "extended": (0.54, 0.31)}
    for variant, (t1, t2) in expected.items():
        est = estimate_torque("symmetric", 1.0, variant=variant, mech=MECH)
        assert est.peak_tau1_nm == pytest.approx(t1, rel=0.05)
        assert est.peak_tau2_nm == pytest.approx(t2, rel=0.05)
    for theta2 in (math.pi / 2, -math.pi / 2):
        est = estimate_torque("asymmetric", 1.0, theta2, mech=MECH)
        assert 0.22 < est.peak_tau1_nm < 0.33 and est.peak_tau2_nm < 0.02  # motor 2 holds, carries almost nothing
    share1, _ = estimate_torque("symmetric", 1.0, mech=MECH).envelope_share()
    assert share1 == pytest.approx(0.317 / (1.6 * (1 - 60 / 106)), rel=0.02)


def test_static_wire_moment_is_the_spine_spring():
    tail = TailModel()
    for q in (-1.0, 0.3, 1.2):
        assert tail.wire_moment(q, 0.0, 0.0) == pytest.approx(0.248 * q)


def test_model_torque_cli_writes_json_and_plot(tmp_path):
    from host_sdk.cli import main

    out, png = tmp_path / "t.json", tmp_path / "t.png"
    assert (
        main(
            [
                "model",
                "torque",
                "--mode",
                "asymmetric",
                "--freq-hz",
                "1",
                "--theta2-deg",
                "-90",
                "--json",
                str(out),
                "--plot",
                str(png),
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["mode"] == "asymmetric" and data["theta2_deg"] == pytest.approx(-90)
    from hil_sim.plant.tail import param_values

    model = estimate_torque("asymmetric", 1.0, -math.pi / 2, mech=Mechanism(**param_values("mechanism")))
    assert data["peak_tau1_nm"] == pytest.approx(model.peak_tau1_nm, rel=1e-6) and png.stat().st_size > 10_000
    assert 0.1 < data["peak_tau1_nm"] < 1.6  # within what an XC430 gives
    assert main(["model", "torque", "--mode", "symmetric", "--freq-hz", "0"]) == 2


@pytest.mark.parametrize("branch", ["paper", "plusx"])
def test_one_pass_tail_state_equals_the_separate_functions(branch):
    mech = Mechanism(branch=branch)
    for t1, t2 in POINTS:
        q, g1, g2 = mech.tail_angle_and_gradient(t1, t2)
        assert q == pytest.approx(mech.theta_a(t1, t2), abs=1e-12)
        assert (g1, g2) == pytest.approx(mech.tail_gradient(t1, t2), abs=1e-9)
