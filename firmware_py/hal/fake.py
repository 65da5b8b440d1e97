"""An in-memory HAL for measuring the control cycle without I/O: a wall clock whose sleeps return at once, and
ports that answer like the two servos, the BNO055 and a silent host link (firmware_py.selftest_cycle)."""

import time
from array import array

from firmware_py.dxl2_full import FullEncoder
from firmware_py.framing import crc16
from firmware_py.gen.dxl_consts import INST_PING, INST_SYNC_READ, MODEL_NUMBER

try:
    from firmware_py.viper import ticks30_add, ticks30_diff
except (ImportError, SyntaxError, NameError):
    from firmware_py.loops import ticks30_add, ticks30_diff


# _patch_state(b, p, tick, head_crcs): the two state statuses in b (motor 1's at 0, motor 2's at 29) patched in place:
# position p (and p + 2048), the servos' tick, each CRC recomputed from that of its first 15 bytes, which never change
# (head_crcs, array('H') of 2). In viper where the runtime has the emitter, in one call with
# the CRC loops inline: a servo makes its reply in its own hardware, a board's UART driver hands the bytes over from
# C, and what the fakes do in Python is charged to the cycle they measure (a cycle's reply: ~13k instructions in 2
# viper calls and a bytecode one, ~3k in this one)
try:
    import micropython

    from firmware_py.gen.dxl_consts import CRC16_TABLE

    @micropython.viper
    def _patch_state(buf, p: int, tick: int, head_crcs) -> int:
        b = ptr8(buf)  # noqa: F821
        table = ptr8(CRC16_TABLE)  # noqa: F821
        heads = ptr16(head_crcs)  # noqa: F821
        start = 0
        while start < 58:
            b[start + 15] = p & 0xFF
            b[start + 16] = (p >> 8) & 0xFF
            b[start + 17] = (p >> 16) & 0xFF
            b[start + 18] = (p >> 24) & 0xFF
            b[start + 25] = tick & 0xFF
            b[start + 26] = tick >> 8
            crc = heads[start // 29]
            i = start + 15
            while i < start + 27:
                k = ((crc >> 8) ^ b[i]) & 0xFF
                crc = (((crc << 8) & 0xFFFF) ^ ((table[2 * k] << 8) | table[2 * k + 1])) & 0xFFFF
                i += 1
            b[start + 27] = crc & 0xFF
            b[start + 28] = crc >> 8
            p += 2048
            start += 29
        return 0

except (ImportError, SyntaxError, NameError):

    def _patch_state(b, p, tick, head_crcs):
        """The two state statuses in b patched: position p (and p + 2048), the tick, each CRC recomputed from the
        CRC of its unchanging first 15 bytes (head_crcs). (In two calls: one loop would keep 13 words of locals
        and stack, a frame MicroPython puts on the heap.)"""
        _patch_one(b, 0, p, tick, head_crcs[0])
        _patch_one(b, 29, p + 2048, tick, head_crcs[1])
        return 0

    def _patch_one(b, start, p, tick, head_crc):
        b[start + 15] = p & 0xFF
        b[start + 16] = (p >> 8) & 0xFF
        b[start + 17] = (p >> 16) & 0xFF
        b[start + 18] = (p >> 24) & 0xFF
        b[start + 25] = tick & 0xFF
        b[start + 26] = tick >> 8
        crc = crc16(b, start + 15, start + 27, head_crc)
        b[start + 27] = crc & 0xFF
        b[start + 28] = crc >> 8


class FakeClock:
    """Board time that the cycles move: ticks_us() is a 30-bit microsecond tick (as time.ticks_us on a board,
    started at start_us: a test starts it near its wrap) that only sleep_until() and waits advance, or a test
    through `t`. A bench cycle sleeps to its next period, so each sees its 10 ms go by whatever the host's
    speed: telemetry, heartbeats and the servos' ticks fall due as at 100 Hz on a board. cpu_us() is the wall
    clock that times the work."""

    def __init__(self, start_us=0):
        self.t = start_us

    def ticks_us(self):
        return self.t & 0x3FFFFFFF

    # the 30-bit circle's arithmetic as a board's time module has it in C: viper here (a bytecode call each would be
    # the fake's time charged to the firmware's cycle)
    ticks_diff = staticmethod(ticks30_diff)
    ticks_add = staticmethod(ticks30_add)

    if hasattr(time, "ticks_us"):

        def cpu_us(self):
            return time.ticks_us() & 0x3FFFFFFF

    else:

        def cpu_us(self):
            return (time.monotonic_ns() // 1000) & 0x3FFFFFFF

    def sleep_until(self, t_us):
        ahead = self.ticks_diff(t_us, self.ticks_us())
        if ahead > 0:
            self.t = (self.t + ahead) & 0x3FFFFFFF  # kept below 2**30: no boxed integer on a board

    def wait_readable(self, port, timeout_us):
        """The fakes answer inside send(): a reply is there at once, or the whole wait goes by."""
        if port.pending():
            return True
        self.t = (self.t + timeout_us) & 0x3FFFFFFF
        return port.pending()


class FakePort:
    """Serves a reply chosen by the request (a whole bytes-like object, never copied); all buffers made up front.
    A reply that fits the reader's buffer is delivered in one C copy, as a UART driver's readinto does: the
    fake's own time stays out of the cycle it measures."""

    def __init__(self):
        self.cur = b""
        self.n = 0
        self.pos = 0
        self.sent = 0

    def _load(self, data, n):
        self.cur = data
        self.n = n
        self.pos = 0

    def pending(self):
        return self.pos < self.n

    def wait(self, timeout_us):
        return self.pos < self.n

    def recv_into(self, out):
        n = self.n
        if self.pos == 0 and 0 < n <= len(out) and n == len(self.cur):
            out[0:n] = self.cur  # equal lengths: a memcpy, no allocation
            self.pos = n
            return n
        k = 0
        cur = self.cur
        while self.pos < n and k < len(out):
            out[k] = cur[self.pos]
            k += 1
            self.pos += 1
        return k


class FakeServos(FakePort):
    """Two servos in velocity mode, motor 1 (and motor 2 with it) turning at about 1 Hz: torque on, Bus Watchdog
    armed, 12.6 V; they answer the firmware's cyclic indirect read (ServoMaster.STATE_ITEMS)."""

    def __init__(self, clock):
        FakePort.__init__(self)
        self.clock = clock
        enc = FullEncoder(128)
        # load 0, velocity 262 (1 Hz), position 0, torque 1, hardware error 0, watchdog 25, 30 C, 12.6 V, tick
        state = bytes((0, 0, 6, 1, 0, 0, 0, 0, 0, 0, 1, 0, 25, 30, 126, 0, 0, 0))
        n1 = enc.status(1, 0, state, 18)
        a = bytes(enc.buf[:n1])
        n2 = enc.status(2, 0, state, 18)
        self.state_reply = bytearray(a + bytes(enc.buf[:n2]))  # patched in place at each read
        self.state_len = len(self.state_reply)
        if self.state_len != 58:  # _patch_state's layout: two statuses of 29 bytes
            raise ValueError("state reply: " + str(self.state_len) + " bytes, not 58")
        self.head_crcs = array("H", (crc16(self.state_reply, 0, 15, 0), crc16(self.state_reply, 29, 44, 0)))
        self.ping = [None, None, None]
        self.empty = [None, None, None]
        for dxl_id in (1, 2):
            n = enc.status(dxl_id, 0, bytes((MODEL_NUMBER & 0xFF, MODEL_NUMBER >> 8, 52)), 3)
            self.ping[dxl_id] = bytes(enc.buf[:n])
            n = enc.status(dxl_id, 0, b"", 0)
            self.empty[dxl_id] = bytes(enc.buf[:n])
        self.pos1 = 0
        self._us = 0
        self._last = clock.ticks_us()

    def send(self, data):
        """(Its frame, and _state's, within the 11 words MicroPython keeps off the heap: the fakes are the
        benchmark's instrument, and a heap frame here is time it would charge the firmware.)"""
        self.sent += 1
        inst = data[7]
        if inst == INST_SYNC_READ:
            self._state()
        elif inst == INST_PING:
            r = self.ping[data[4]]
            self._load(r, len(r))
        elif data[4] != 0xFE:
            r = self.empty[data[4]]
            self._load(r, len(r))

    def _state(self):
        """The state reply, patched: motor 1 turns at about 1 Hz, 41 pulses per 10 ms cycle (motor 2 with it, in
        phase: its register counts from its homing offset, 2048)."""
        self.pos1 += 41
        self.cur = self.state_reply  # (_load's three stores here: a bytecode call less of the fakes' time in the cycle)
        self.n = self.state_len
        self.pos = 0
        now = self.clock.t & 0x3FFFFFFF  # the fake clock's own tick (its ticks_us() would be a bytecode call)
        # the servo's own ms clock (Realtime Tick), kept below 2**30 (no boxed integer)
        self._us = (self._us + self.clock.ticks_diff(now, self._last)) % 32768000
        self._last = now
        # no tuples: the fake allocates nothing, so what is measured is the firmware's own allocation
        _patch_state(self.state_reply, self.pos1, (self._us // 1000) & 0x7FFF, self.head_crcs)


class FakeImu(FakePort):
    """A BNO055 whose heading jitters by one LSB (1/16 deg) from read to read with the gyro at 0: a live sensor
    (not frozen) that agrees with its gyro (not disturbed), whatever the time between reads."""

    def __init__(self):
        FakePort.__init__(self)
        self.read4 = bytearray((0xBB, 4, 0x00, 0x00, 0x40, 0x01))
        self.heading = 0x140
        self.chip = bytes((0xBB, 1, 0xA0))
        self.calib = bytes((0xBB, 1, 0xFF))
        self.ack = bytes((0xEE, 0x01))

    def send(self, data):
        self.sent += 1
        if data[1] == 0x01:
            if data[3] == 4:  # the cyclic read: answered without _load's call (the fakes' time is the cycle's)
                self.heading ^= 1
                self.read4[4] = self.heading & 0xFF
                self.read4[5] = self.heading >> 8
                self.cur = self.read4
                self.n = 6
                self.pos = 0
                return
            elif data[2] == 0x00:
                r = self.chip
            else:
                r = self.calib
        elif data[2] == 0x3F and data[4] == 0x20:
            return  # reset: no answer
        else:
            r = self.ack
        self._load(r, len(r))


class FakeLink(FakePort):
    def send(self, data):
        self.sent += len(data)


class FakeStorage:
    def load(self):
        return None, None

    def describe(self):
        return "no params file"

    def set_aside(self):
        return None

    def save(self, values):
        pass

    def remove(self):
        pass


class FakeKeyFile:
    """A key "on the board" (None: no key file)."""

    def __init__(self, key=None):
        self.key = key

    def load(self):
        return self.key, None

    def save(self, key):
        self.key = key

    def remove(self):
        self.key = None


class FakeHal:
    def __init__(self, key=None):
        self.clock = FakeClock()
        self.storage = FakeStorage()
        self.key_file = FakeKeyFile(key)
        self.link_state = FakeStorage()
        self.crash_store = FakeStorage()
        self.wdt = None
        self.resets = 0
        self.ports = {"dxl": FakeServos(self.clock), "imu": FakeImu(), "link": FakeLink()}

    def open_port(self, name):
        return self.ports[name]

    def reset(self):
        self.resets += 1

    def reset_cause(self):
        return None
