"""fishlink signing on the fish (MAVLink 2 message signing is the model; protocol/fishlink.json
framing.signature is the definition).

A signed frame ends in LINK_ID TIMESTAMP[6] SIGNATURE[6]: the first 6 bytes of HMAC-SHA256(key, the frame from
SYNC0 through CRC_H + LINK_ID + TIMESTAMP). The HMAC is hashlib.sha256 (on the unix port and the common boards)
with the key's inner and outer pads computed once; one MAC allocates two hash objects and two digests (about
480 bytes on the unix port), nothing that grows with the input. Timestamps are 48-bit counts of 10 us: here they
are two 24-bit halves (hi, lo), so no integer of 2**30 or more is ever made on a 32-bit board.
"""

import hashlib

from firmware_py.gen.fishlink_msgs import KEY_BYTES, SIG_MAC_LEN

TS_HALF_BITS = 24
TS_HALF_MASK = (1 << TS_HALF_BITS) - 1


class Hmac:
    """HMAC-SHA256 with one key: `digest(data)` of a bytes-like object (a memoryview slice: no copy)."""

    def __init__(self, key):
        if len(key) != KEY_BYTES:
            raise ValueError("key: must be " + str(KEY_BYTES) + " bytes")
        ipad = bytearray(64)
        opad = bytearray(64)
        for i in range(64):
            k = key[i] if i < KEY_BYTES else 0
            ipad[i] = k ^ 0x36
            opad[i] = k ^ 0x5C
        self._ipad = bytes(ipad)
        self._opad = bytes(opad)

    def digest(self, data):
        h = hashlib.sha256(self._ipad)
        h.update(data)
        inner = h.digest()
        h = hashlib.sha256(self._opad)
        h.update(inner)
        return h.digest()


def read_lo(b, at):
    """The low 24 bits of the little-endian 48-bit timestamp at b[at:at + 6]."""
    return b[at] | (b[at + 1] << 8) | (b[at + 2] << 16)


def read_hi(b, at):
    """The high 24 bits of the little-endian 48-bit timestamp at b[at:at + 6]."""
    return b[at + 3] | (b[at + 4] << 8) | (b[at + 5] << 16)


def write_ts(b, at, hi, lo):
    b[at] = lo & 0xFF
    b[at + 1] = (lo >> 8) & 0xFF
    b[at + 2] = lo >> 16
    b[at + 3] = hi & 0xFF
    b[at + 4] = (hi >> 8) & 0xFF
    b[at + 5] = hi >> 16


def newer(a_hi, a_lo, b_hi, b_lo):
    """Timestamp a is after timestamp b."""
    return a_hi > b_hi or (a_hi == b_hi and a_lo > b_lo)


class FrameMac:
    """Signs and checks frames with one key. A frame of n bytes (signature block included) starts at `start`
    in `buf`: the MAC covers buf[start:start + n - 6]."""

    def __init__(self, key):
        self.hmac = Hmac(key)

    def sign(self, buf, start, n):
        """Write the first 6 bytes of the MAC into the frame's last 6 bytes (LINK_ID and TIMESTAMP already
        in place)."""
        d = self.hmac.digest(memoryview(buf)[start:start + n - SIG_MAC_LEN])
        at = start + n - SIG_MAC_LEN
        for k in range(SIG_MAC_LEN):
            buf[at + k] = d[k]

    def check(self, buf, start, n):
        """The frame's signature is the MAC's first 6 bytes (compared without an early exit)."""
        d = self.hmac.digest(memoryview(buf)[start:start + n - SIG_MAC_LEN])
        at = start + n - SIG_MAC_LEN
        diff = 0
        for k in range(SIG_MAC_LEN):
            diff |= buf[at + k] ^ d[k]
        return diff == 0
