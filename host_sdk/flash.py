"""Put the firmware on a MicroPython board with mpremote: the firmware_py package (optionally compiled
with mpy-cross), a board config as /board.json and firmware_py/board_main.py as /main.py, then a reset."""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import firmware_py
from protocol import fishlink
from protocol.toolchain import FLASH_SKIP, StageError, find_tool, stage_firmware


class FlashError(RuntimeError):
    pass


def stage(target: Path, compile_mpy: bool = False, march: str | None = None) -> Path:
    """A clean copy of firmware_py in target (sources, or .mpy files), without the self-tests."""
    try:
        return stage_firmware(Path(firmware_py.__file__).resolve().parent, target, compile_mpy, march,
                              skip=FLASH_SKIP)
    except StageError as exc:
        raise FlashError(str(exc)) from None


def _tool(name: str) -> str:
    found = find_tool(name)
    if found is None:
        raise FlashError(f"{name} is not installed (pip install {name})")
    return found


def link_state_now() -> dict:
    """The fish's signing state (firmware_py.link_auth) with its clock at this host's time and no link ids."""
    ts = fishlink.wall_timestamp()
    return {"clock": [ts >> 24, ts & 0xFFFFFF], "links": []}


def board_state_path(config: Path) -> str:
    """Where the board config keeps the signing state (its link_state_file, or the firmware's default)."""
    try:
        path = json.loads(config.read_text()).get("link_state_file", "crankfish_link.json")
    except (OSError, ValueError, AttributeError):
        path = "crankfish_link.json"
    return path if isinstance(path, str) and path else "crankfish_link.json"


def flash(port: str, config: Path, compile_mpy: bool = False, march: str | None = None, resume: bool = False,
          reset: bool = True, timeout_s: float = 300, key: bytes | None = None) -> list[str]:
    """Copy the firmware and config (and a signing key, to :crankfish.key) to the board at `port`; returns what
    was done, one line each."""
    if not config.is_file():
        raise FlashError(f"{config}: no such board config")
    with tempfile.TemporaryDirectory() as tmp:
        staged = stage(Path(tmp), compile_mpy, march)
        main = Path(firmware_py.__file__).resolve().parent / "board_main.py"
        connect = ["connect", port] + (["resume"] if resume else [])
        mkdir = "import os\ntry:\n    os.mkdir('lib')\nexcept OSError:\n    pass\n"
        cmd = [_tool("mpremote"), *connect, "exec", mkdir, "+", "fs", "cp", "-r", str(staged), ":lib/",
               "+", "fs", "cp", str(config), ":board.json", "+", "fs", "cp", str(main), ":main.py"]
        if key is not None:
            key_file = Path(tmp) / "crankfish.key"
            key_file.write_bytes(key)
            key_file.chmod(0o600)
            cmd += ["+", "fs", "cp", str(key_file), ":crankfish.key"]
            # and the signing state, its clock now: a board flashed with a key in use takes no frame recorded
            # more than 60 s before (without it its clock would start at 2015 and take any recording)
            state_file = Path(tmp) / "crankfish_link.json"
            state_file.write_text(json.dumps(link_state_now()))
            cmd += ["+", "fs", "cp", str(state_file), ":" + board_state_path(config)]
        if reset:
            cmd += ["+", "reset"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode:
            last = (proc.stderr.strip() or proc.stdout.strip() or "failed").splitlines()[-1]
            raise FlashError(f"mpremote on {port}: {last}")
        files = sum(1 for p in staged.rglob("*") if p.is_file())
    kind = "compiled (.mpy)" if compile_mpy else "source (.py)"
    return [f"copied {files} firmware files, {kind}, to :lib/firmware_py", f"copied {config} to :board.json",
            "copied firmware_py/board_main.py to :main.py"] + (
        ["copied the signing key to :crankfish.key", f"set the signing clock to now in :{board_state_path(config)}"]
        if key else []) + (["reset the board"] if reset else [])
