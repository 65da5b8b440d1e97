"""`crankfish sim bus` and `crankfish sim imu` as a user runs them: a process that publishes a pty symlink,
serves real clients, and exits cleanly on SIGTERM or Ctrl-C (SIGINT)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import serial
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "host_sdk.cli", "sim", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(path, proc, timeout_s=15.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return
        if proc.poll() is not None:
            pytest.fail(f"emulator exited early: {proc.stderr.read()}")
        time.sleep(0.05)
    pytest.fail("the pty symlink never appeared")


def stop(proc: subprocess.Popen, sig: int) -> tuple[int, str]:
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate(timeout=5)
        pytest.fail("the emulator did not stop on its signal")
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sim_bus_serves_the_sdk_and_stops_cleanly(tmp_path, sig):
    link = tmp_path / "dev" / "ttyDXL0"
    proc = start("bus", "--link", str(link), "--ids", "3,4", "--fault", "SIM_DXL_DELAY_MS=5")
    try:
        wait_for(link, proc)
        port = PortHandler(str(link))
        assert port.openPort() and port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        assert ph.ping(port, 3) == (1070, COMM_SUCCESS, 0)
        assert ph.ping(port, 4) == (1070, COMM_SUCCESS, 0)
        assert ph.ping(port, 1)[1] != COMM_SUCCESS
        port.closePort()
    finally:
        code, err = stop(proc, sig)
    assert code == 0 and "stopped" in err and "Traceback" not in err
    assert not link.exists()


def test_sim_imu_serves_the_adafruit_driver(tmp_path):
    import adafruit_bno055

    link = tmp_path / "ttyIMU0"
    proc = start("imu", "--link", str(link), "--heading-deg", "30")
    try:
        wait_for(link, proc)
        with serial.Serial(str(link), 115200, timeout=0.1) as uart:
            sensor = adafruit_bno055.BNO055_UART(uart)
            assert sensor.euler[0] == pytest.approx(30.0, abs=1 / 16)
    finally:
        code, err = stop(proc, signal.SIGTERM)
    assert code == 0 and not link.exists()


@pytest.mark.parametrize(
    "args,text",
    [
        (["bus", "--link", "/tmp/x", "--fault", "SIM_NOPE=1"], "SIM_NOPE: unknown SIM parameter"),
        (["bus", "--link", "/tmp/x", "--fault", "SIM_DXL_DROP=2"], "SIM_DXL_DROP: '2' is outside [0, 1]"),
        (["bus", "--link", "/tmp/x", "--fault", "SIM_DXL_DROP"], "expected NAME=VALUE"),
        (["bus", "--link", "/tmp/x", "--ids", "1,1"], "distinct"),
        (["imu", "--link", "/tmp/x", "--heading-deg", "abc"], "heading-deg"),
        (["bus"], "--link"),
    ],
)
def test_bad_sim_arguments_give_one_line(args, text):
    proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "sim", *args], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert text in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_sim_params_lists_every_parameter():
    from hil_sim.params import PARAMS

    proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "sim", "params"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0
    for p in PARAMS:
        assert p.name in proc.stdout


def test_the_firmware_heap_is_settable_and_too_small_a_heap_is_one_line(tmp_path):
    import subprocess
    import sys

    from hil_sim.transport import parse_url

    assert parse_url("sim://?heap_kib=256")["heap_kib"] == 256
    with pytest.raises(ValueError, match="heap_kib"):
        parse_url("sim://?heap_kib=lots")
    base = [sys.executable, "-m", "host_sdk.cli", "sim", "run", "forward"]
    # the whole heading scenario (its figures checked) in 138 KiB of unix-port heap: it passes in 138 and dies at
    # 136. Issue 14's target was 128 (it passed in 127 then; it needed 192 to 256 KiB before the firmware's heap
    # work, 134 before the firmware's tuple strings were interned); issue 36's crash record, safe mode, coast
    # steering, fault-presence rules and link hardening took 10 KiB more, to be won back (its note)
    ok = subprocess.run([sys.executable, "-m", "host_sdk.cli", "sim", "run", "heading", "--heap-kib", "138"],
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    small = subprocess.run([*base, "--heap-kib", "48"], capture_output=True, text=True, timeout=300)
    assert small.returncode == 1 and "the firmware died: MemoryError" in small.stderr
    assert "Traceback" not in small.stderr and small.stderr.strip().splitlines()[-1].startswith("crankfish: error")
    assert "--out DIR keeps its traceback" in small.stderr
    # with --out, the firmware's own traceback is kept in the run's folder, and the one line names the file
    kept = subprocess.run([*base, "--heap-kib", "48", "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    output = tmp_path / "forward" / "firmware_stderr.txt"
    assert kept.returncode == 1 and f"its traceback: {output}" in kept.stderr, kept.stderr
    assert "Traceback (most recent call last)" in output.read_text() and "MemoryError" in output.read_text()
    assert not (tmp_path / "forward" / "fw").is_symlink()  # the link to the build (sil.BUILD_LINK) went with the run
