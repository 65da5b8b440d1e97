"""Framing shared by the DYNAMIXEL and fishlink codecs: table CRC-16 and a streaming frame receiver.

No I/O and no allocation after construction: bytes go in with `feed()`, frames come out of `poll()`.
The receiver keeps unconsumed bytes in one linear buffer, so that after a bad CRC it can rescan from the
byte after the false start and recover a valid frame hidden inside a corrupt one.
"""

from firmware_py.gen.dxl_consts import CRC16_TABLE


def crc16_bytecode(buf, start, end, crc=0):
    """CRC-16/BUYPASS (poly 0x8005, init 0) of buf[start:end], continuing from `crc`."""
    table = CRC16_TABLE
    for i in range(start, end):
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ buf[i]) & 0xFF]
    return crc


try:  # the viper version where the runtime has the emitter (MicroPython), else the bytecode loop
    from firmware_py.crc_viper import crc16
except (ImportError, SyntaxError, NameError):
    crc16 = crc16_bytecode


def crc16_byte(crc, byte):
    """One CRC step; used for bytes that are covered but not stored (fishlink's CRC_EXTRA)."""
    return ((crc << 8) & 0xFFFF) ^ CRC16_TABLE[((crc >> 8) ^ byte) & 0xFF]


class FrameReceiver:
    """Finds frames in a byte stream; subclasses say what a header, a length and a valid frame are.

    Counters: `frames`, `crc_errors` (candidates whose CRC failed), `garbage_bytes` (bytes dropped outside
    any valid frame) and `overflows` (bytes dropped because the buffer was full).
    """

    HEADER_LEN = 1  # bytes needed before frame_length() can answer

    def __init__(self, capacity):
        self.buf = bytearray(capacity)
        self.capacity = capacity
        self.r = 0  # first unconsumed byte
        self.w = 0  # one past the last byte held
        self.frame_start = 0  # the last frame found is buf[frame_start:frame_start + frame_len]
        self.frame_len = 0
        self.frames = 0
        self.crc_errors = 0
        self.garbage_bytes = 0
        self.overflows = 0

    # -- hooks -------------------------------------------------------------------------------
    SYNC = b"\x00"  # bytes every frame starts with

    def frame_length(self, i):
        """Total length of the frame whose header starts at i (HEADER_LEN bytes available), or -1 if the
        header is impossible."""
        raise NotImplementedError

    def frame_ok(self, i, n):
        """True if buf[i:i + n] is a valid frame (its CRC matches)."""
        raise NotImplementedError

    def find_sync(self, start, end):
        """Index of the first full sync in buf[start:end], else of a partial sync at its end, else -1."""
        buf = self.buf
        sync = self.SYNC
        i = buf.find(sync, start, end)
        if i >= 0:
            return i
        k = len(sync) - 1
        if k > end - start:
            k = end - start
        while k > 0:
            j = end - k
            m = 0
            while m < k and buf[j + m] == sync[m]:
                m += 1
            if m == k:
                return j
            k -= 1
        return -1

    # -- stream ------------------------------------------------------------------------------
    def reset(self):
        self.r = 0
        self.w = 0
        self.frame_len = 0

    def pending(self):
        """Number of bytes held but not yet resolved into frames or garbage."""
        return self.w - self.r

    def feed(self, data, n=-1, start=0):
        """Append data[start:start + n] (to the end by default). A frame returned by poll() is invalid
        afterwards. When the buffer is full the oldest bytes are dropped and counted in `overflows`."""
        if n < 0:
            n = len(data) - start
        buf = self.buf
        if self.w + n > self.capacity:
            self._compact()
            room = self.capacity - self.w
            if n > room:
                drop = n - room
                held = self.w - self.r
                if drop <= held:
                    self.r += drop
                    self.overflows += drop
                    self._compact()
                else:
                    # more than the whole buffer arrives: keep only its newest bytes
                    self.overflows += drop
                    self.r = 0
                    self.w = 0
                    start += drop - held
                    n -= drop - held
        w = self.w
        for i in range(n):
            buf[w + i] = data[start + i]
        self.w = w + n

    def _compact(self):
        r = self.r
        if r == 0:
            return
        buf = self.buf
        n = self.w - r
        for i in range(n):
            buf[i] = buf[r + i]
        self.r = 0
        self.w = n

    def poll(self, idle=False):
        """Return the length of the next valid frame (at buf[frame_start:]) or 0 if there is none yet.

        With idle=True the line is known to be quiet (the inter-byte timeout passed): an incomplete
        candidate is then given up, its first byte dropped, and the search goes on.
        """
        while True:
            r = self.r
            w = self.w
            if r >= w:
                return 0
            i = self.find_sync(r, w)
            if i < 0:
                self.garbage_bytes += w - r
                self.r = w
                return 0
            if i > r:
                self.garbage_bytes += i - r
                self.r = i
            if w - i < self.HEADER_LEN:
                if idle:
                    self.garbage_bytes += 1
                    self.r = i + 1
                    continue
                return 0
            n = self.frame_length(i)
            if n < 0:
                self.garbage_bytes += 1
                self.r = i + 1
                continue
            if w - i < n:
                if n > self.capacity or idle:
                    self.garbage_bytes += 1
                    self.r = i + 1
                    continue
                return 0
            if not self.frame_ok(i, n):
                self.crc_errors += 1
                self.r = i + 1
                continue
            self.frame_start = i
            self.frame_len = n
            self.r = i + n
            self.frames += 1
            return n
