"""firmware_py.viper's functions in bytecode (the byte loops, the servo master's cyclic take and goal patch, the
little-endian reads and saturating writes, ages, the 30-bit tick circle), for a runtime without the viper emitter
(CPython, a port built without it): the firmware imports these only when firmware_py.viper does not load, so
MicroPython never holds both versions in its heap. The same results as viper.py's (tests compare them under
MicroPython)."""

from firmware_py.gen.dxl_consts import BROADCAST_ID, CRC16_TABLE, INST_STATUS, MAX_ID
from firmware_py.gen.fishlink_msgs import TELEMETRY_OMEGA1_MRADPS_AT, TELEMETRY_OMEGA2_MRADPS_AT
from firmware_py.units import pulses_to_mrad, velocity_lsb_to_mradps, wrap_pulses


def crc16(buf, start, end, crc):
    """CRC-16/BUYPASS (poly 0x8005, init 0) of buf[start:end], continuing from `crc` (0 to start one; no default, as
    the viper version can have none) (CRC16_TABLE: big-endian pairs)."""
    table = CRC16_TABLE
    for i in range(start, end):
        k = (((crc >> 8) ^ buf[i]) & 0xFF) << 1
        crc = ((crc << 8) & 0xFFFF) ^ ((table[k] << 8) | table[k + 1])
    return crc


def crc16_byte(crc, byte):
    """One CRC step; for bytes that are covered but not stored (fishlink's CRC_EXTRA)."""
    k = (((crc >> 8) ^ byte) & 0xFF) << 1
    return ((crc << 8) & 0xFFFF) ^ ((CRC16_TABLE[k] << 8) | CRC16_TABLE[k + 1])


def copy_bytes(src, start, end, dst, dst_start):
    """dst[dst_start:] = src[start:end] without a slice object (the buffers may be one, dst_start <= start)."""
    for i in range(end - start):
        dst[dst_start + i] = src[start + i]
    return end - start


def unstuff_copy(src, start, end, dst, dst_start):
    """Copy src[start:end] to dst[dst_start:], dropping the FD after each FF FF FD; return bytes written."""
    d = dst_start
    i = start
    while i < end:
        byte = src[i]
        dst[d] = byte
        d += 1
        if byte == 0xFD and i - 2 >= start and src[i - 1] == 0xFF and src[i - 2] == 0xFF:
            # the run FF FF FD ends here: skip the stuffed FD that follows (if present)
            if i + 1 < end and src[i + 1] == 0xFD:
                i += 1
        i += 1
    return d - dst_start


def dxl_frame_at(buf, r, w, max_length):
    """The length of the packet at buf[r:w] if one starts exactly at r, is complete and its CRC holds, else 0
    (viper.dxl_frame_at where the runtime has the emitter)."""
    if w - r < 10 or buf[r] != 0xFF or buf[r + 1] != 0xFF or buf[r + 2] != 0xFD or buf[r + 3] != 0:
        return 0
    if buf[r + 4] > MAX_ID and buf[r + 4] != BROADCAST_ID:
        return 0
    length = buf[r + 5] | (buf[r + 6] << 8)
    if length < 3 or length > max_length or w - r < 7 + length:
        return 0
    crc = crc16(buf, r, r + 5 + length, 0)
    return 7 + length if (crc & 0xFF) == buf[r + 5 + length] and (crc >> 8) == buf[r + 6 + length] else 0



def dxl_status_at(buf, r, w, nparams):
    """The length of a clean status with exactly nparams parameters at buf[r:w] (a whole valid packet, a status,
    error byte 0, no FF FF FD in it), else 0 (viper.dxl_status_at where the runtime has the emitter)."""
    n = dxl_frame_at(buf, r, w, nparams + 4) if w - r >= nparams + 11 else 0
    if n != nparams + 11 or buf[r + 7] != INST_STATUS or buf[r + 8] != 0:
        return 0
    return 0 if buf.find(b"\xff\xff\xfd", r + 7, r + 9 + nparams) >= 0 else n


