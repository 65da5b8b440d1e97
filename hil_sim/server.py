"""Puts an emulated device (servo bus or IMU) on a pty and runs it on wall time: in a thread of this process
(`DeviceServer`), or in a process of its own (`DeviceProcess`: what a client that busy-polls its port, as
DynamixelSDK does, needs beside it; nothing else then competes with the emulator for the interpreter).

A device is anything with `feed(data, now)`, `poll(now) -> bytes`, `next_due() -> float | None`,
`advance(now)` and `line_idle(now)`; time is seconds since the server started. In the lockstep SIL the same
devices are driven by the plant's clock instead (no thread, no sleeping on wall time).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Protocol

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

    def __init__(self, device: Device, link: str | os.PathLike[str] | None = None, name: str = "device",
                 realtime: bool = False):
        self.device = device
        self.realtime = realtime  # this process serves only this device: realtime_scheduling() at start()
        self.name = name
        self.pty = PtyLink(link)
        if hasattr(device, "baud_of_client"):  # a servo bus hears only a client at its bit rate
            device.baud_of_client = self.pty.client_baud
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
        warm_up = getattr(self.device, "warm_up", None)
        if warm_up is not None:
            warm_up()  # compiled steps loaded before the first request, not while a client waits
        if self.realtime:
            realtime_scheduling()
        self._thread = threading.Thread(target=self._run, name=f"hil-{self.name}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        if self.realtime:
            realtime_thread()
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
                    out = self.device.poll(now)  # what is due goes out first, before any other work
                    if out:
                        self.pty.write(out)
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


def realtime_scheduling() -> None:
    """Best effort, for a process that serves a device (`DeviceServer(realtime=True).start()`): ahead of its
    neighbours (nice -10, inherited by the loop's thread), timers without slack, and no collector pause for what
    exists now. The real-time policy is the loop's thread's alone (`realtime_thread()`, from the loop): with the
    whole process at SCHED_RR, a fresh emulator's loop stalled 34 ms in its select and DynamixelSDK timed out
    (`bench_emulators.py --fresh-starts N`)."""
    import ctypes
    import gc

    try:
        os.nice(-10)
    except OSError:
        pass
    try:
        ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK: 1 ns
    except (OSError, AttributeError):
        pass
    gc.freeze()
    gc.set_threshold(50_000, 50, 100)


def parent_death_signal():
    """A function that makes the calling process get SIGKILL when the thread that started it ends (Linux's
    PR_SET_PDEATHSIG; None elsewhere). Looked up here, in the parent: it may then run in a preexec_fn, between
    fork and exec, where a ctypes lookup is not safe."""
    if sys.platform != "linux":
        return None
    import ctypes
    import signal

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    return lambda: prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def realtime_thread() -> None:
    """The calling thread at a real-time round-robin priority, where allowed (Linux: per thread)."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
    except (OSError, AttributeError):
        pass


class CpuClaim:
    """One CPU of this process's affinity set, held by a lock file until close() (or the process's end) so that
    the lockstep pairs running side by side on one machine (pytest workers, a campaign's runs) each take a
    different one; `cpu` is None when every CPU is taken already, or where there is no sched_setaffinity.

    Why pin at all: in lockstep the simulator and the firmware never run at once, each blocked on the other, so
    one CPU loses nothing; and a process woken on the CPU that woke it skips the idle CPU's wake-up (an
    inter-processor interrupt, and in a VM the hypervisor's) at each of the two hand-overs of every control
    cycle. Measured on a 2-CPU VM, 30 s of lockstep swimming, interleaved runs: real-time factor ~25x with both on
    one CPU against ~19.5x free."""

    def __init__(self, folder: Path | None = None) -> None:
        self.cpu: int | None = None
        self._fd: int | None = None
        if not hasattr(os, "sched_setaffinity"):
            return
        import fcntl
        import tempfile

        folder = folder or Path(tempfile.gettempdir()) / f"crankfish-cpu-{os.getuid()}"  # the machine's runs
        folder.mkdir(exist_ok=True)
        for cpu in sorted(os.sched_getaffinity(0)):
            fd = os.open(folder / f"cpu{cpu}.lock", os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self.cpu, self._fd = cpu, fd
            return

    def pin(self, pid: int = 0) -> None:
        """Put a process (or, with 0, the calling thread) on the claimed CPU; nothing without one."""
        if self.cpu is not None:
            try:
                os.sched_setaffinity(pid, {self.cpu})
            except OSError:
                pass

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # the lock goes with the descriptor
            self._fd = None

    __del__ = close  # a simulator whose start failed half way lets its CPU go too


def make_device(kind: str, ids: tuple[int, ...] = (1, 2), faults: tuple[str, ...] = (), heading_deg: float = 0.0,
                baud_code: int | None = None):
    """A servo bus ("bus") or a BNO055 ("imu") with its SIM_* parameters."""
    from hil_sim.params import SimParams

    params = SimParams()
    params.update(faults)
    if kind == "bus":
        from hil_sim.servo_bus import ServoBus

        bus = ServoBus(ids, params)
        if baud_code is not None:
            for servo in bus.servos:
                servo.table.set("BAUD_RATE", baud_code)
        return bus
    if kind == "imu":
        from hil_sim.bno055 import EmulatedBno055

        return EmulatedBno055(params, heading_deg=heading_deg)
    raise ValueError(f"device: {kind!r} is not bus or imu")


def _resolve(device: Any, path: str) -> tuple[Any, str]:
    obj = device
    parts = path.split(".")
    for part in parts[:-1]:
        obj = getattr(obj, part)
    return obj, parts[-1]


def _serve_in_process(kind: str, link: str, options: dict, conn) -> None:
    """The child: the device on its pty, its loop in this process's only busy thread; requests from the
    parent (set a SIM parameter, read or call an attribute) are taken between two turns of the loop."""
    server = DeviceServer(make_device(kind, **options), link, kind, realtime=True)
    server.start()
    conn.send(("ready", server.pty.slave_path))
    try:
        while True:
            if not conn.poll(0.2):
                if server.error is not None:
                    break
                continue
            request = conn.recv()
            if request[0] == "stop":
                break
            try:
                with server.lock:
                    if request[0] == "set_param":
                        reply = server.device.params.set(request[1], request[2])
                    elif request[0] == "get":
                        obj, name = _resolve(server.device, request[1])
                        reply = getattr(obj, name)
                    else:  # ("call", "servos.0.table.set", args)
                        obj, name = _resolve(server.device, request[1])
                        reply = getattr(obj, name)(*request[2])
                conn.send(("ok", reply))
            except Exception as exc:  # noqa: BLE001 - reported to the parent
                conn.send(("error", repr(exc)))
    finally:
        try:
            server.stop()
        except RuntimeError as exc:
            conn.send(("error", str(exc)))


_CTX: list = []


def _context():
    """A fork server with the emulators imported: each device process is forked from that clean, single-
    threaded server (no threads or locks of the caller inherited), in tens of milliseconds."""
    if not _CTX:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["hil_sim.server", "hil_sim.servo_bus", "hil_sim.bno055"])
        _CTX.append(ctx)
    return _CTX[0]


class DeviceProcess:
    """A device emulator in a process of its own, on a pty published at `link`. `set_param(name, value)`,
    `get("battery.voltage_v")` and `call("set_heading_deg", 30.0)` reach the device; always `stop()` it."""

    def __init__(self, kind: str, link: str | os.PathLike[str], timeout_s: float = 30.0, **options: Any):
        ctx = _context()
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve_in_process, args=(kind, str(link), options, child), daemon=True)
        self.proc.start()
        self.link = str(link)
        if not self._conn.poll(timeout_s):
            self.stop()
            raise RuntimeError(f"{kind} emulator process did not start within {timeout_s} s")
        status, self.slave_path = self._conn.recv()
        if status != "ready":
            self.stop()
            raise RuntimeError(f"{kind} emulator process failed: {self.slave_path}")

    @property
    def path(self) -> str:
        return self.link

    def _ask(self, *request: Any, timeout_s: float = 10.0) -> Any:
        self._conn.send(request)
        if not self._conn.poll(timeout_s):
            raise TimeoutError(f"the emulator process did not answer {request[0]} within {timeout_s} s")
        status, reply = self._conn.recv()
        if status != "ok":
            raise RuntimeError(f"emulator process: {reply}")
        return reply

    def set_param(self, name: str, value: float) -> float:
        return self._ask("set_param", name, value)

    def get(self, path: str) -> Any:
        return self._ask("get", path)

    def call(self, path: str, *args: Any) -> Any:
        return self._ask("call", path, args)

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc.is_alive():
            try:
                self._conn.send(("stop",))
            except (OSError, ValueError):
                pass
            self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout_s)
        self._conn.close()

    def __enter__(self) -> DeviceProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
