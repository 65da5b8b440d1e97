"""The framing's byte loops with the viper emitter (MicroPython only; the CRC about 10x the bytecode loop):
CRC-16/BUYPASS, a plain copy, the DYNAMIXEL unstuffing copy, the receiver's compaction, its check of a whole
packet at the read position, and the little-endian reads of a packet's fields. framing.py and dxl2.py import
them when the runtime has the emitter, else their bytecode versions, firmware_py.loops (the same results: tests
compare them). Compile with mpy-cross -march=<arch> for a board."""

import micropython

from firmware_py.gen.dxl_consts import BROADCAST_ID, CRC16_TABLE, MAX_ID  # the table: 256 big-endian pairs


@micropython.viper
def crc16(buf: ptr8, start: int, end: int, crc: int) -> int:  # noqa: F821 - viper types
    """CRC-16/BUYPASS of buf[start:end] continuing from `crc` (0 to start one): no default (viper takes none), and
    no Python wrapper to call on the way (a bytecode call per CRC)."""
    table = ptr8(CRC16_TABLE)  # noqa: F821
    i = start
    while i < end:
        k = ((crc >> 8) ^ buf[i]) & 0xFF
        crc = (((crc << 8) & 0xFFFF) ^ ((table[2 * k] << 8) | table[2 * k + 1])) & 0xFFFF
        i += 1
    return crc


@micropython.viper
def copy_bytes(src: ptr8, start: int, end: int, dst: ptr8, dst_start: int) -> int:  # noqa: F821
    """dst[dst_start:] = src[start:end] (the buffers may be the same one, dst_start <= start); the count."""
    i = start
    d = dst_start
    while i < end:
        dst[d] = src[i]
        d += 1
        i += 1
    return end - start


@micropython.viper
def unstuff_copy(src: ptr8, start: int, end: int, dst: ptr8, dst_start: int) -> int:  # noqa: F821
    """Copy src[start:end] to dst[dst_start:], dropping the FD after each FF FF FD; return bytes written."""
    d = dst_start
    i = start
    while i < end:
        byte = src[i]
        dst[d] = byte
        d += 1
        if byte == 0xFD and i - 2 >= start and src[i - 1] == 0xFF and src[i - 2] == 0xFF:
            if i + 1 < end and src[i + 1] == 0xFD:
                i += 1
        i += 1
    return d - dst_start


@micropython.viper
def dxl_frame_at(buf: ptr8, r: int, w: int, max_length: int) -> int:  # noqa: F821
    """The length of the DYNAMIXEL 2.0 packet at buf[r:w] if one starts exactly at r, is complete and its CRC
    holds (what FrameReceiver.poll would take there: sync, ID, LENGTH 3..max_length, CRC), else 0."""
    if w - r < 10 or buf[r] != 0xFF or buf[r + 1] != 0xFF or buf[r + 2] != 0xFD or buf[r + 3] != 0:
        return 0
    dxl_id = buf[r + 4]
    if dxl_id > int(MAX_ID) and dxl_id != int(BROADCAST_ID):  # (int(): a module's name is an object to viper)
        return 0
    length = buf[r + 5] | (buf[r + 6] << 8)
    if length < 3 or length > max_length or w - r < 7 + length:
        return 0
    table = ptr8(CRC16_TABLE)  # noqa: F821
    end = r + 5 + length  # the CRC's first byte
    crc = 0
    i = r
    while i < end:
        k = ((crc >> 8) ^ buf[i]) & 0xFF
        crc = (((crc << 8) & 0xFFFF) ^ ((table[2 * k] << 8) | table[2 * k + 1])) & 0xFFFF
        i += 1
    if (crc & 0xFF) != buf[end] or (crc >> 8) != buf[end + 1]:
        return 0
    return 7 + length


# little-endian reads of a packet's bytes (a status's present values, 10 a cycle): a viper call costs about a fifth
# of a bytecode one (i32: 2.3k -> 0.5k instructions on the unix port)
@micropython.viper
def u16(b: ptr8, i: int) -> int:  # noqa: F821
    return b[i] | (b[i + 1] << 8)


@micropython.viper
def i16(b: ptr8, i: int) -> int:  # noqa: F821
    v = b[i] | (b[i + 1] << 8)
    if v & 32768:
        v -= 65536
    return v


@micropython.viper
def i32(b: ptr8, i: int) -> int:  # noqa: F821
    top = b[i + 3]
    if top & 128:
        top -= 256
    return (top << 24) | b[i] | (b[i + 1] << 8) | (b[i + 2] << 16)
