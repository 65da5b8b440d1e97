"""The one pack/unpack of every fishlink message, driven by each class's layout (allocation-free).

A generated message class (firmware_py.gen.fishlink_msgs) is data only: SLOTS, its attribute names in wire
order (a u32 is two slots, `<name>_lo` (U32_LO) then `<name>_hi` (U16): never a boxed integer on a 32-bit
board), and LAYOUT, one byte per slot: U8, I8, U16, I16, I32, U32_LO, CHAR + n for a char[n] field or BYTES + n
for a bytes[n] one (both a bytearray). On the unix port the generated module with its constants and field names
takes 17.5 KiB of heap where twelve generated sets of unrolled methods took 34 KiB. By-name access (tools,
tests): msgfields.
"""

try:
    from micropython import const
except ImportError:  # CPython

    def const(x):
        return x


U8 = const(0)
I8 = const(1)
U16 = const(2)
I16 = const(3)
I32 = const(4)
U32_LO = const(5)  # the low half of a u32; its high half is the next slot, a U16
CHAR = const(16)  # + the field's length in bytes
BYTES = const(128)  # + the field's length in bytes

_MIN = (0, -128, 0, -32768, -32768, 0)  # I32: its top 16 bits (no literal beyond 30 bits on a board)
_MAX = (255, 127, 65535, 32767, 32767, 65535)
_RAW_FIELD = [0]  # the field pack_into hands _pack_raw (a third argument would put pack_into's frame on the heap)
_RANGE = ("[0, 255]", "[-128, 127]", "[0, 65535]", "[-32768, 32767]", "[-2147483648, 2147483647]", "[0, 65535]")


def raw_len(c):
    """The length of a char/bytes slot of layout code c, 0 for a number."""
    return c - BYTES if c >= BYTES else c - CHAR if c >= CHAR else 0


class Message:
    """Base of the generated classes: fields as attributes, zero (or zero bytes) when made."""

    SLOTS = ()
    LAYOUT = b""

    def __init__(self):
        slots = self.SLOTS
        layout = self.LAYOUT
        for k in range(len(slots)):
            c = layout[k]
            setattr(self, slots[k], bytearray(raw_len(c)) if c >= CHAR else 0)

    def pack_into(self, b, o):
        """Write the payload at b[o:o + PAYLOAD_LEN]; ValueError names a bad field. (A while loop, and no call of
        more than two arguments: this frame stays within the 11 words MicroPython keeps off the heap.)"""
        layout = self.LAYOUT
        k = 0
        while k < len(layout):
            c = layout[k]
            v = getattr(self, self.SLOTS[k])
            if c >= CHAR:
                _RAW_FIELD[0] = k
                o = self._pack_raw(b, o)
            elif not isinstance(v, int) or not _MIN[c] <= (v >> 16 if c == I32 else v) <= _MAX[c]:
                raise ValueError(self.NAME + "." + self.SLOTS[k] + ": not an integer in " + _RANGE[c])
            elif c < U16:
                b[o] = v & 255
                o += 1
            elif c == I32:
                b[o] = v & 255
                b[o + 1] = (v >> 8) & 255
                b[o + 2] = (v >> 16) & 255
                b[o + 3] = (v >> 24) & 255
                o += 4
            else:
                b[o] = v & 255
                b[o + 1] = (v >> 8) & 255
                o += 2
            k += 1

    def _pack_raw(self, b, o):
        """Field _RAW_FIELD[0], a char[n] or bytes[n] one, at b[o:o + n]; returns o + n."""
        k = _RAW_FIELD[0]
        v = getattr(self, self.SLOTS[k])
        n = raw_len(self.LAYOUT[k])
        if len(v) != n:
            raise ValueError(self.NAME + "." + self.SLOTS[k] + ": must be " + str(n) + " bytes")
        for i in range(n):
            b[o + i] = v[i]
        return o + n

    def unpack_from(self, b, o):
        """Read the payload from b[o:o + PAYLOAD_LEN] into this object."""
        slots = self.SLOTS
        layout = self.LAYOUT
        for k in range(len(slots)):
            c = layout[k]
            if c >= CHAR:
                s = getattr(self, slots[k])
                n = raw_len(c)
                for i in range(n):
                    s[i] = b[o + i]
                o += n
                continue
            if c < U16:
                v = b[o]
                if c == I8 and v & 128:
                    v -= 256
                o += 1
            elif c == I32:
                v = b[o + 3]
                if v & 128:
                    v -= 256  # the sign from the top byte: the arithmetic stays below 2**30 where the value does
                v = (v << 24) | (b[o + 2] << 16) | (b[o + 1] << 8) | b[o]
                o += 4
            else:
                v = b[o] | (b[o + 1] << 8)
                if c == I16 and v & 32768:
                    v -= 65536
                o += 2
            setattr(self, slots[k], v)
