"""The planar swimmer: open loop against the paper (docs/design.md §4 tolerances), physical limits, two-way
coupling with the servos, convergence in the time step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_sim.bno055 import EmulatedBno055
from hil_sim.params import SimParams
from hil_sim.plant import calibrate, metrics
from hil_sim.plant.swimmer import SwimmerParams, SwimmerTables, _sym


@pytest.fixture(scope="module")
def comparison():
    return calibrate.paper_comparison()


@pytest.mark.parametrize("index", range(10))
def test_open_loop_figures_match_the_paper(comparison, index):
    figures, _, _ = comparison
    f = figures[index]
    assert abs(f.diff) <= f.tolerance, f"{f.name}: paper {f.paper}, plant {f.plant:.3f} ({100 * f.diff:+.1f} %)"


def test_turning_direction_and_motor2_load(comparison):
    _, sym, turn = comparison
    assert turn["turn_direction"] < 0  # theta2 = -90 deg turns clockwise (sigma = -1: theta2 > 0 turns CCW)
    assert turn["peak_load_nm_motor2"] < 0.05  # motor 2 holds its angle and carries almost nothing
    assert abs(sym["straight_drift_dps"]) < 2.0  # straight swimming is nearly straight
    assert sym["distance_11s_m"] == pytest.approx(3.75, rel=0.15)  # "3.75 m in 11 s"


def test_head_yaw_inertia_is_dominated_by_added_mass():
    """With the parameters before the fit (params.json keeps them as "before") the model gives the reference
    prototype's 0.080 kg m^2; with the fitted ones the head's own inertia stays a small part of it."""
    from hil_sim.plant.tail import load_params

    before = {k: v["before"]["value"] for group in load_params().values() if isinstance(group, dict)
              for k, v in group.items() if isinstance(v, dict) and "before" in v}
    swimmer_before = {k: v for k, v in before.items() if k in SwimmerParams().values}
    m = _sym(SwimmerTables(SwimmerParams(swimmer_before)).lookup(0.0), 0)
    assert m[2, 2] == pytest.approx(0.08, rel=0.15)  # reference prototype: 0.080 kg m^2
    params = SwimmerParams()
    m = _sym(SwimmerTables(params).lookup(0.0), 0)
    assert m[2, 2] > 10 * params.values["head_yaw_inertia_kgm2"]


def test_zero_input_stays_at_rest():
    plant, bus = calibrate.make_plant()
    for _ in range(2000):
        plant.step(0.001)
    assert (plant.x, plant.y, plant.psi) == (0.0, 0.0, 0.0)
    assert tuple(plant.xi) == (0.0, 0.0, 0.0) and plant.omega == [0.0, 0.0]


def test_potential_flow_limit_yaw_in_phase_with_the_tail():
    """No drag, no trailing-edge force: no thrust, and the head's yaw follows theta_a with no lag (Kanso)."""
    still = {"TE_gain": 0.0, "Cdn_head": 0.0, "Cdn_tail": 0.0, "Cdn_fin": 0.0, "C_f": 0.0, "C_Dx": 0.0}
    truth = calibrate.run("symmetric", 4.0, swimmer=still)
    w = metrics.window(truth, 2.0, 4.0)
    psi = w["psi"] - np.mean(w["psi"])
    qa = w["theta_a"] - np.mean(w["theta_a"])
    lags = range(-50, 51)
    corr = [np.corrcoef(np.roll(psi, k), qa)[0, 1] for k in lags]
    best = int(np.argmax(np.abs(corr)))
    assert abs(corr[best]) > 0.99 and abs(list(lags)[best]) <= 1
    # momentum is conserved: no mean forward speed
    assert abs(w["x"][-1] - w["x"][0]) / 2.0 < 0.01


def test_convergence_halving_the_time_step():
    sym_1 = calibrate.symmetric_figures(calibrate.run("symmetric", 11.0, dt_s=0.001))
    sym_05 = calibrate.symmetric_figures(calibrate.run("symmetric", 11.0, dt_s=0.0005))
    assert sym_05["mean_speed_mps"] == pytest.approx(sym_1["mean_speed_mps"], rel=0.02)
    turn_1 = calibrate.turning_figures(calibrate.run("asymmetric", 22.0, dt_s=0.001))
    turn_05 = calibrate.turning_figures(calibrate.run("asymmetric", 22.0, dt_s=0.0005))
    assert turn_05["turn_rate_dps"] == pytest.approx(turn_1["turn_rate_dps"], rel=0.02)


