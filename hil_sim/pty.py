"""A raw pseudo-terminal pair for one emulated device.

The emulator owns the master side and keeps its own slave fd open for its whole life: otherwise every
client close (and DynamixelSDK's setBaudRate, which reopens the port) makes the master fail with EIO. The
slave is made raw at once, so clients that set no termios themselves (MicroPython unix, os.open) do not meet
ICANON/ECHO/ICRNL. The slave can be published under a stable name as a symlink.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import struct
import termios
import time
import tty
from pathlib import Path

COUNT_MASK = (1 << 30) - 1  # byte counts wrap at 30 bits, as the lockstep firmware's do
SLAVE_QUEUE_MAX = 4000  # a tty's input queue holds 4096 bytes (N_TTY_BUF_SIZE): no more can be waited for

# termios speed constants -> bit/s (for a device that wants to see the client's baud rate)
_SPEEDS = {getattr(termios, f"B{b}"): b for b in (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000)
           if hasattr(termios, f"B{b}")}  # others (38400, the pty's default; custom rates): unknown, None


class _Channel:
    """The emulator's end of a byte channel: a non-blocking fd `master` to read and wait on."""

    master: int
    read_total = 0  # bytes read, 30 bits wrapping (the lockstep clock's counts are compared with it)

    def wait_readable(self, timeout_s: float) -> bool:
        ready, _, _ = select.select([self.master], [], [], max(0.0, timeout_s))
        return bool(ready)

    def read(self, n: int = 4096) -> bytes:
        try:
            data = os.read(self.master, n)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # a pty with no client holding the slave open right now
                return b""
            raise
        self.read_total = (self.read_total + len(data)) & COUNT_MASK
        return data


class LinkPathError(FileExistsError):
    """A --link path that is something else than a stale link of ours: never deleted."""


def claim_link(path: Path) -> None:
    """Make room for a pty link at `path`: a symlink to a pty (/dev/pts/N, one we or another emulator left) is
    replaced; a regular file, a folder or any other symlink is refused (LinkPathError naming it)."""
    if path.is_symlink():
        target = os.readlink(path)
        if target.startswith("/dev/pts/"):
            path.unlink()
            return
        raise LinkPathError(f"{path} is a link to {target}, not a pty link of ours: not replacing it (pick another "
                            "--link path)")
    if path.exists():
        kind = "a folder" if path.is_dir() else "a file"
        raise LinkPathError(f"{path} is {kind}: not replacing it with a pty link (pick another --link path)")


class PtyLink(_Channel):
    """Master/slave pty pair; `read()` and `write()` work on the master side, never block."""

    def __init__(self, link: str | os.PathLike[str] | None = None):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        os.set_blocking(self.master, False)
        self.slave_path = os.ttyname(self.slave)
        # lockstep: writes are counted so that settle() can wait until the client's side can read them (a pty
        # passes bytes on through a kernel work queue: late under load, and the client would miss them)
        self.settling = False
        self._unsettled = 0  # bytes written since the last settle()
        self._queued_before = 0  # the slave's input queue before the first of them
        self.link: Path | None = None
        if link is not None:
            self.link = Path(link)
            self.link.parent.mkdir(parents=True, exist_ok=True)
            claim_link(self.link)
            self.link.symlink_to(self.slave_path)
        self.closed = False

    @property
    def path(self) -> str:
        """What a client opens: the symlink if one was published, else the slave's /dev/pts path."""
        return str(self.link) if self.link else self.slave_path

    def client_baud(self) -> int | None:
        """The bit rate the client set on its side (pty baud rates change nothing; this only reports them)."""
        try:
            return _SPEEDS.get(termios.tcgetattr(self.slave)[5])
        except termios.error:
            return None

    def write(self, data: bytes) -> int:
        if self.settling and not self._unsettled:
            self._queued_before = self.client_queued()
        view = memoryview(data)
        sent = 0
        while sent < len(view):
            try:
                sent += os.write(self.master, view[sent:])
            except BlockingIOError:
                select.select([], [self.master], [], 0.01)
        if self.settling:
            self._unsettled += sent
        return sent

    def write_some(self, data: bytes) -> int:
        """Write what the pty takes now, never waiting (a UART overruns the same way); the count written."""
        if self.settling and not self._unsettled:
            self._queued_before = self.client_queued()
        try:
            sent = os.write(self.master, data)
        except BlockingIOError:
            return 0
        if self.settling:
            self._unsettled += sent
        return sent

    def client_queued(self) -> int:
        """Bytes waiting in the client's input queue (FIONREAD on the slave)."""
        try:
            return struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]
        except OSError:
            return 0

    def settle(self, timeout_s: float = 1.0) -> bool:
        """Wait until every byte written since the last call can be read at the client's side (the client must
        not read meanwhile: the lockstep firmware is held at its clock request). False if they did not get
        there within timeout_s."""
        if not self._unsettled:
            return True
        want = min(self._queued_before + self._unsettled, SLAVE_QUEUE_MAX)
        self._unsettled = 0
        if self.client_queued() >= want:
            return True
        deadline = time.monotonic() + timeout_s
        while self.client_queued() < want:
            if time.monotonic() > deadline:
                return False
            os.sched_yield()  # the kernel's work queue needs the CPU, perhaps this one
        return True

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.slave_path:
            self.link.unlink()  # ours still (not replaced by another emulator meanwhile)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FifoPair(_Channel):
    """The lockstep clock's channel: two FIFOs in `folder`. The client writes requests into `request_path`
    and reads replies from `reply_path`; this side holds both open read-write (Linux: that never blocks, and
    the client's own opens then do not wait either). Same read/write/wait_readable as PtyLink."""

    def __init__(self, folder: str | os.PathLike[str], name: str):
        folder = Path(folder)
        self.request_path = folder / f"{name}.req"
        self.reply_path = folder / f"{name}.rep"
        for path in (self.request_path, self.reply_path):
            if path.exists() or path.is_symlink():
                path.unlink()
            os.mkfifo(path)
        self.master = os.open(self.request_path, os.O_RDWR | os.O_NONBLOCK)  # what select() waits on
        self._reply = os.open(self.reply_path, os.O_RDWR)
        self.closed = False

    @property
    def paths(self) -> list[str]:
        return [str(self.request_path), str(self.reply_path)]

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        sent = 0
        while sent < len(view):
            sent += os.write(self._reply, view[sent:])
        return sent

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for fd in (self.master, self._reply):
            try:
                os.close(fd)
            except OSError:
                pass
        for path in (self.request_path, self.reply_path):
            if path.exists():
                path.unlink()
