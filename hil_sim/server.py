"""Puts an emulated device (servo bus or IMU) on a pty and runs it on wall time, in a thread.

A device is anything with `feed(data, now)`, `poll(now) -> bytes`, `next_due() -> float | None`,
`advance(now)` and `line_idle(now)`; time is seconds since the server started. In the lockstep SIL the same
devices are driven by the plant's clock instead (no thread, no sleeping on wall time).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Protocol

from hil_sim.pty import PtyLink

INTER_BYTE_TIMEOUT_S = 0.0015
TICK_S = 0.001


class Device(Protocol):
    def feed(self, data: bytes, now: float) -> None: ...

    def poll(self, now: float) -> bytes: ...

    def next_due(self) -> float | None: ...

    def advance(self, now: float) -> None: ...

    def line_idle(self, now: float) -> None: ...


class DeviceServer:
    """Real-time server: replies go out when due (Return Delay Time etc.), within about a millisecond."""

    def __init__(self, device: Device, link: str | os.PathLike[str] | None = None, name: str = "device"):
        self.device = device
        self.name = name
        self.pty = PtyLink(link)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self.lock = threading.Lock()  # hold it to touch the device from another thread
        self.error: BaseException | None = None

    @property
    def path(self) -> str:
        return self.pty.path

    def now(self) -> float:
        return time.monotonic() - self._t0

    def start(self) -> DeviceServer:
        self._thread = threading.Thread(target=self._run, name=f"hil-{self.name}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        last_rx = -1.0
        partial = False
        try:
            while not self._stop.is_set():
                now = self.now()
                due = self.device.next_due()
                wait = TICK_S if due is None else min(TICK_S, max(0.0, due - now))
                if partial:
                    wait = min(wait, max(0.0, last_rx + INTER_BYTE_TIMEOUT_S - now))
                readable = self.pty.wait_readable(wait)
                with self.lock:
                    now = self.now()
                    if readable:
                        data = self.pty.read()
                        if data:
                            self.device.advance(now)
                            self.device.feed(data, now)
                            last_rx = now
                            partial = True
                    elif partial and now - last_rx > INTER_BYTE_TIMEOUT_S:
                        self.device.line_idle(now)
                        partial = False
                    self.device.advance(now)
                    out = self.device.poll(now)
                if out:
                    self.pty.write(out)
        except BaseException as exc:  # noqa: BLE001 - reported by stop()
            self.error = exc

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        self.pty.close()
        if self.error is not None:
            raise RuntimeError(f"{self.name} emulator failed: {self.error!r}") from self.error

    def __enter__(self) -> DeviceServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