def test_the_plant_drives_the_servo_registers_and_the_imu():
    plant, bus = calibrate.make_plant()
    imu = EmulatedBno055(SimParams())
    plant.imu = imu
    calibrate.command(bus, "symmetric", 1.0)
    bus.advance(3.0)
    s1 = bus.servos[0]
    s1.refresh(3.0)
    assert s1.table.get("PRESENT_POSITION") == round(plant.theta[0] / (2 * math.pi) * 4096)
    from hil_sim.xc430 import RADPS_PER_VEL_LSB

    assert s1.table.get("PRESENT_VELOCITY") == round(plant.omega[0] / RADPS_PER_VEL_LSB)  # the plant's motor speed
    assert s1.table.get("PRESENT_VELOCITY") == pytest.approx(262, rel=0.25)  # about 1 Hz, with the load's ripple
    assert s1.table.get("PRESENT_LOAD") == round(s1.torque_nm / 1.6 * 1000)
    assert imu.yaw_rad == plant.psi and imu.yaw_rate_radps == plant.xi[2]
    truth = plant.truth()
    assert len(truth["t"]) == 3000 and truth["t"][-1] == pytest.approx(3.0)


def phase_error_rms(truth):
    w = metrics.window(truth, 5.0, 11.0)
    err = np.angle(np.exp(1j * (w["theta1"] - w["theta2"])))
    return float(np.sqrt(np.mean(err**2)))


def test_motor_load_feeds_back_on_swimming():
    """A sagging battery leaves less torque at 60 rpm: the motors lose their phase lock (motor 1, which
    carries more load, falls behind), the mechanism leaves symmetric mode and the fish slows."""
    normal_truth = calibrate.run("symmetric", 11.0)
    normal = calibrate.symmetric_figures(normal_truth)
    weak_truth = calibrate.run("symmetric", 11.0, sim=SimParams({"SIM_BATT_SAG_V": 3.0}))
    weak = calibrate.symmetric_figures(weak_truth)
    assert weak["mean_speed_mps"] < 0.9 * normal["mean_speed_mps"]
    assert phase_error_rms(weak_truth) > 2 * phase_error_rms(normal_truth)
    # a lossier transmission: the same swimming needs more motor torque
    lossy = calibrate.symmetric_figures(calibrate.run("symmetric", 11.0, swimmer={"efficiency": 0.35}))
    assert lossy["peak_load_nm_motor1"] > 1.1 * normal["peak_load_nm_motor1"]


def test_stalled_motor_one():
    """Motor 1 jammed: it does not turn and its servo pushes at its limit; motor 2 alone still works the
    2-DoF mechanism (asymmetric mode the other way round) when it runs free (the firmware's phase lock would
    slow it down to motor 1's angle, and its supervisor stop both)."""
    truth = calibrate.run("symmetric", 3.0, sim=SimParams({"SIM_DXL1_STALL": 1}), phase_lock=False)
    w = metrics.window(truth, 1.0, 3.0)
    assert np.all(w["omega1"] == 0.0)
    assert np.max(np.abs(w["tau1"])) > 0.9 * 1.6 * 11.5 / 12
    assert np.mean(w["omega2"]) == pytest.approx(2 * math.pi, rel=0.1)


