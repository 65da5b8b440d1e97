"""A "virtual board": the MicroPython unix port with its REPL on a pty, so that mpremote (and `crankfish
flash`) can talk to it as to a board. mpremote needs `resume` here: its soft reset would end the process.
The filesystem is a folder on the host (the board's root)."""

from __future__ import annotations

import os
import select
import subprocess
import threading
from pathlib import Path

from hil_sim.pty import PtyLink
from protocol.toolchain import find_tool


class VirtualBoard:
    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.console = PtyLink()  # the unix port's stdin/stdout
        self.port = PtyLink()  # what mpremote opens
        self.proc = subprocess.Popen([find_tool("micropython") or "micropython"], stdin=self.console.slave,
                                     stdout=self.console.slave, stderr=self.console.slave, cwd=str(self.root))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._bridge, daemon=True)
        self._thread.start()

    @property
    def path(self) -> str:
        return self.port.slave_path

    def _bridge(self) -> None:
        a, b = self.console.master, self.port.master
        while not self._stop.is_set() and self.proc.poll() is None:
            ready, _, _ = select.select([a, b], [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                if data:
                    os.write(b if fd == a else a, data)

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=timeout_s)
        self._thread.join(timeout=timeout_s)
        self.console.close()
        self.port.close()

    def __enter__(self) -> VirtualBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
