"""The firmware's byte loops and small hot helpers with the viper emitter (MicroPython only; the CRC about 10x the
bytecode loop, a call about a fifth of a bytecode call): CRC-16/BUYPASS (of a buffer, and one step for a byte that
is covered but not stored), a plain copy, the DYNAMIXEL unstuffing copy, the receiver's check of a whole packet at
the read position, the servo master's cyclic work (a clean state status taken where it lies, with the Realtime-Tick
freshness rule; the goal write patched), the little-endian reads of a packet's fields and saturating writes of a
payload's, saturating ages and the 30-bit tick circle. framing.py, dxl2.py, timebase.py, telemetry.py and the unix
and fake HALs import them when the runtime has the emitter, else their bytecode versions, firmware_py.loops (the
same results: tests compare them). Compile with mpy-cross -march=<arch> for a board."""

import micropython

from firmware_py.gen.dxl_consts import (  # the table: 256 big-endian pairs
    BROADCAST_ID,
    CRC16_TABLE,
    INST_STATUS,
    MAX_ID,
    PULSES_PER_REV,
)
from firmware_py.gen.fishlink_msgs import TELEMETRY_OMEGA1_MRADPS_AT, TELEMETRY_OMEGA2_MRADPS_AT
from firmware_py.units import MRAD_PER_TURN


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
def crc16_byte(crc: int, byte: int) -> int:
    """One CRC step, for a byte that is covered but not stored (fishlink's CRC_EXTRA): a bytecode call of the same
    three lines costs ~2.9k instructions on the unix port, this one about a fifth."""
    table = ptr8(CRC16_TABLE)  # noqa: F821
    k = ((crc >> 8) ^ byte) & 0xFF
    return (((crc << 8) & 0xFFFF) ^ ((table[2 * k] << 8) | table[2 * k + 1])) & 0xFFFF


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


@micropython.viper
def dxl_status_at(buf, r: int, w: int, nparams: int) -> int:
    """The length of a clean status with exactly nparams parameters at buf[r:w]: a whole valid packet (dxl_frame_at)
    that is a status, error byte 0, nothing to unstuff (no FF FF FD in it); else 0. What the general path would take
    there too, so a master may take it without copying it out (ServoMaster's cyclic read)."""
    if w - r < nparams + 11:
        return 0
    n = int(dxl_frame_at(buf, r, w, nparams + 4))
    b = ptr8(buf)  # noqa: F821
    if n != nparams + 11 or b[r + 7] != int(INST_STATUS) or b[r + 8] != 0:
        return 0
    i = r + 7
    end = r + 7 + nparams  # the last place a FF FF FD (three bytes, the instruction..parameters region) can start
    while i < end:
        if b[i] == 0xFF and b[i + 1] == 0xFF and b[i + 2] == 0xFD:
            return 0
        i += 1
    return n


@micropython.viper
def dxl_state_take(b: ptr8, o: int, st: ptr32) -> int:  # noqa: F821
    """A state status of one of the two servos, its parameters at b[o:] (its ID at b[o - 5]), into st, ServoMaster's
    array('i'), unless its Realtime Tick says it answered an earlier read (ServoMaster._taken has the rule).
    st: the 8 fields of STATE_ITEMS at 2 * field + k (load, velocity, position, torque, hardware error, watchdog,
    temperature, voltage), then tick_offset at 16 + k (-1 unknown), drift at 18 + k (16-bit two's complement: a
    32-bit load is zero-extended on a 64-bit port), late_run at 20 + k, the request's ms at 22, the two IDs at 23
    and 24, the servos that answered this read at 25 (bit k), fresh at 26 + k. Returns -1 if the ID is neither
    servo's or that servo answered already (nothing done), else 4 * k + how: how 1 taken, 0 judged late (dropped),
    2 judged late but the baseline taken again from it (taken); the caller counts the late ones."""
    dxl_id = b[o - 5]
    k = 0
    if dxl_id != st[23]:
        k = 1
        if dxl_id != st[24]:
            return -1
    if st[25] & (1 << k):
        return -1
    taken = 1
    if b[o + 10]:  # torque on (a servo that rebooted reads all zeros, tick included: taken, the supervisor acts)
        d = (st[22] - (b[o + 16] | (b[o + 17] << 8))) & 0x7FFF
        off = st[16 + k]
        if off < 0 or off > 0x7FFF:  # unknown (-1, read as 2**32 - 1 on a 64-bit port)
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
    v = b[o] | (b[o + 1] << 8)
    if v & 32768:
        v -= 65536
    st[k] = v
    top = b[o + 5]
    if top & 128:
        top -= 256
    st[2 + k] = (top << 24) | b[o + 2] | (b[o + 3] << 8) | (b[o + 4] << 16)
    top = b[o + 9]
    if top & 128:
        top -= 256
    st[4 + k] = (top << 24) | b[o + 6] | (b[o + 7] << 8) | (b[o + 8] << 16)
    st[6 + k] = b[o + 10]
    st[8 + k] = b[o + 11]
    st[10 + k] = b[o + 12]
    st[12 + k] = b[o + 13]
    st[14 + k] = b[o + 14] | (b[o + 15] << 8)
    st[25] |= 1 << k
    st[26 + k] = 1
    return 4 * k + taken


