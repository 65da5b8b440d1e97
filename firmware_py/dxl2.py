"""DYNAMIXEL Protocol 2.0 codec for MicroPython: the instructions the fish's master sends, and the decoder of
status (and instruction) packets. The rest of the protocol (status packets, sync write, bulk read, fast reads,
...) is firmware_py.dxl2_full, which the fish does not import.

Both work in buffers allocated once, at construction, and allocate nothing afterwards (the tests run them
under `micropython.heap_lock()`). Encoders return the packet length `n`; the bytes are `enc.buf[:n]`, and
`enc.view(n)` is a pre-sliced memoryview of them for the UART. Byte stuffing follows the e-Manual: after
every FF FF FD in the instruction..parameters region an extra FD is sent; LENGTH and the CRC cover the
stuffed bytes. Fast Sync/Bulk Read replies (status with ID 0xFE) are never stuffed.

    enc = InstructionEncoder()
    n = enc.bulk_write(ids, addresses, sizes, goals, 2)
    port.send(enc.view(n))
    rx = Dxl2Receiver()
    rx.feed(chunk, k)
    if rx.poll_packet():
        rx.id, rx.error, rx.param_i32(0)
"""

from firmware_py.framing import FrameReceiver, copy_bytes, crc16
from firmware_py.gen.dxl_consts import (
    BROADCAST_ID,
    INST_BULK_WRITE,
    INST_FAST_SYNC_READ,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_STATUS,
    INST_SYNC_READ,
    INST_WRITE,
    MAX_ID,
)

_PATTERN = b"\xff\xff\xfd"
_SYNC = b"\xff\xff\xfd\x00"


def u32(b, i):
    return b[i] | (b[i + 1] << 8) | (b[i + 2] << 16) | (b[i + 3] << 24)


def _check_int(value, lo, hi, name):
    if not isinstance(value, int) or value < lo or value > hi:
        raise ValueError(name)


def stuff_in_place(buf, start, end, capacity):
    """Insert FD after each FF FF FD in buf[start:end]; return the new end. ValueError if it overflows."""
    i = buf.find(_PATTERN, start, end)
    while i >= 0:
        if end >= capacity:
            raise ValueError("packet: stuffed length exceeds the buffer")
        j = end
        while j > i + 3:
            buf[j] = buf[j - 1]
            j -= 1
        buf[i + 3] = 0xFD
        end += 1
        i = buf.find(_PATTERN, i + 4, end)
    return end


# the viper versions where the runtime has the emitter, else the bytecode loops; u16, i16 and i32 (little-endian
# reads of a packet's bytes) are the status decoders' too; the master's cyclic read takes its clean statuses with
# dxl_status_at and dxl_state_take, and its goal write is patched by dxl_goals_patch: all imported from here
try:
    from firmware_py.viper import (  # noqa: F401
        dxl_frame_at,
        dxl_goals_patch,
        dxl_state_take,
        dxl_status_at,
        i16,
        i32,
        u16,
        unstuff_copy,
    )
except (ImportError, SyntaxError, NameError):
    from firmware_py.loops import (  # noqa: F401
        dxl_frame_at,
        dxl_goals_patch,
        dxl_state_take,
        dxl_status_at,
        i16,
        i32,
        u16,
        unstuff_copy,
    )


