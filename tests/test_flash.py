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
