"""What is flashed is what is tested: the example board configs use pins and UARTs their chips have, and the
firmware runs as a board runs it (main.py = board_main.py, hal/board.py, .mpy files) on the unix port with a
`machine` shim (hil_sim/mp_shim: UARTs over the SIL's ptys, Pin, the half-duplex DYNAMIXEL line)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import host_sdk
from firmware_py.boot import check_config
from hil_sim import scenario
from hil_sim.sil import SHIM_DIR, LockstepSil
from protocol import fishlink

from .helpers import ROOT, micropython_exe

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)

BOARDS = ROOT / "firmware_py" / "boards"
EXAMPLES = sorted(p for p in BOARDS.glob("*.json") if json.loads(p.read_text()).get("hal") == "board")

# What each chip has (datasheets): UART ids MicroPython exposes, the GPIOs a config may name, and which
# pins can be a UART's TX / RX.
_RP2040_TX = {0: {0, 12, 16, 28}, 1: {4, 8, 20, 24}}  # RP2040 datasheet §1.4.3 (GPIO functions)
_RP2040_RX = {0: {1, 13, 17, 29}, 1: {5, 9, 21, 25}}
_ESP32_GPIO = set(range(0, 40)) - {20, 24, 28, 29, 30, 31}  # ESP32 datasheet §2.2
_ESP32_FLASH = set(range(6, 12))  # wired to the SPI flash on WROOM/WROVER modules
_ESP32_INPUT_ONLY = set(range(34, 40))


def _check_rp2040(ports: dict) -> list[str]:
    bad = []
    for name, cfg in ports.items():
        if cfg.get("usb_cdc"):
            continue
        uart = cfg.get("uart")
        if uart not in (0, 1):
            bad.append(f"{name}: UART{uart} (the RP2040 has UART0 and UART1)")
            continue
        if cfg.get("tx") not in _RP2040_TX[uart] or cfg.get("rx") not in _RP2040_RX[uart]:
            bad.append(f"{name}: GP{cfg.get('tx')}/GP{cfg.get('rx')} are not UART{uart} TX/RX pins")
        if "dir_pin" in cfg and cfg["dir_pin"] not in range(30):
            bad.append(f"{name}: GP{cfg['dir_pin']} does not exist")
    return bad


def _check_esp32(ports: dict) -> list[str]:
    bad = []
    for name, cfg in ports.items():
        if cfg.get("usb_cdc"):
            continue
        uart = cfg.get("uart")
        if uart not in (1, 2):
            bad.append(f"{name}: UART{uart} (UART0 is the REPL's, on the USB bridge: UART1, UART2)")
        for key in ("tx", "rx", "dir_pin"):
            pin = cfg.get(key)
            if pin is None and key == "dir_pin":
                continue
            if pin not in _ESP32_GPIO or pin in _ESP32_FLASH:
                bad.append(f"{name}: {key} GPIO{pin} is not a free GPIO")
            elif key != "rx" and pin in _ESP32_INPUT_ONLY:
                bad.append(f"{name}: {key} GPIO{pin} is input only")
    return bad


def _check_stm32h7(ports: dict) -> list[str]:
    bad = []
    for name, cfg in ports.items():
        if cfg.get("usb_cdc"):
            continue
        if cfg.get("uart") not in range(1, 9):  # USART1-3, UART4-5, USART6, UART7-8 (MicroPython's ids 1..8)
            bad.append(f"{name}: UART{cfg.get('uart')} (the STM32H7 has 1..8)")
        if "dir_pin" in cfg and not re.fullmatch(r"P[A-K](1[0-5]|[0-9])", str(cfg["dir_pin"])):
            bad.append(f"{name}: {cfg['dir_pin']!r} is not an STM32 pin name")
    return bad


CHIPS = {"rp2040": _check_rp2040, "esp32": _check_esp32, "stm32h7": _check_stm32h7}


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_board_configs_use_pins_and_uarts_their_chip_has(path):
    config = json.loads(path.read_text())
    assert check_config(config) is None
    assert config.get("chip") in CHIPS, f"{path.name}: name its chip (one of {sorted(CHIPS)})"
    ports = config["ports"]
    assert CHIPS[config["chip"]](ports) == []
    uarts = [cfg["uart"] for cfg in ports.values() if not cfg.get("usb_cdc")]
    assert len(uarts) == len(set(uarts)), "two ports on one UART"
    pins = [cfg[k] for cfg in ports.values() for k in ("tx", "rx", "dir_pin") if k in cfg]
    assert len(pins) == len(set(pins)), "a pin used twice"
    assert ports["dxl"].get("dir_pin") is not None, "the DYNAMIXEL line is half duplex: it needs a direction pin"


def test_the_chip_rules_catch_a_wrong_pin():
    assert _check_rp2040({"dxl": {"uart": 0, "tx": 4, "rx": 5}})  # UART1's pins on UART0
    assert _check_esp32({"dxl": {"uart": 1, "tx": 35, "rx": 26}})  # an input-only pin as TX
    assert _check_esp32({"imu": {"uart": 0, "tx": 1, "rx": 3}})  # the REPL's UART
    assert _check_stm32h7({"dxl": {"uart": 9, "dir_pin": "PZ3"}})


@pytest.mark.parametrize("board, name", [("stm32h7_example", "forward"), ("rp2040_example", "forward")])
def test_a_paper_scenario_passes_through_board_main_and_the_board_hal(tmp_path, board, name):
    """The firmware started as main.py with the example config (UART host link on the STM32H7, USB serial on the
    RP2040), the board HAL's clock (real time) and the shim's half-duplex bus: the paper figures as in lockstep."""
    result = scenario.run(name, tmp_path / name, client=host_sdk.Fish, board=str(BOARDS / f"{board}.json"))
    assert result.metrics["realtime"] is True
    diffs = {fig.label: value / fig.value - 1 for fig, value in result.comparison() if fig.tolerance}
    assert diffs and all(abs(d) <= 0.15 for d in diffs.values()), diffs
    assert not any(m.text.startswith("failsafe") for _, m in result.status), result.status
    logged = json.loads((tmp_path / name / "machine_log.json").read_text())
    wdt = logged.pop("wdt", None)
    assert all(v["lost_tx"] == 0 for v in logged.values()), logged
    # the board's machine.WDT was made and fed every cycle, never later than its timeout (a board would reset)
    assert wdt is not None and wdt["timeout_ms"] == 5000 and wdt["late_feeds"] == 0, wdt
    assert wdt["feeds"] > 100 * result.metrics["sim_time_s"] * 0.5, wdt


def test_a_direction_pin_wired_elsewhere_loses_every_request(tmp_path):
    """The config names PA9 but the bus buffer's direction input is on PA8: the master's writes never reach the
    line (counted by the shim), the servos never answer, and the fish says so and stays in FAILSAFE."""
    config = json.loads((BOARDS / "stm32h7_example.json").read_text())
    config["ports"]["dxl"]["dir_pin"] = "PA9"
    path = tmp_path / "miswired.json"
    path.write_text(json.dumps(config))
    with LockstepSil(tmp_path / "sil", realtime=True, board=str(path), board_dir_pin_wired="PA8") as sil:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(m.text.startswith("boot: ") for m in sil.messages("STATUS_TEXT")):
            time.sleep(0.2)
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert any(t.startswith("boot: ") for t in texts), texts
        deadline = time.monotonic() + 10  # the first TELEMETRY comes after the boot's text (a busy machine: later)
        while time.monotonic() < deadline and not sil.messages("TELEMETRY"):
            time.sleep(0.1)
        assert sil.messages("TELEMETRY")[-1].mode == fishlink.ENUMS["MODE"]["FAILSAFE"]
        uart = str(config["ports"]["dxl"]["uart"])
        deadline = time.monotonic() + 10  # the shim writes its log at most every 200 ms: a busy machine, later
        while time.monotonic() < deadline and uart not in sil.board.line_losses():
            time.sleep(0.1)
        losses = sil.board.line_losses()
    assert losses[uart]["lost_tx"] > 0, losses


@pytest.mark.wall_clock  # a reply 0.5 ms after the request against a 5 ms hold: real time
def test_a_reply_that_starts_before_the_master_lets_go_of_the_line_is_lost(tmp_path):
    """The shim's half-duplex model on the real unix port: a servo stand-in answers each request after 0.5 ms
    (Return Delay Time 250); a master that releases the direction pin at once hears it, one that holds the line
    for 5 ms after sending loses it (counted in lost_rx); bytes sent with the pin low never reach the servo."""
    import pty
    import tty

    master_fd, slave_fd = pty.openpty()
    tty.setraw(master_fd)
    slave = os.ttyname(slave_fd)
    heard = []
    stop = threading.Event()

    def servo() -> None:
        while not stop.is_set():
            import select

            if select.select([master_fd], [], [], 0.05)[0]:
                data = os.read(master_fd, 64)
                heard.append(data)
                time.sleep(0.0005)
                os.write(master_fd, b"reply:" + data)

    thread = threading.Thread(target=servo, daemon=True)
    thread.start()
    shim_cfg = tmp_path / "machine.json"
    shim_cfg.write_text(json.dumps({"uarts": {"2": slave}, "half_duplex": {"uart": 2, "dir_pin": "PA8"}}))
    script = tmp_path / "master.py"
    script.write_text(
        "import time\n"
        "from machine import UART, Pin\n"
        "u = UART(2, baudrate=1000000)\n"
        "d = Pin('PA8', Pin.OUT, value=0)\n"
        "buf = bytearray(32)\n"
        "def exchange(hold_ms):\n"
        "    d.value(1); u.write(b'ping'); time.sleep_ms(hold_ms); d.value(0)\n"
        "    time.sleep_ms(20)\n"
        "    n = u.readinto(buf) or 0\n"
        "    return bytes(buf[:n])\n"
        "print(exchange(0))\n"
        "print(exchange(5))\n"
        "u.write(b'lost')\n"
        "time.sleep_ms(20)\n"
        "print(u.lost_tx, u.lost_rx)\n"
    )
    env = {**os.environ, "MICROPYPATH": str(SHIM_DIR), "CRANKFISH_MACHINE": str(shim_cfg)}
    try:
        proc = subprocess.run([micropython_exe(), str(script)], capture_output=True, text=True, env=env, timeout=60)
    finally:
        stop.set()
        thread.join(timeout=5)
        os.close(master_fd)
        os.close(slave_fd)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    assert lines[0] == "b'reply:ping'"  # released in time: heard
    assert lines[1] == "b''"  # still driving the line when the reply came: lost
    assert lines[2] == "4 10"  # 'lost' written with the pin low; the 10-byte reply dropped
    assert b"".join(heard) == b"pingping"  # the servo never heard the bytes sent with the pin low


def test_sim_run_board_rejects_a_bad_config_in_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"hal": "unix", "ports": {"dxl": {}, "imu": {}, "link": {}}}))
    proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "sim", "run", "forward", "--board", str(bad)],
                          capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    assert proc.returncode == 2 and "board config" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_the_sil_runs_the_modules_flash_copies(tmp_path):
    """The staged copy a board gets and the SIL's compiled copy hold the same modules (self-tests aside)."""
    from hil_sim.firmware import compiled_root
    from host_sdk.flash import stage

    flashed = {p.relative_to(tmp_path / "firmware_py").with_suffix("").as_posix()
               for p in stage(tmp_path, compile_mpy=True, march="x64").rglob("*") if p.suffix in (".mpy", ".py")}
    tested = {p.relative_to(compiled_root() / "firmware_py").with_suffix("").as_posix()
              for p in (compiled_root() / "firmware_py").rglob("*") if p.suffix in (".mpy", ".py")}
    assert flashed and flashed == {m for m in tested if not Path(m).name.startswith("selftest_")}