def dxl_state_take(b, o, st):
    """A state status of one of the two servos (its parameters at b[o:]) into st unless it answered an earlier read:
    -1 not one of them or answered already, else 4 * k + how (how 1 taken, 0 judged late, 2 late but the baseline
    taken again) (viper.dxl_state_take's twin: its docstring has st's layout)."""
    dxl_id = b[o - 5]
    k = 0 if dxl_id == st[23] else 1 if dxl_id == st[24] else -1
    if k < 0 or st[25] & (1 << k):
        return -1
    taken = 1
    if b[o + 10]:
        d = (st[22] - u16(b, o + 16)) & 0x7FFF
        off = st[16 + k]
        if off < 0 or off > 0x7FFF:
            st[16 + k] = d
            st[18 + k] = 0
            st[20 + k] = 0
        else:
            diff = (d - off) & 0x7FFF
            if diff >= 16384:
                diff -= 32768
            if diff > 2:  # LATE_MS
                run = st[20 + k] + 1
                if run < 12:  # REBASE_LATE
                    st[20 + k] = run
                    return 4 * k
                st[16 + k] = d
                st[18 + k] = 0
                st[20 + k] = 0
                taken = 2
            else:
                st[20 + k] = 0
                drift = st[18 + k]
                if drift & 0x8000:
                    drift -= 0x10000
                if diff > 0:
                    drift = drift + 1 if drift > 0 else 1
                elif diff < 0:
                    drift = drift - 1 if drift < 0 else -1
                else:
                    drift = 0
                if drift >= 16 or drift <= -16:  # FOLLOW_REPLIES
                    st[16 + k] = (off + (1 if drift > 0 else -1)) & 0x7FFF
                    drift = 0
                st[18 + k] = drift & 0xFFFF
    st[k] = i16(b, o)
    st[2 + k] = i32(b, o + 2)
    st[4 + k] = i32(b, o + 6)
    st[6 + k] = b[o + 10]
    st[8 + k] = b[o + 11]
    st[10 + k] = b[o + 12]
    st[12 + k] = b[o + 13]
    st[14 + k] = u16(b, o + 14)
    st[25] |= 1 << k
    st[26 + k] = 1
    return 4 * k + taken


def dxl_goals_patch(b, goal1, address2, goal2):
    """ServoMaster's cyclic goal write patched into its BULK_WRITE template, its CRC made: 28, or 0 if it now needs
    stuffing (viper.dxl_goals_patch's twin: its docstring has the layout)."""
    b[13] = goal1 & 0xFF
    b[14] = (goal1 >> 8) & 0xFF
    b[15] = (goal1 >> 16) & 0xFF
    b[16] = (goal1 >> 24) & 0xFF
    b[18] = address2
    b[22] = goal2 & 0xFF
    b[23] = (goal2 >> 8) & 0xFF
    b[24] = (goal2 >> 16) & 0xFF
    b[25] = (goal2 >> 24) & 0xFF
    if b.find(b"\xff\xff\xfd", 7, 26) >= 0:
        return 0
    crc = crc16(b, 0, 26, 0)
    b[26] = crc & 0xFF
    b[27] = crc >> 8
    return 28


def put_u8(b, o, v):
    """b[o] = v saturated to 0..255."""
    b[o] = 255 if v > 255 else 0 if v < 0 else v
    return 0


def put_u16(b, o, v):
    """b[o:o + 2] = v little-endian, saturated to 0..65535."""
    v = 65535 if v > 65535 else 0 if v < 0 else v
    b[o] = v & 0xFF
    b[o + 1] = v >> 8
    return 0


def put_i16(b, o, v):
    """b[o:o + 2] = v little-endian two's complement, saturated to -32768..32767."""
    v = 32767 if v > 32767 else -32768 if v < -32768 else v
    b[o] = v & 0xFF
    b[o + 1] = (v >> 8) & 0xFF
    return 0


def put_pulses_mrad(b, o, pulses, offset):
    """b[o:o + 2] = the angle of `pulses - offset` wrapped to one turn, in mrad, as firmware_py.units converts it."""
    put_i16(b, o, pulses_to_mrad(wrap_pulses(pulses - offset)))
    return 0


def put_speeds_mradps(b, vel1, vel2, num):
    """omega1_mradps and omega2_mradps into TELEMETRY's payload b, as firmware_py.units converts them (num: the
    viper version's argument, units.MRADPS_PER_LSB_NUM)."""
    put_i16(b, TELEMETRY_OMEGA1_MRADPS_AT, velocity_lsb_to_mradps(vel1))
    put_i16(b, TELEMETRY_OMEGA2_MRADPS_AT, velocity_lsb_to_mradps(vel2))
    return 0


def u16(b, i):
    return b[i] | (b[i + 1] << 8)


def i16(b, i):
    v = b[i] | (b[i + 1] << 8)
    return v - 65536 if v & 32768 else v


def i32(b, i):
    top = b[i + 3]
    if top & 128:
        top -= 256
    return (top << 24) | b[i] | (b[i + 1] << 8) | (b[i + 2] << 16)


def age_add(age_ms, step_ms):
    """age + step, saturating at timebase.AGE_MAX_MS (viper.age_add's twin)."""
    age_ms += step_ms
    return age_ms if age_ms < 1 << 29 else 1 << 29


def ticks30_diff(a, b):
    """a - b on the 30-bit tick circle, as time.ticks_diff does on a board (viper.ticks30_diff's twin)."""
    return ((a - b + 0x20000000) & 0x3FFFFFFF) - 0x20000000


def ticks30_add(a, b):
    """a + b on the 30-bit tick circle (viper.ticks30_add's twin)."""
    return (a + b) & 0x3FFFFFFF
