"""Framing shared by the DYNAMIXEL and fishlink codecs: table CRC-16 and a streaming frame receiver.

No allocation after construction. Bytes come in either straight from a port (`fill(port)`, one read into the
receiver's own buffer: no copy) or by `feed()`; frames come out of `poll()`. Poll until it returns 0 before
the next fill or feed: then at most one incomplete frame is held, so one read always fits and no byte is ever
dropped for want of room. After a bad CRC the search resumes at the byte after the false start, and an
incomplete candidate (a false header of a long frame) never holds back a complete valid frame behind it.
Every byte that is not part of a delivered frame is counted in `garbage_bytes`.
"""

# the viper versions where the runtime has the emitter (MicroPython), else the bytecode loops (firmware_py.loops);
# the codecs import the CRC from here
try:
    from firmware_py.viper import copy_bytes, crc16, crc16_byte  # noqa: F401
except (ImportError, SyntaxError, NameError):
    from firmware_py.loops import copy_bytes, crc16, crc16_byte  # noqa: F401


class FrameReceiver:
    """Finds frames in a byte stream; subclasses say what a header, a length and a valid frame are.

    `max_frame` is the longest frame the receiver accepts (a header claiming more is not a frame) and `chunk`
    the room kept for one read on top of it. Counters: `frames`, `crc_errors` (complete candidates whose CRC
    failed), `garbage_bytes` (every byte dropped outside a delivered frame) and `overflows` (bytes a feed() could
    not take because the caller did not poll first: feed() returns how many it took).
    """

    HEADER_LEN = 1  # bytes needed before frame_length() can answer
    SYNC = b"\x00"  # bytes every frame starts with

    def __init__(self, max_frame, chunk=64):
        self.max_frame = max_frame
        self.capacity = max_frame + chunk
        self.chunk = chunk
        self.buf = bytearray(self.capacity)
        # one read lands here and is copied in whole (a slice store of equal length allocates nothing; one
        # memoryview per offset it could land at would be 40 bytes each)
        self._read = bytearray(chunk)
        self.r = 0  # first unconsumed byte
        self.w = 0  # one past the last byte held
        self.frame_start = 0  # the last frame found is buf[frame_start:frame_start + frame_len]
        self.frame_len = 0
        self.frames = 0
        self.crc_errors = 0
        self.garbage_bytes = 0
        self.overflows = 0

    # -- hooks -------------------------------------------------------------------------------
    def frame_length(self, i):
        """Total length of the frame whose header starts at i (HEADER_LEN bytes available), or -1 if the
        header is impossible (or claims more than max_frame)."""
        raise NotImplementedError

    def frame_ok(self, i, n):
        """True if buf[i:i + n] is a valid frame (its CRC matches)."""
        raise NotImplementedError

    def find_sync(self, start, end):
        """Index of the first full sync in buf[start:end], else of a partial sync at its end, else -1."""
        i = self.buf.find(self.SYNC, start, end)
        if i >= 0:
            return i
        return self._partial_sync(start, end)

    def _partial_sync(self, start, end):
        """Index of the longest start of a sync that ends buf[start:end], else -1."""
        buf = self.buf
        sync = self.SYNC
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

    def _make_room(self, n):
        """Compact so that n more bytes fit if they can; held bytes beyond one frame are given up from the
        front (counted garbage), never the incoming ones."""
        if self.capacity - self.w >= n:
            return
        self._compact()
        while self.w > self.max_frame:  # the caller did not poll first: give up the oldest candidate
            self.r = 1
            self.garbage_bytes += 1
            self._compact()

    def fill(self, port):
        """One read (at most `chunk` bytes) from `port` (an object with recv_into) into the buffer; the count
        read."""
        if self.capacity - self.w < self.chunk:  # (checked here first: most reads need no room made)
            self._make_room(self.chunk)  # after it w + chunk <= capacity: the store below never resizes buf
        n = port.recv_into(self._read)
        if n:
            w = self.w
            self.buf[w:w + self.chunk] = self._read
            self.w = w + n
        return n

    def feed(self, data, n=-1, start=0):
        """Append data[start:start + n] (to its end by default); returns how many bytes it took, fewer only if
        the caller did not poll() first (the rest is counted in `overflows`, the caller may feed it again).
        A frame returned by poll() is invalid afterwards."""
        if n < 0:
            n = len(data) - start
        self._make_room(n)
        room = self.capacity - self.w
        if n > room:
            self.overflows += n - room
            n = room
        buf = self.buf
        w = self.w
        for i in range(n):
            buf[w + i] = data[start + i]
        self.w = w + n
        return n

    def _compact(self):
        r = self.r
        if r == 0:
            return
        n = self.w - r
        copy_bytes(self.buf, r, self.w, self.buf, 0)
        self.r = 0
        self.w = n

    def _complete_after(self, i, w):
        """Start of the first complete valid frame after position i, or -1: a false header of a long frame
        must not hold back the frames behind it."""
        buf = self.buf
        sync = self.SYNC
        header = self.HEADER_LEN
        j = buf.find(sync, i + 1, w)
        while j >= 0 and w - j >= header:
            n = self.frame_length(j)
            if 0 < n <= w - j and self.frame_ok(j, n):
                return j
            j = buf.find(sync, j + 1, w)
        return -1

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
                if idle:
                    self.garbage_bytes += 1
                    self.r = i + 1
                    continue
                j = self._complete_after(i, w)
                if j < 0:
                    return 0
                self.garbage_bytes += j - i  # the false header and what followed it up to the frame
                self.r = j
                continue
            if not self.frame_ok(i, n):
                self.crc_errors += 1
                self.garbage_bytes += 1
                self.r = i + 1
                continue
            self.frame_start = i
            self.frame_len = n
            self.r = i + n
            self.frames += 1
            return n
