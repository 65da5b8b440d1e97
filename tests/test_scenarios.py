"""The paper's experiments through the whole stack as a user runs them: `crankfish sim run` and `crankfish
demo` drive the fish with the host SDK's calls (Fish.swim/turn/hold_heading, params.set) on sim://, the
firmware under MicroPython, the emulators and the plant; figures against docs/design.md §4 tolerances."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil_sim import paper
from host_sdk import Fish


def cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "host_sdk.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    proc = cli("demo", "--out", str(out))
    return proc, out


def test_demo_runs_the_three_experiments_and_passes(demo):
    proc, out = demo
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for fig in paper.FIGURES:
        assert fig.label in proc.stdout
    assert " NO" not in proc.stdout and "0 telemetry frames lost" in proc.stdout
    for name in ("trajectory.png", "heading.png", "tail_and_loads.png"):
        assert (out / name).stat().st_size > 10_000
    for name in ("forward", "turn", "heading"):
        assert (out / "logs" / f"{name}_truth.csv").exists() and (out / "logs" / f"{name}_telemetry.csv").exists()
        events = (out / "logs" / f"{name}_events.csv").read_text().splitlines()
        assert events[0] == "sim_time_s,seq,message,fields" and any(",HEARTBEAT," in e for e in events)
        assert any(",COMMAND_ACK," in e for e in events)


def test_sim_run_writes_the_metrics(tmp_path):
    path = tmp_path / "turn.json"
    proc = cli("sim", "run", "turn", "--json", str(path))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(path.read_text())
    for key in ("turn_radius_m", "turn_rate_dps", "circle_time_s", "yaw_rate_amplitude_radps", "peak_load_nm_motor1",
                "peak_load_nm_motor2", "sim_time_s", "wall_time_s", "realtime_factor", "firmware_runtime"):
        assert key in metrics
    for fig in paper.for_experiment("turn"):
        assert abs(metrics[fig.key] / fig.value - 1) <= fig.tolerance, fig.label
    assert metrics["firmware_runtime"] == "micropython"
    # the run's clock starts after the process's one load of the compiled plant (numba's set-up, the tables), which
    # is reported beside it: the first run of a process pays it, and says so
    assert metrics["load_s"] > 0 and "the compiled plant loaded first in" in proc.stdout
    assert metrics["realtime_factor"] == pytest.approx(metrics["sim_time_s"] / metrics["wall_time_s"])


def test_the_compiled_plant_is_loaded_once_a_process():
    from hil_sim.sil import load_compiled

    load_compiled()
    assert load_compiled() == 0.0


def test_heading_pi_scenario_removes_the_steady_state_error(tmp_path):
    path = tmp_path / "pi.json"
    proc = cli("sim", "run", "heading-pi", "--json", str(path))
    assert proc.returncode == 0, proc.stderr
    assert abs(json.loads(path.read_text())["steady_state_error_rad"]) < 0.03


@pytest.mark.parametrize("args,text", [(["sim", "run", "backflip"], "is not one of"),
                                       (["sim", "run", "forward", "--fault", "SIM_X=1"], "SIM_X")])
def test_bad_scenario_arguments_give_one_line(args, text):
    proc = cli(*args, timeout=60)
    assert proc.returncode == 2 and text in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_logs_are_mcap_and_log_plot_redraws_them(demo, tmp_path):
    _, out = demo
    from hil_sim import logs

    truth, telemetry, samples = logs.read_mcap(out / "logs" / "heading.mcap")
    assert len(truth["t"]) > 4000 and telemetry and samples
    frames = logs.read_frames(out / "logs" / "heading.mcap")
    names = {name for _, name, _ in frames}
    assert {"TELEMETRY", "HEADING_SAMPLE", "HEARTBEAT", "COMMAND_ACK", "PARAM_VALUE"} <= names
    # one sequence counter for all the fish's frames: over every channel of the log, each frame's seq is the
    # one before + 1 (mod 256) from the first frame to the last: nothing was lost between the fish and the log
    seqs = [f["seq"] for _, _, f in frames]
    assert len(seqs) > 400 and all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    proc = cli("log", "plot", str(out / "logs" / "heading.mcap"), "--out", str(tmp_path), timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "heading.png").stat().st_size > 10_000
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    proc = cli("log", "plot", str(bad), timeout=60)
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.wall_clock
def test_forward_in_real_time_gives_the_paper_figures(tmp_path):
    """Real time (the firmware on its own clock, the plant on wall time) is the same physics: `forward` run
    with realtime=True meets the paper's figures within docs/design.md's tolerances, and takes wall time."""
    from hil_sim import scenario

    result = scenario.run("forward", tmp_path, realtime=True, client=Fish)
    m = result.metrics
    assert 0.7 < m["realtime_factor"] < 1.05 and m["lost_frames"] == 0
    for fig, value in result.comparison():
        if fig.tolerance:  # 0: reported only
            assert abs(value / fig.value - 1) <= fig.tolerance, (fig.label, value, fig.value)
