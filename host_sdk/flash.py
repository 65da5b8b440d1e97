"""Put the firmware on a MicroPython board with mpremote: the firmware_py package (optionally compiled
with mpy-cross), a board config as /board.json and firmware_py/board_main.py as /main.py, then a reset."""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import firmware_py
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
        if reset:
            cmd += ["+", "reset"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode:
            last = (proc.stderr.strip() or proc.stdout.strip() or "failed").splitlines()[-1]
            raise FlashError(f"mpremote on {port}: {last}")
        files = sum(1 for p in staged.rglob("*") if p.is_file())
    kind = "compiled (.mpy)" if compile_mpy else "source (.py)"
    return [f"copied {files} firmware files, {kind}, to :lib/firmware_py", f"copied {config} to :board.json",
            "copied firmware_py/board_main.py to :main.py"] + (["copied the signing key to :crankfish.key"] if key
                                                                else []) + (["reset the board"] if reset else [])
