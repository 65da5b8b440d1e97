"""`machine` for the MicroPython unix port, so the SIL runs the code a board runs (firmware_py/hal/board.py):
UART over a pseudo-terminal and Pin, with the half-duplex DYNAMIXEL line modelled. MicroPython code, put on
MICROPYPATH by the SIL (`machine` is an extensible built-in: this file extends it; mem32, idle... stay).

CRANKFISH_MACHINE names a JSON file: {"uarts": {"<id>": "/dev/pts/N", ...}, "half_duplex": {"uart": <id>,
"dir_pin": "<name>"}, "log": path or null}. On the half-duplex UART, as on a board with a tri-state buffer:
bytes written while the direction pin says receive (0) never reach the line, and bytes that arrive while it
says transmit (1) are lost (a servo reply that starts before the master let go of the line, Return Delay Time
after the request). Both are counted (UART.lost_tx, UART.lost_rx) and written to "log" as they happen. A
reply waiting in the pty when the pin is released is lost only if the master held the line longer than the
request's wire time (+ RELEASE_SLACK_US) in the board's own time: time the host spent running other processes
is not counted (Linux schedstat), so a busy host does not turn a prompt release into a late one.
"""

import json
import os
import select
import sys
import termios
import time

_path = sys.path
sys.path = []
try:
    from machine import *  # noqa: F403 (the built-in's names: mem8/16/32, idle, ...)
finally:
    sys.path = _path

_VTIME, _VMIN = 5, 6


def _config():
    path = os.getenv("CRANKFISH_MACHINE")
    if not path:
        raise OSError("machine shim: CRANKFISH_MACHINE names no config")
    with open(path) as f:
        return json.load(f)


_CONFIG = _config()
_HALF = _CONFIG.get("half_duplex") or {}
_PINS = {}  # name -> Pin
_UARTS = []
_logged = [time.ticks_ms() - 1000]


RELEASE_SLACK_US = 50  # a master's code between the write's end and the pin (a board: a few us)


_SCHEDSTAT = []  # /proc/self/schedstat, opened once (read twice a cycle on the half-duplex line)


def _runqueue_ns():
    """Time this process has spent runnable but not running (Linux schedstat), 0 where it cannot be read."""
    try:
        if not _SCHEDSTAT:
            _SCHEDSTAT.append(open("/proc/self/schedstat"))
        f = _SCHEDSTAT[0]
        f.seek(0)
        return int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return 0


def _report():
    """The losses so far into the config's "log" (at most every 200 ms: the firmware is killed, not exited), and
    the watchdog's figures under "wdt"."""
    path = _CONFIG.get("log")
    now = time.ticks_ms()
    if not path or time.ticks_diff(now, _logged[0]) < 200:
        return
    _logged[0] = now
    out = {str(u.id): {"lost_tx": u.lost_tx, "lost_rx": u.lost_rx} for u in _UARTS}
    if _WDTS:
        w = _WDTS[0]
        out["wdt"] = {"timeout_ms": w.timeout_ms, "feeds": w.feeds, "late_feeds": w.late_feeds,
                      "longest_gap_ms": w.longest_gap_ms}
    with open(path, "w") as f:
        f.write(json.dumps(out))


PWRON_RESET, HARD_RESET, WDT_RESET, DEEPSLEEP_RESET, SOFT_RESET = 1, 2, 3, 4, 5
_WDTS = []


def reset_cause():
    """Power-on, as a board that was just flashed (CRANKFISH_RESET_CAUSE sets another, as a number)."""
    try:
        return int(os.getenv("CRANKFISH_RESET_CAUSE") or PWRON_RESET)
    except ValueError:
        return PWRON_RESET


class WDT:
    """machine.WDT: it cannot reset the process it runs in, so it counts instead: every feed, and each that came
    later than `timeout` ms after the one before (a board would have reset there), in the log's "wdt"."""

    def __init__(self, id=0, timeout=5000):
        self.timeout_ms = timeout
        self.feeds = 0
        self.late_feeds = 0
        self.longest_gap_ms = 0
        self._last = time.ticks_ms()
        _WDTS.append(self)
        _report()

    def feed(self):
        now = time.ticks_ms()
        gap = time.ticks_diff(now, self._last)
        self._last = now
        self.feeds += 1
        if gap > self.longest_gap_ms:
            self.longest_gap_ms = gap
        if gap > self.timeout_ms:
            self.late_feeds += 1
        _report()


