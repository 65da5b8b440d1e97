"""CRC-16/BUYPASS with the viper emitter (MicroPython only; about 10x the bytecode loop). Imported by
framing.py when the runtime has it; compile with mpy-cross -march=<arch> for a board."""

import micropython

from firmware_py.gen.dxl_consts import CRC16_TABLE

_TABLE = bytearray(512)
for _i in range(256):
    _TABLE[2 * _i] = CRC16_TABLE[_i] >> 8
    _TABLE[2 * _i + 1] = CRC16_TABLE[_i] & 0xFF


@micropython.viper
def _crc16(buf: ptr8, start: int, end: int, crc: int, table: ptr8) -> int:  # noqa: F821 - viper types
    i = start
    while i < end:
        k = ((crc >> 8) ^ buf[i]) & 0xFF
        crc = (((crc << 8) & 0xFFFF) ^ ((table[2 * k] << 8) | table[2 * k + 1])) & 0xFFFF
        i += 1
    return crc


def crc16(buf, start, end, crc=0):
    return _crc16(buf, start, end, crc, _TABLE)