def test_model_calibrate_cli(tmp_path):
    import json

    from host_sdk.cli import main

    out = tmp_path / "cal.json"
    assert main(["model", "calibrate", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert len(data["figures"]) == 10 and data["symmetric"]["mean_speed_mps"] > 0.2


_PLAIN_RUN = """
import sys, types, numpy as np
from hil_sim.plant import calibrate, core
assert isinstance(core.plant_advance, types.FunctionType), "NUMBA_DISABLE_JIT did not take"
runs = [calibrate.run(mode, 1.5, theta2_rad=-1.2) for mode in ("symmetric", "asymmetric")]
np.save(sys.argv[1], np.array([[r[k] for k in sorted(r)] for r in runs]))
"""


def test_compiled_plant_equals_its_plain_python_source(tmp_path):
    """The plant's hot loop (servo loops, swimmer, heat, battery) is compiled by numba; the same source run as
    plain Python (NUMBA_DISABLE_JIT=1, what a machine without numba runs) gives the same trajectories."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from hil_sim.plant import core

    assert core.COMPILED, "numba is a dependency: the SIL's speed figures assume the compiled kernel"
    out = tmp_path / "plain.npy"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    subprocess.run([sys.executable, "-c", _PLAIN_RUN, str(out)], env=env, check=True, timeout=100)
    plain = np.load(out)
    compiled = [calibrate.run(mode, 1.5, theta2_rad=-1.2) for mode in ("symmetric", "asymmetric")]
    compiled = np.array([[r[k] for k in sorted(r)] for r in compiled])
    assert np.max(np.abs(compiled)) > 0.1  # it moved
    np.testing.assert_allclose(compiled, plain, rtol=0, atol=1e-9)


def test_truth_can_be_read_while_another_thread_runs_the_plant():
    """The SIL's test thread reads the truth while its simulation thread records it: the copy must never hold the
    live history's buffer (an append there then fails: BufferError, the lockstep server dies)."""
    import threading

    plant, bus = calibrate.make_plant()
    calibrate.command(bus, "symmetric", 1.0)
    errors: list[BaseException] = []
    done = threading.Event()

    def run() -> None:
        t = 0.0
        try:
            while not done.is_set() and t < 60.0:
                t += 0.001
                bus.advance(t)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    import sys

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # the threads take turns often: the race shows in a second, not once a day
    runner = threading.Thread(target=run, daemon=True)
    runner.start()
    try:
        for _ in range(3000):
            truth = plant.truth()
            assert len(truth["t"]) == len(truth["psi"])
            if errors or not runner.is_alive():
                break
    finally:
        done.set()
        runner.join(timeout=10)
        sys.setswitchinterval(interval)
    assert not errors, errors


def test_cached_tables_are_the_made_ones_and_a_bad_file_is_made_again(tmp_path):
    """The simulator's start loads the swimmer's grid rows an earlier process saved: the same bytes as made, a
    partial file made again, and a folder it cannot write only means making them each time."""
    made = SwimmerTables(SwimmerParams())
    first = SwimmerTables.cached(SwimmerParams(), tmp_path)  # makes and saves
    (saved,) = tmp_path.glob("swimmer-*.npy")
    again = SwimmerTables.cached(SwimmerParams(), tmp_path)  # loads
    for tables in (first, again):
        assert np.array_equal(tables.table, made.table) and np.array_equal(tables.delta, made.delta)
    other = SwimmerTables.cached(SwimmerParams({"head_mass_kg": made.p["head_mass_kg"] * 1.5}), tmp_path)
    assert len(list(tmp_path.glob("swimmer-*.npy"))) == 2 and not np.array_equal(other.table, made.table)
    saved.write_bytes(saved.read_bytes()[:4096])
    assert np.array_equal(SwimmerTables.cached(SwimmerParams(), tmp_path).table, made.table)
    assert saved.stat().st_size > 4096  # made again, saved whole
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert np.array_equal(SwimmerTables.cached(SwimmerParams(), blocked / "tables").table, made.table)


def test_the_simulators_start_skips_numbas_blas_check_and_scipy_linalg_still_imports():
    """numba's array library checks for a BLAS by importing scipy.linalg (~0.1 s of every simulator start, a
    quarter of numba's): hil_sim.jit answers "none" (the compiled code has no linear algebra). After the first
    compiled call scipy.linalg is not loaded, and it imports as usual when something wants it (a model fit)."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from hil_sim import battery\n"
        "battery.Battery()\n"
        "print('scipy.linalg' in sys.modules, sys.modules.get('scipy.linalg.cython_blas', 0) is None)\n"
        "import scipy.linalg, scipy.optimize\n"
        "print(scipy.linalg.solve([[2.0]], [4.0])[0])\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "False", "2.0"]
