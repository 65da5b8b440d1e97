"""The firmware's toolchain: where the command-line tools of the `test` extra are (next to this Python, a venv,
else on PATH), and staging the firmware package as a board gets it (sources, or .mpy files from mpy-cross).
One staging for `crankfish flash` and for the SIL, so what is flashed is what is tested."""

from __future__ import annotations

import platform
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path

from protocol.constfold import FoldError, fold_constants

FLASH_SKIP = ("selftest_", "__pycache__")  # not copied to a board
HOST_MARCH = {"x86_64": "x64", "amd64": "x64", "i686": "x86", "i386": "x86"}.get(platform.machine().lower())


class StageError(RuntimeError):
    """mpy-cross refused a file, or is not installed: one line naming it."""


def find_tool(name: str) -> str | None:
    """The path of `micropython`, `mpy-cross`, `mpremote`..., or None."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name)


def _module_name(package: str, rel: Path) -> str:
    parts = (package, *rel.with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def stage_firmware(src: Path, target: Path, compile_mpy: bool = False, march: str | None = None,
                   skip: Iterable[str] = FLASH_SKIP) -> Path:
    """A clean copy of the firmware package `src` in target/<its name> (sources, or .mpy files compiled for
    `march`), without the files whose path has a part starting with one of `skip`. The sources are first folded
    (protocol.constfold: other modules' const() names become their numbers, line numbers kept). A module with
    viper and native code is copied as source when no `march` is given: a board compiles it itself at import, an .mpy
    needs the arch."""
    skip = tuple(skip)
    out = target / src.name
    files = [path for path in sorted(src.rglob("*")) if not path.is_dir()
             and not any(part.startswith(skip) for part in path.relative_to(src).parts)]
    sources = {_module_name(src.name, p.relative_to(src)): p.read_text(encoding="utf-8")
               for p in files if p.suffix == ".py"}
    try:
        folded = fold_constants(sources)
    except FoldError as exc:
        raise StageError(f"cannot fold the constants of {exc}") from None
    mpy_cross = None
    with tempfile.TemporaryDirectory(prefix="crankfish-stage-") as scratch:
        for path in files:
            rel = path.relative_to(src)
            dest = out / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix == ".json":
                shutil.copy2(path, dest)
            if path.suffix != ".py":
                continue
            text = folded[_module_name(src.name, rel)]
            if not compile_mpy or (march is None and ("@micropython.viper" in text or "@micropython.native" in text)):
                dest.write_text(text, encoding="utf-8")
                continue
            # __init__ too: a package's source would be compiled at boot
            mpy_cross = mpy_cross or find_tool("mpy-cross")
            if mpy_cross is None:
                raise StageError("mpy-cross is not installed (pip install mpy-cross)")
            folded_py = Path(scratch) / "module.py"
            folded_py.write_text(text, encoding="utf-8")
            # -s: tracebacks name the module (firmware_py.app), not the build machine's path: the module's name
            # is interned already (sys.modules), so the source name costs no name of its own (31 fewer, 1 KiB)
            cmd = [mpy_cross, *([f"-march={march}"] if march else []), "-s", _module_name(src.name, rel),
                   "-o", str(dest.with_suffix(".mpy")), str(folded_py)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
            if proc.returncode:
                raise StageError(f"mpy-cross {rel}: {(proc.stderr.strip() or 'failed').splitlines()[-1]}")
    return out
