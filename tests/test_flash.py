"""`crankfish flash` with mpremote against a virtual board (the MicroPython unix port behind a pty), then
the flashed copy runs in SIL."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil_sim.sil import LockstepSil
from hil_sim.virtual_board import VirtualBoard
from protocol import fishlink


def flash(*args):
    return subprocess.run([sys.executable, "-m", "host_sdk.cli", "flash", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("mpy", [False, True], ids=["source", "mpy"])
def test_flash_to_a_virtual_board_then_run_the_flashed_copy(tmp_path, mpy):
    config = tmp_path / "board.json"
    config.write_text(json.dumps({"hal": "board", "servo_ids": [1, 2], "ports": {}}))
    root = tmp_path / "board"
    key = tmp_path / "lab.key"
    key.write_bytes(bytes(range(32)))
    with VirtualBoard(root) as board:
        proc = flash("--port", board.path, "--config", str(config), "--resume", "--no-reset", "--key", str(key),
                     *(["--mpy", "--march", "x64"] if mpy else []))
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (root / "crankfish.key").read_bytes() == key.read_bytes()  # the board's key file (/crankfish.key)
    state = json.loads((root / "crankfish_link.json").read_text())  # its signing clock: now
    clock = (state["clock"][0] << 24) | state["clock"][1]
    assert state["links"] == [] and abs(clock - fishlink.wall_timestamp()) < 300 * 100_000
    lib = root / "lib" / "firmware_py"
    assert (root / "main.py").exists() and json.loads((root / "board.json").read_text())["hal"] == "board"
    suffix = ".mpy" if mpy else ".py"
    assert (lib / f"app{suffix}").exists() and (lib / "hal" / f"unix{suffix}").exists()
    assert not list(lib.glob("selftest_*"))
    if mpy:
        assert not (lib / "app.py").exists()  # only the compiled files: the run below imports .mpy
    # the flashed copy, and only it, runs the fish
    with LockstepSil(tmp_path / "sil", firmware_root=root / "lib", fish_key=key.read_bytes(),
                     host_signer=fishlink.Signer(key.read_bytes(), 1)) as sil:
        sil.run_until(1.0)
        assert sil.messages("HEARTBEAT")[-1].enum_name("auth") == "KEYED"
        sil.command("SWIM", token=1, freq_mhz=1000)
        sil.run_until(2.0)
        assert {m.token: m for m in sil.messages("COMMAND_ACK")}[1].result == 0
        assert len(sil.messages("TELEMETRY")) >= 10


def test_flash_errors_are_one_line(tmp_path):
    config = tmp_path / "board.json"
    config.write_text("{}")
    proc = flash("--port", "/dev/ttyNOPE", "--config", str(config))
    assert proc.returncode == 1 and "mpremote" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def bench(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "host_sdk.cli", "bench", "firmware", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("mpy", [False, True], ids=["source", "mpy"])
def test_bench_firmware_on_a_device_measures_the_board_itself(tmp_path, mpy):
    """`crankfish bench firmware --device PORT`: the cycle self-test and pystone run on the board (here the virtual
    board, the unix port behind a pty) from a mounted folder, nothing written to its filesystem; the figures are the
    board's own, in the names of the host's report, with the board's pystone rate measured around the cycle run."""
    out = tmp_path / "device.json"
    root = tmp_path / "board"
    with VirtualBoard(root) as board:
        proc = bench("--device", board.path, "--resume", "--board", "rp2040", "--cycles", "1000", "--json", str(out),
                     *(["--mpy", "--march", "x64"] if mpy else []))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not any(root.iterdir())  # mounted, not copied: the board's flash is left alone
    f = json.loads(out.read_text())
    assert {"cycle_median_us", "cycle_p99_us", "alloc_bytes_per_cycle", "heap_peak_kib", "boards"} <= set(f)
    assert 0 < f["cycle_median_us"] <= f["cycle_p99_us"] <= f["cycle_max_us"]
    assert f["alloc_bytes_per_cycle"] == 0 and f["heap_peak_kib"] > 10  # the unix port's fish: no allocation
    before, after = f["device_pystones_runs"]
    assert before > 0 and after > 0
    assert f["cycle_p99_pystones"] == pytest.approx(f["cycle_p99_us"] * (before + after) / 2 / 1e6)
    board = f["boards"]["rp2040"]
    assert board["assumed_pystones_per_s"] == 1200 and board["pystones_per_s"] == f["device_pystones_per_s"]
    assert board["cycle_p99_ms"] == pytest.approx(f["cycle_p99_us"] / 1000)
    assert board["period_share"] == pytest.approx(board["cycle_p99_ms"] / 10)
    assert "RP2040" in proc.stdout and "pystones on the board" in proc.stdout


