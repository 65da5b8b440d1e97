"""Where the command-line tools of the `test` extra are: next to this Python (a venv), else on PATH."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path


def find_tool(name: str) -> str | None:
    """The path of `micropython`, `mpy-cross`, `mpremote`..., or None."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name)