class InstructionEncoder:
    """Builds instruction (and, for emulators and tests, status) packets into one buffer."""

    def __init__(self, capacity=128):
        self.capacity = capacity
        self.buf = bytearray(capacity)
        self._mv = memoryview(self.buf)
        self._views = {}  # length -> view, made at its first use (129 made up front were 5 KiB; a master uses few)

    def view(self, n):
        """The first n bytes of the buffer; allocates only the first time a length is asked for."""
        v = self._views.get(n)
        if v is None:
            if not 0 <= n <= self.capacity:
                raise ValueError("n: must be 0.." + str(self.capacity))
            v = self._mv[:n]
            self._views[n] = v
        return v

    # -- packet frame -------------------------------------------------------------------------
    def _begin(self, dxl_id, instruction, broadcast_ok=True):
        hi = BROADCAST_ID if broadcast_ok else MAX_ID
        if not isinstance(dxl_id, int) or dxl_id < 0 or dxl_id > hi or dxl_id == 253:
            raise ValueError("id: must be 0..252 or 254 (broadcast)" if broadcast_ok else "id: must be 0..252")
        b = self.buf
        b[0] = 0xFF
        b[1] = 0xFF
        b[2] = 0xFD
        b[3] = 0x00
        b[4] = dxl_id
        b[7] = instruction
        return 8

    def _room(self, end, extra):
        if end + extra + 2 > self.capacity:
            raise ValueError("packet: too long for the encoder buffer")

    def _put(self, end, value, size, name):
        """Write `value` little-endian in `size` bytes (signed or unsigned range accepted)."""
        if size == 1:
            _check_int(value, -128, 255, name)
        elif size == 2:
            _check_int(value, -32768, 65535, name)
        elif size == 4:
            if not isinstance(value, int) or (value >> 16) < -32768 or (value >> 16) > 65535:
                raise ValueError(name)
        else:
            raise ValueError("size: must be 1, 2 or 4")
        self._room(end, size)
        b = self.buf
        b[end] = value & 0xFF
        if size > 1:
            b[end + 1] = (value >> 8) & 0xFF
        if size > 2:
            b[end + 2] = (value >> 16) & 0xFF
            b[end + 3] = (value >> 24) & 0xFF
        return end + size

    def _u16(self, end, value, name):
        _check_int(value, 0, 65535, name)
        self._room(end, 2)
        self.buf[end] = value & 0xFF
        self.buf[end + 1] = value >> 8
        return end + 2

    def _finish(self, end, stuff=True):
        b = self.buf
        if stuff:
            end = stuff_in_place(b, 7, end, self.capacity - 2)
        length = end - 5  # bytes after the length field, CRC included
        b[5] = length & 0xFF
        b[6] = length >> 8
        crc = crc16(b, 0, end, 0)
        b[end] = crc & 0xFF
        b[end + 1] = crc >> 8
        return end + 2

    def _ids(self, end, ids, n, name):
        if not isinstance(n, int) or n < 1 or n > len(ids):
            raise ValueError("n: must be 1..len(ids)")
        self._room(end, n)
        b = self.buf
        for k in range(n):
            _check_int(ids[k], 0, MAX_ID, name)
            b[end + k] = ids[k]
        return end + n

    # -- instructions ---------------------------------------------------------------------------
    def ping(self, dxl_id):
        return self._finish(self._begin(dxl_id, INST_PING))

    def read(self, dxl_id, address, length):
        end = self._begin(dxl_id, INST_READ, False)
        end = self._u16(end, address, "address")
        end = self._u16(end, length, "length")
        return self._finish(end)

    def write(self, dxl_id, address, value, size):
        """WRITE of one integer item of `size` bytes (1, 2 or 4)."""
        end = self._begin(dxl_id, INST_WRITE)
        end = self._u16(end, address, "address")
        return self._finish(self._put(end, value, size, "value"))

    def write_bytes(self, dxl_id, address, data, n, instruction=INST_WRITE):
        """WRITE (or REG_WRITE) of raw bytes data[0:n]."""
        end = self._begin(dxl_id, instruction)
        end = self._u16(end, address, "address")
        return self._finish(self._copy(end, data, n))

    def _copy(self, end, data, n):
        if not isinstance(n, int) or n < 0 or n > len(data):
            raise ValueError("n: must be 0..len(data)")
        self._room(end, n)
        b = self.buf
        for k in range(n):
            b[end + k] = data[k]
        return end + n

    def reboot(self, dxl_id):
        return self._finish(self._begin(dxl_id, INST_REBOOT))

    def sync_read(self, address, length, ids, n, fast=False):
        end = self._begin(BROADCAST_ID, INST_FAST_SYNC_READ if fast else INST_SYNC_READ)
        end = self._u16(end, address, "address")
        end = self._u16(end, length, "length")
        return self._finish(self._ids(end, ids, n, "ids"))

    def bulk_write(self, ids, addresses, sizes, values, n):
        """BULK_WRITE of one integer item per servo: ids[k] gets values[k] (sizes[k] bytes) at addresses[k]."""
        end = self._begin(BROADCAST_ID, INST_BULK_WRITE)
        if not isinstance(n, int) or n < 1 or n > len(ids) or n > len(addresses) or n > len(sizes) or n > len(values):
            raise ValueError("n: must be 1..len(ids)")
        b = self.buf
        for k in range(n):
            _check_int(ids[k], 0, MAX_ID, "ids")
            self._room(end, 5)
            b[end] = ids[k]
            end = self._u16(end + 1, addresses[k], "addresses")
            end = self._u16(end, sizes[k], "sizes")
            end = self._put(end, values[k], sizes[k], "values")
        return self._finish(end)