class Pin:
    IN = 0
    OUT = 1
    PULL_UP = 1
    PULL_DOWN = 2

    def __init__(self, name, mode=-1, pull=-1, value=None):
        self.name = name
        self._value = 0
        _PINS[name] = self
        if value is not None:
            self.value(value)

    def value(self, v=None):
        if v is None:
            return self._value
        v = 1 if v else 0
        was = self._value
        self._value = v
        if was != v and self.name == _HALF.get("dir_pin"):
            for uart in _UARTS:
                if uart.half_duplex:
                    uart._direction(v)
        return None

    def on(self):
        self.value(1)

    def off(self):
        self.value(0)

    def __call__(self, v=None):
        return self.value(v)


class UART:
    def __init__(self, uart_id, baudrate=9600, bits=8, parity=None, stop=1, tx=None, rx=None, timeout=0,
                 timeout_char=0, rxbuf=256, txbuf=256, **kwargs):
        path = _CONFIG["uarts"].get(str(uart_id))
        if path is None:
            raise ValueError("UART(" + str(uart_id) + ") does not exist on this board")
        self.id = uart_id
        self.baudrate = baudrate
        self._f = open(path, "r+b")
        fd = self._f.fileno()
        termios.setraw(fd)
        attr = termios.tcgetattr(fd)
        attr[6][_VMIN] = 0
        attr[6][_VTIME] = 0
        termios.tcsetattr(fd, termios.TCSANOW, attr)
        self._poll = select.poll()
        self._poll.register(self._f, select.POLLIN)
        self._buf = bytearray(rxbuf)  # the driver's receive ring, as a board's rxbuf
        self._head = 0
        self._count = 0
        self._scratch = bytearray(64)
        self.half_duplex = _HALF.get("uart") == uart_id
        self._transmit = False
        self.lost_tx = 0
        self.lost_rx = 0
        self._tx_end_us = None  # when the last write on the half-duplex line ended, and its wire time
        self._tx_wait_ns = 0
        self._tx_wire_us = 0
        if self.half_duplex:  # the buffer's direction input: receive until the pin drives it (pulled down)
            pin = _PINS.get(_HALF.get("dir_pin"))
            self._transmit = pin is not None and pin._value == 1
        _UARTS.append(self)

    def _direction(self, transmit):
        if not transmit and self._transmit and self._released_in_time():
            self._transmit = False  # on the line, the reply waiting in the pty started after the release: heard
        if not transmit:
            self._pull()  # what came while the line was ours was heard by nobody: drop it
        self._transmit = transmit

    def _released_in_time(self):
        """True if the master let go of the line before a reply to its last write could have started, in the
        board's own time: the wall time since the write less the time this process waited for a CPU (a busy host
        preempting it is not the board holding the line) within the request's wire time plus RELEASE_SLACK_US."""
        if self._tx_end_us is None:
            return False
        now_us = time.ticks_us()
        held_us = time.ticks_diff(now_us, self._tx_end_us) - (_runqueue_ns() - self._tx_wait_ns) // 1000
        self._tx_end_us = None
        return held_us <= self._tx_wire_us + RELEASE_SLACK_US

    def _pull(self):
        """Move what the pty has into the receive ring (or drop it while transmitting on a half-duplex line)."""
        while self._poll.poll(0):
            n = self._f.readinto(self._scratch) or 0
            if not n:
                return
            if self.half_duplex and self._transmit:
                self.lost_rx += n
                _report()
                continue
            buf = self._buf
            size = len(buf)
            for k in range(n):
                if self._count == size:
                    self.lost_rx += 1  # an overrun: the ring is full
                    continue
                buf[(self._head + self._count) % size] = self._scratch[k]
                self._count += 1

    def any(self):
        self._pull()
        return self._count

    def readinto(self, buf, nbytes=-1):
        self._pull()
        n = len(buf) if nbytes < 0 or nbytes > len(buf) else nbytes
        if n > self._count:
            n = self._count
        if not n:
            return None  # as a board's UART on timeout
        ring = self._buf
        size = len(ring)
        for k in range(n):
            buf[k] = ring[self._head]
            self._head = (self._head + 1) % size
        self._count -= n
        return n

    def read(self, nbytes=-1):
        out = bytearray(self.any() if nbytes < 0 else nbytes)
        n = self.readinto(out)
        return bytes(out[:n]) if n else None

    def write(self, data):
        n = len(data)
        if self.half_duplex and not self._transmit:
            self.lost_tx += n  # the buffer does not drive the line: the servos hear nothing
            _report()
            return n
        sent = 0
        while sent < n:
            sent += self._f.write(data[sent:] if sent else data) or 0
        if self.half_duplex:
            self._tx_wait_ns = _runqueue_ns()
            self._tx_end_us = time.ticks_us()  # after the schedstat read: its own time is not the master's hold
            self._tx_wire_us = n * 10 * 1000000 // self.baudrate
        return n

    def flush(self):
        return None  # a pty takes the bytes at once: they are "out"

    def txdone(self):
        return True

    def deinit(self):
        self._f.close()