@micropython.viper
def dxl_goals_patch(buf, goal1: int, address2: int, goal2: int) -> int:
    """ServoMaster's cyclic goal write, a 28-byte BULK_WRITE template (header and instruction 0..7; motor 1's ID,
    address, length at 8..12 and its 4-byte goal at 13..16; motor 2's ID at 17, address at 18..19, length, its goal
    at 22..25; CRC at 26..27): the goals and motor 2's address put in and the CRC made, 28; or 0 if the packet now
    holds FF FF FD (it needs stuffing: the caller has the encoder make it)."""
    b = ptr8(buf)  # noqa: F821
    b[13] = goal1 & 0xFF
    b[14] = (goal1 >> 8) & 0xFF
    b[15] = (goal1 >> 16) & 0xFF
    b[16] = (goal1 >> 24) & 0xFF
    b[18] = address2
    b[22] = goal2 & 0xFF
    b[23] = (goal2 >> 8) & 0xFF
    b[24] = (goal2 >> 16) & 0xFF
    b[25] = (goal2 >> 24) & 0xFF
    i = 7
    while i < 24:  # a FF FF FD within bytes 7..25 (instruction and parameters)
        if b[i] == 0xFF and b[i + 1] == 0xFF and b[i + 2] == 0xFD:
            return 0
        i += 1
    crc = int(crc16(buf, 0, 26, 0))
    b[26] = crc & 0xFF
    b[27] = crc >> 8
    return 28


# saturating little-endian writes of a payload's fields where it lies (the fish's TELEMETRY, HEARTBEAT and
# HEADING_SAMPLE; ~30 a TELEMETRY): no message object to fill and pack (TELEMETRY's native pack was 21k instructions
# on the unix port)
@micropython.viper
def put_u8(b: ptr8, o: int, v: int) -> int:  # noqa: F821
    """b[o] = v saturated to 0..255 (a payload written in place: fishlink.PayloadFrame)."""
    if v > 255:
        v = 255
    elif v < 0:
        v = 0
    b[o] = v
    return 0


@micropython.viper
def put_u16(b: ptr8, o: int, v: int) -> int:  # noqa: F821
    """b[o:o + 2] = v little-endian, saturated to 0..65535."""
    if v > 65535:
        v = 65535
    elif v < 0:
        v = 0
    b[o] = v & 0xFF
    b[o + 1] = v >> 8
    return 0


@micropython.viper
def put_i16(b: ptr8, o: int, v: int) -> int:  # noqa: F821
    """b[o:o + 2] = v little-endian two's complement, saturated to -32768..32767."""
    if v > 32767:
        v = 32767
    elif v < -32768:
        v = -32768
    b[o] = v & 0xFF
    b[o + 1] = (v >> 8) & 0xFF
    return 0


# TELEMETRY's motor angles, phase error and speeds from the servos' registers, converted and saturated as
# firmware_py.units does it (the twins in loops.py are those very functions; a test compares them): four calls where
# the bytecode made thirteen (~15k instructions a frame on the unix port). Machine words: a register of 32 bits is
# wrapped (an angle: only its low 12 bits count) or clamped (a speed: beyond +-2000 LSB the i16 saturates anyway)
# before it is multiplied
@micropython.viper
def put_pulses_mrad(b: ptr8, o: int, pulses: int, offset: int) -> int:  # noqa: F821
    """b[o:o + 2] = an angle of `pulses - offset` (a Present Position, motor 2's at its homing offset; a phase
    error) wrapped to one turn around 0, in mrad rounded half away from zero, as an i16."""
    turn = int(PULSES_PER_REV)  # (int(): a module's name is an object to viper)
    half = turn >> 1
    a = (((pulses - offset + half) & (turn - 1)) - half) * int(MRAD_PER_TURN)
    v = (a + half) // turn if a >= 0 else 0 - (half - a) // turn
    b[o] = v & 0xFF
    b[o + 1] = (v >> 8) & 0xFF
    return 0


@micropython.viper
def put_speeds_mradps(b: ptr8, vel1: int, vel2: int, num: int) -> int:  # noqa: F821
    """omega1_mradps and omega2_mradps into TELEMETRY's payload b: each Present Velocity times num / 1000 (num:
    units.MRADPS_PER_LSB_NUM), rounded half away from zero, saturated to an i16."""
    o = int(TELEMETRY_OMEGA1_MRADPS_AT)
    lsb = vel1
    while o <= int(TELEMETRY_OMEGA2_MRADPS_AT):
        if lsb > 2000:
            lsb = 2000
        elif lsb < -2000:
            lsb = -2000
        a = lsb * num
        v = (a + 500) // 1000 if a >= 0 else 0 - (500 - a) // 1000
        if v > 32767:
            v = 32767
        elif v < -32768:
            v = -32768
        b[o] = v & 0xFF
        b[o + 1] = (v >> 8) & 0xFF
        lsb = vel2
        o += int(TELEMETRY_OMEGA2_MRADPS_AT) - int(TELEMETRY_OMEGA1_MRADPS_AT)
    return 0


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


@micropython.viper
def age_add(age_ms: int, step_ms: int) -> int:
    """age + step, saturating at timebase.AGE_MAX_MS (1 << 29: a test checks the two agree)."""
    age_ms += step_ms
    return age_ms if age_ms < (1 << 29) else (1 << 29)


# time on the 30-bit microsecond tick circle of a board's time.ticks_us (the SIL's and the fakes' clocks: the unix
# port's own ticks count on a 2**62 circle), several a cycle
@micropython.viper
def ticks30_diff(a: int, b: int) -> int:
    """a - b on the 30-bit tick circle (as time.ticks_diff on a board): -2**29 .. 2**29 - 1."""
    return ((a - b + 0x20000000) & 0x3FFFFFFF) - 0x20000000


@micropython.viper
def ticks30_add(a: int, b: int) -> int:
    """a + b on the 30-bit tick circle (as time.ticks_add on a board)."""
    return (a + b) & 0x3FFFFFFF
