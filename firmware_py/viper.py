"""The framing's byte loops with the viper emitter (MicroPython only; the CRC about 10x the bytecode loop):
CRC-16/BUYPASS, a plain copy, the DYNAMIXEL unstuffing copy and the receiver's compaction. framing.py and
dxl2.py import them when the runtime has the emitter, else their bytecode versions (the same results: a test
compares them). Compile with mpy-cross -march=<arch> for a board."""

import micropython

from firmware_py.gen.dxl_consts import CRC16_TABLE  # 256 big-endian pairs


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