class Dxl2Receiver(FrameReceiver):
    """Streaming receiver for Protocol 2.0 packets (status or instruction), resyncing on garbage/bad CRC;
    `max_frame` is the longest packet it takes (a LEN claiming more is not a packet), `chunk` one read.

    After `poll_packet()` returns a length, the unstuffed packet is in `packet` (header included, CRC
    excluded) and `id`, `instruction`, `error` (-1 for instructions), `params_start` and `params_len`
    describe it. `malformed` counts CRC-valid packets that make no sense (a status without error byte).
    """

    SYNC = _SYNC
    HEADER_LEN = 7

    def __init__(self, max_frame=256, chunk=64):
        FrameReceiver.__init__(self, max_frame, chunk)
        self.packet = bytearray(max_frame)
        self.max_length = max_frame - 7
        self.id = -1
        self.instruction = -1
        self.error = -1
        self.params_start = 0
        self.params_len = 0
        self.malformed = 0

    def frame_length(self, i):
        b = self.buf
        dxl_id = b[i + 4]
        if dxl_id > MAX_ID and dxl_id != BROADCAST_ID:
            return -1
        length = b[i + 5] | (b[i + 6] << 8)
        if length < 3 or length > self.max_length:
            return -1
        return 7 + length

    def frame_ok(self, i, n):
        b = self.buf
        crc = crc16(b, i, i + n - 2, 0)
        return (crc & 0xFF) == b[i + n - 2] and (crc >> 8) == b[i + n - 1]

    def poll(self, idle=False):
        """FrameReceiver.poll, with the common case first: a whole valid packet right at the read position is
        taken by one call (dxl_frame_at: the checks poll makes there, in viper), anything else goes the
        general way (resync, garbage, partial packets). A status: poll_packet 27.5k -> 15.8k instructions."""
        r = self.r
        if r >= self.w:
            return 0
        n = dxl_frame_at(self.buf, r, self.w, self.max_length)
        if n:
            self.frame_start = r
            self.frame_len = n
            self.r = r + n
            self.frames += 1
            return n
        return FrameReceiver.poll(self, idle)

    def poll_clean_status(self, nparams):
        """The length of a clean status of exactly nparams parameters at the read position (dxl_status_at: whole,
        valid, error 0, nothing to unstuff), taken as poll() takes a frame (at buf[frame_start:], not copied out:
        its parameters start at frame_start + 9); 0, taking nothing, if the next bytes are anything else."""
        r = self.r
        n = dxl_status_at(self.buf, r, self.w, nparams)
        if n:
            self.frame_start = r
            self.frame_len = n
            self.r = r + n
            self.frames += 1
        return n

    def poll_packet(self, idle=False):
        """Return the unstuffed packet length (without CRC) of the next valid packet, or 0."""
        while True:
            n = self.poll(idle)
            if n == 0:
                return 0
            m = self._copy_out(self.frame_start, n)
            dst = self.packet
            instruction = dst[7]
            if instruction == INST_STATUS:
                if m < 9:
                    self.malformed += 1
                    continue
                self.error = dst[8]
                self.params_start = 9
            else:
                self.error = -1
                self.params_start = 8
            self.id = dst[4]
            self.instruction = instruction
            self.params_len = m - self.params_start
            return m

    def _copy_out(self, i, n):
        """The frame at buf[i:i + n] into `packet`, unstuffed (a fast read reply, status from the broadcast ID, is
        not stuffed); its length without the CRC."""
        src = self.buf
        copy_bytes(src, i, i + 7, self.packet, 0)
        if src[i + 7] == INST_STATUS and src[i + 4] == BROADCAST_ID:
            return copy_bytes(src, i + 7, i + n - 2, self.packet, 7) + 7
        return unstuff_copy(src, i + 7, i + n - 2, self.packet, 7) + 7

    # -- parameters of the last packet ----------------------------------------------------------
    def param_u8(self, k):
        return self.packet[self.params_start + k]

    def param_u16(self, k):
        return u16(self.packet, self.params_start + k)

    def param_i32(self, k):
        return i32(self.packet, self.params_start + k)