def test_bench_firmware_device_runs_summarised_from_their_parts():
    """Three runs on a board: medians over runs, each run's cycle in pystones at the mean of the rates around it."""
    from hil_sim.board_bench import figures_from_device

    run = {"us_median": 5000, "us_p99": 6000, "us_max": 9000, "us_p99_without_gc": 5900, "us_gc_cycle_median": 9000,
           "gc_every_cycles": 1000, "alloc_bytes_per_cycle": 0, "alloc_cycles": 0, "alloc_window_cycles": 200,
           "heap_peak_bytes": 70 * 1024, "heap_growth_bytes": 0}
    runs = [dict(run), dict(run, us_p99=7000), dict(run, us_p99=6500, heap_peak_bytes=80 * 1024)]
    f = figures_from_device(runs, [1000.0, 1200.0, 1400.0, 1000.0], "/dev/ttyACM0")
    assert f["cycle_p99_us"] == 6500 and f["heap_peak_kib"] == 80 and f["device_pystones_per_s"] == 1100
    # run 1: 6000 us at 1100/s = 6.6; run 2: 7000 at 1300 = 9.1; run 3: 6500 at 1200 = 7.8 -> 7.8
    assert f["cycle_p99_pystones"] == pytest.approx(7.8)
    assert f["boards"]["device"]["period_share"] == pytest.approx(0.65)
    assert f["boards"]["device"]["assumed_pystones_per_s"] is None


@pytest.mark.parametrize("args,text", [
    (["--device", "/dev/ttyNOPE"], "mpremote on /dev/ttyNOPE"),
    (["--device", "/dev/ttyNOPE", "--instructions"], "not with --device"),
    (["--device", "/dev/ttyNOPE", "--board", "rp2040", "--board", "esp32"], "--board at most once"),
    (["--mpy"], "are for a --device"),
])
def test_bench_firmware_device_errors_are_one_line(args, text):
    proc = bench(*args, timeout=120)
    assert proc.returncode != 0 and text in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_a_board_flashed_with_a_key_in_use_takes_no_frame_recorded_before(tmp_path):
    """A new board flashed with an existing key started its signing clock at 2015: a SWIM recorded an hour
    before was accepted and acted on. flash --key sets the clock to now (host_sdk.flash.link_state_now)."""
    from host_sdk.flash import link_state_now

    key = bytes(range(32))
    hour_ago = fishlink.Signer(key, 1, clock=lambda: fishlink.wall_timestamp() - 3600 * 100_000)
    recorded = fishlink.encode("COMMAND", seq=1, signer=hour_ago, token=7, command="SWIM", freq_mhz=1000)
    work = tmp_path / "board"
    work.mkdir()
    (work / "crankfish_link.json").write_text(json.dumps(link_state_now()))  # what flash --key leaves
    with LockstepSil(work, fish_key=key, host_signer=fishlink.Signer(key, 2)) as sil:
        sil.run_until(1.0)
        sil.send(recorded)
        sil.run_until(2.0)
        acks = {m.token: m for m in sil.messages("COMMAND_ACK")}
        assert 7 not in acks and sil.messages("TELEMETRY")[-1].mode == 0
        sil.command("SWIM", token=8, freq_mhz=1000)  # the key holder now
        sil.run_until(2.5)
        assert {m.token: m for m in sil.messages("COMMAND_ACK")}[8].result == 0
