"""Put the firmware on a MicroPython board with mpremote: the firmware_py package (optionally compiled
with mpy-cross), a board config as /board.json and firmware_py/board_main.py as /main.py, then a reset."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import firmware_py
from protocol.toolchain import find_tool

SKIP = ("selftest_", "__pycache__")


class FlashError(RuntimeError):
    pass


def stage(target: Path, compile_mpy: bool = False, march: str | None = None) -> Path:
    """A clean copy of firmware_py in target (sources, or .mpy files), without the self-tests."""
    src = Path(firmware_py.__file__).resolve().parent
    out = target / "firmware_py"
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if any(part.startswith(SKIP) for part in rel.parts) or path.is_dir():
            continue
        dest = out / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".py" and compile_mpy and path.name != "__init__.py":
            native = "@micropython.viper" in path.read_text()
            if native and march is None:
                shutil.copy2(path, dest)  # a board compiles viper itself at import; mpy needs the arch
                continue
            cmd = [_tool("mpy-cross"), *([f"-march={march}"] if march else []), "-o", str(dest.with_suffix(".mpy")),
                   str(path)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
            if proc.returncode:
                raise FlashError(f"mpy-cross {rel}: {proc.stderr.strip().splitlines()[-1]}")
        elif path.suffix in (".py", ".json"):
            shutil.copy2(path, dest)
    return out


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
