"""The crankfish CLI: the demo runs, and bad arguments give one line and a non-zero exit."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

import protocol
from host_sdk import cli
from protocol import dxl, fishlink


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    code = "import sys; from host_sdk.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)


def test_protocol_check_runs_every_implementation():
    proc = run_cli("protocol", "check")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    host = sum(1 for name in ("dxl_emanual", "dxl_stuffing", "dxl_xc430") for v in protocol.vectors(name)
               if v["kind"] != "crc_check")
    host += sum(len(protocol.vectors(name)) for name in ("fishlink", "fishlink_streams", "fishlink_signed"))
    assert f"host (CPython, construct + crcmod): {host} vectors, 0 failed" in proc.stdout
    for runtime in ("micropython", "cpython"):
        checked = re.search(rf"firmware \({runtime}\): vectors: (\d+) checked, 0 failed", proc.stdout)
        assert checked and int(checked.group(1)) >= 2 * host, proc.stdout  # each vector decoded and encoded


@pytest.mark.parametrize(
    "args,code,text",
    [
        (["protocl"], 2, "No such command"),
        (["protocol", "decode"], 2, "Missing argument"),
        (["protocol", "decode", "zz"], 1, "not a hex string"),
        (["protocol", "decode", "00 01 02"], 1, "no valid frame"),
        (["protocol", "info", "--frobnicate"], 2, "No such option"),
    ],
)
def test_bad_arguments_give_one_line_and_nonzero_exit(args, code, text, capsys):
    assert cli.main(args) == code
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_decode_prints_both_protocols(capsys):
    frame = dxl.encode_status(1, 0x80 | 7, b"") + fishlink.encode("COMMAND", seq=9, command="STOP")
    assert cli.main(["protocol", "decode", frame.hex()]) == 0
    out = capsys.readouterr().out
    assert "DXL  id=1 STATUS error=ACCESS_ERROR ALERT" in out
    assert "LINK seq=9 COMMAND" in out and "'command': 5" in out


def test_info_lists_every_message(capsys):
    assert cli.main(["protocol", "info"]) == 0
    out = capsys.readouterr().out
    for name in fishlink.MESSAGES:
        assert name in out
    assert f"0x{fishlink.SPEC_HASH:08X}" in out


def test_console_script_is_declared():
    import tomllib
    from pathlib import Path

    project = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["crankfish"] == "host_sdk.cli:main"


def test_the_cli_starts_without_the_simulator():
    """A command for a real fish (and --help) loads no simulator: numba, the plant and the servo emulators come
    with the first scenario run (importing them took `crankfish --help` from about 0.2 s to 0.6 s)."""
    import subprocess
    import sys

    probe = "import sys, host_sdk.cli; print(sorted(m for m in ('numba', 'hil_sim.sil', 'hil_sim.plant.swimmer', " \
            "'hil_sim.servo_bus') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"
