"""The simulator's cache folder (XDG_CACHE_HOME/crankfish, ~/.cache by default): what is made once and kept
across processes (the firmware's .mpy builds, compiled plant code, swimmer tables), and the one way it is
written (whole files or none, for the processes beside this one)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


def cache_folder(name: str) -> Path:
    """XDG_CACHE_HOME/crankfish/<name> (not made here)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "crankfish" / name


@contextmanager
def replaced(path: Path, mode: str = "w") -> Iterator[IO]:
    """A new file written in path's folder, put in place of `path` in one rename when the block ends (a process
    beside this one reads the old file or the whole new one); removed if the block fails. OSError when the folder
    cannot be written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(mode, dir=path.parent, suffix=path.suffix, delete=False) as tmp:
        try:
            yield tmp
        except BaseException:
            tmp.close()
            os.unlink(tmp.name)
            raise
    try:
        os.replace(tmp.name, path)
    except OSError:
        os.unlink(tmp.name)
        raise
