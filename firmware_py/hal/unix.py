"""HAL for the MicroPython unix port and CPython: pty paths (raw, VMIN = VTIME = 0, select.poll), a system
clock, a lockstep clock over the simulator's clock FIFOs, and parameter files on the host filesystem."""

import select
import struct
import sys
import termios
import time

_MICROPYTHON = sys.implementation.name == "micropython"
_MASK = (1 << 30) - 1
_VTIME, _VMIN = 5, 6  # Linux c_cc indexes (MicroPython's termios has no constants for them)


# ticks_diff(a, b), ticks_add(a, b) on the 30-bit tick circle, as time.ticks_diff / ticks_add on a board: viper
# where the runtime has the emitter (the lockstep clock's, several a cycle), else bytecode
try:
    from firmware_py.viper import ticks30_add as ticks_add
    from firmware_py.viper import ticks30_diff as ticks_diff
except (ImportError, SyntaxError, NameError):
    from firmware_py.loops import ticks30_add as ticks_add
    from firmware_py.loops import ticks30_diff as ticks_diff


def make_raw(fd):
    if _MICROPYTHON:
        termios.setraw(fd)
    else:
        import tty

        tty.setraw(fd)
    attr = termios.tcgetattr(fd)
    attr[6][_VMIN] = 0
    attr[6][_VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, attr)


