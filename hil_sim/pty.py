"""A raw pseudo-terminal pair for one emulated device.

The emulator owns the master side and keeps its own slave fd open for its whole life: otherwise every
client close (and DynamixelSDK's setBaudRate, which reopens the port) makes the master fail with EIO. The
slave is made raw at once, so clients that set no termios themselves (MicroPython unix, os.open) do not meet
ICANON/ECHO/ICRNL. The slave can be published under a stable name as a symlink.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import tty
from pathlib import Path

# termios speed constants -> bit/s (for a device that wants to see the client's baud rate)
_SPEEDS = {getattr(termios, f"B{b}"): b for b in (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000)
           if hasattr(termios, f"B{b}")}  # others (38400, the pty's default; custom rates): unknown, None


class _Channel:
    """The emulator's end of a byte channel: a non-blocking fd `master` to read and wait on."""

    master: int

    def wait_readable(self, timeout_s: float) -> bool:
        ready, _, _ = select.select([self.master], [], [], max(0.0, timeout_s))
        return bool(ready)

    def read(self, n: int = 4096) -> bytes:
        try:
            return os.read(self.master, n)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # a pty with no client holding the slave open right now
                return b""
            raise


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
        view = memoryview(data)
        sent = 0
        while sent < len(view):
            try:
                sent += os.write(self.master, view[sent:])
            except BlockingIOError:
                select.select([], [self.master], [], 0.01)
        return sent

    def write_some(self, data: bytes) -> int:
        """Write what the pty takes now, never waiting (a UART overruns the same way); the count written."""
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0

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