class SystemClock:
    """Wall time in microseconds on a 30-bit circle (as on a 32-bit board, so wrap bugs show here too);
    `offset_us` shifts the counter (a test starts it just before the wrap)."""

    def __init__(self, offset_us=0):
        self.offset_us = offset_us
        if _MICROPYTHON:
            self._t0 = time.ticks_us()
        else:
            self._t0 = time.monotonic_ns() // 1000

    def ticks_us(self):
        if _MICROPYTHON:
            return (time.ticks_diff(time.ticks_us(), self._t0) + self.offset_us) & _MASK
        return (time.monotonic_ns() // 1000 - self._t0 + self.offset_us) & _MASK

    ticks_diff = staticmethod(ticks_diff)
    ticks_add = staticmethod(ticks_add)

    def cpu_us(self):
        """Wall time for measuring CPU use (the same clock here)."""
        return self.ticks_us()

    def sleep_until(self, t_us):
        while True:
            left = ticks_diff(t_us, self.ticks_us())
            if left <= 0:
                return
            if _MICROPYTHON:
                time.sleep_us(min(left, 100000))
            else:
                time.sleep(min(left, 100000) / 1e6)

    def wait_readable(self, port, timeout_us):
        return port.poll_ms(max(0, timeout_us // 1000) if timeout_us > 1000 else 1)


class LockstepClock:
    """Sim time, owned by the plant. `sleep_until(t)` sends b'T' + u64 t (us) to the simulator and blocks
    until it answers b't' + u64 now; meanwhile it has advanced the physics to t and answered every device
    request made before. Nothing here ever sleeps on wall time (docs/design.md §1).

    The channel is a pair of FIFOs (requests to the simulator, replies from it; the simulator holds both
    open, so these opens do not block): a pipe write costs a microsecond, a pty write fifteen.

    A request also carries, for each port in PORT_SLOTS, how many bytes the firmware has written to it (u32,
    30 bits, wrapping): a pty passes bytes on through a kernel work queue, so without the count the simulator
    could read its side before a request written just before the clock request had got there (late under
    load, and the run no longer the same run twice). Request: 'T'|'W' + u64 target + 3 x u32; reply 't' + u64."""

    PORT_SLOTS = ("dxl", "imu", "link")

    def __init__(self, paths, offset_us=0):
        request_path, reply_path = paths
        self.offset_us = offset_us  # the tick counter reads sim time + offset (a test crosses the wrap)
        if _MICROPYTHON:
            self._out = open(request_path, "wb")
            self._in = open(reply_path, "rb")
        else:
            self._out = open(request_path, "wb", buffering=0)
            self._in = open(reply_path, "rb", buffering=0)
        self._req = bytearray(21)
        self._req[0] = 0x54  # 'T'
        self._rep = bytearray(9)
        self._mv = memoryview(self._rep)
        self._views = [self._mv[k:] for k in range(9)]
        self.now_us = 0  # full sim time (not wrapped)
        self._wall = SystemClock()
        self._sync(0)

    def cpu_us(self):
        """Wall time (not sim time), to measure how long a cycle's work takes."""
        return self._wall.ticks_us()

    def ticks_us(self):
        return (self.now_us + self.offset_us) & _MASK

    ticks_diff = staticmethod(ticks_diff)
    ticks_add = staticmethod(ticks_add)

    def watch(self, name, port):
        """Count this port's bytes in every request (ports named outside PORT_SLOTS are not counted): the port
        keeps its count in the request buffer as it sends."""
        if name in self.PORT_SLOTS:  # (the port is new: its count, 0, is in the request already)
            port.count_buf = self._req
            port.count_at = 9 + 4 * self.PORT_SLOTS.index(name)

    def _sync(self, target_us, until_io=False):
        self._req[0] = 0x57 if until_io else 0x54  # 'W': stop early when a device reply arrives
        struct.pack_into("<Q", self._req, 1, target_us)  # the ports' counts follow, kept there by the ports
        self._out.write(self._req)
        got = 0
        while got < 9:
            n = self._in.readinto(self._views[got])  # blocks until the simulator answers
            if not n:
                raise OSError("lockstep clock: the simulator closed the channel")
            got += n
        if self._rep[0] != 0x74:  # 't'
            raise OSError("lockstep clock: bad reply")
        self.now_us = int.from_bytes(self._views[1], "little")  # u64 (a small int on the unix port); no tuple

    def sleep_until(self, t_us):
        """t_us is a 30-bit tick; advance to it (it is at most half a circle ahead)."""
        ahead = ticks_diff(t_us, self.ticks_us())
        if ahead > 0:
            self._sync(self.now_us + ahead)

    def wait_readable(self, port, timeout_us):
        """Advance sim time until the port has data or the timeout passes: the simulator stops at the
        first device reply it delivers ('W' request), so this is one round trip per reply."""
        end = self.now_us + timeout_us
        while True:
            if port.poll_ms(0):
                return True
            if self.now_us >= end:
                return False
            self._sync(end, True)


class PtyPort:
    """A pty slave (or any tty path) opened raw and non-blocking."""

    def __init__(self, path, clock):
        self.clock = clock
        self.sent = 0  # bytes written, 30 bits wrapping (the lockstep clock tells the simulator)
        self.count_buf = None  # where a lockstep clock's request carries the count (LockstepClock.watch)
        self.count_at = 0
        self._f = open(path, "r+b", buffering=0) if not _MICROPYTHON else open(path, "r+b")
        make_raw(self._f.fileno())
        self._poll = select.poll()
        self._poll.register(self._f, select.POLLIN)
        self._ipoll = getattr(self._poll, "ipoll", None)
        if self._ipoll is not None:
            for _ in self._ipoll(0):  # the first ipoll allocates its result tuple: do it before heap_lock
                pass

    def send(self, data):
        """Write all of data (a bytes-like object); never calls flush (EINVAL on a pty)."""
        n = len(data)
        sent = self._f.write(data) or 0
        while sent < n:
            self._poll.poll(1)
            sent += self._f.write(data[sent:]) or 0
        self.sent = (self.sent + n) & _MASK
        if self.count_buf is not None:  # a lockstep clock's request carries the count
            struct.pack_into("<I", self.count_buf, self.count_at, self.sent)

    def recv_into(self, buf):
        """Read what is there into buf; returns a count, 0 when nothing waits (never None)."""
        n = self._f.readinto(buf)
        return n or 0

    def poll_ms(self, timeout_ms):
        if self._ipoll is not None:
            for _ in self._ipoll(timeout_ms):
                return True
            return False
        return bool(self._poll.poll(timeout_ms))

    def wait(self, timeout_us):
        """True when data is waiting, within timeout_us of (sim or wall) time."""
        return self.clock.wait_readable(self, timeout_us)
