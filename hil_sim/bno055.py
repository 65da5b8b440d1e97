"""Bosch BNO055 in UART mode (datasheet BST-BNO055-DS000-14 §4.7; reference/micropython.md §4). No I/O:
bytes in with `feed()`, replies out of `poll()` at their time, `advance()` for the 100 Hz fusion output.

Protocol: write `AA 00 reg len data..` -> `EE 01` (or `EE status`); read `AA 01 reg len` -> `BB len data..`
(or `EE status`). Two register pages, CONFIG/fusion operation modes with their switch times (CONFIG -> any
7 ms, any -> CONFIG 19 ms), reset through SYS_TRIGGER (silent for 650 ms), Euler angles in 1/16 degree,
gyro in 1/16 dps, accelerometer in 1/100 m/s^2, magnetometer in 1/16 uT, quaternion in 2^-14.

Conventions: the plant's yaw psi is counter-clockwise positive (rad); the BNO055 heading is a compass
heading, clockwise from magnetic north, 0..360 deg, so heading = -psi (mod 360) plus the magnetometer's
errors. Body axes: x forward, y left, z up; gyro z = +psi_dot.
"""

from __future__ import annotations

import math
import random
import struct

from hil_sim.params import SimParams
from hil_sim.replies import ReplyQueue

START = 0xAA
OP_WRITE, OP_READ = 0x00, 0x01
RESP_READ, RESP_STATUS = 0xBB, 0xEE
WRITE_SUCCESS = 0x01
READ_FAIL = 0x02
WRITE_FAIL = 0x03
REGMAP_INVALID_ADDRESS = 0x04
REGMAP_WRITE_DISABLED = 0x05
WRONG_START_BYTE = 0x06
BUS_OVER_RUN_ERROR = 0x07
MAX_LENGTH = 0x08
MIN_LENGTH = 0x09
RECEIVE_CHARACTER_TIMEOUT = 0x0A

# page 0
CHIP_ID, PAGE_ID = 0x00, 0x07
ACC_DATA, MAG_DATA, GYR_DATA, EUL_DATA, QUA_DATA, LIA_DATA, GRV_DATA = 0x08, 0x0E, 0x14, 0x1A, 0x20, 0x28, 0x2E
TEMP, CALIB_STAT, ST_RESULT, SYS_STATUS, SYS_ERR = 0x34, 0x35, 0x36, 0x39, 0x3A
UNIT_SEL, OPR_MODE, PWR_MODE, SYS_TRIGGER, TEMP_SOURCE = 0x3B, 0x3D, 0x3E, 0x3F, 0x40
AXIS_MAP_CONFIG, AXIS_MAP_SIGN = 0x41, 0x42
OFFSETS_FIRST, OFFSETS_LAST = 0x55, 0x6A

MODE_CONFIG = 0x00
MODE_NDOF = 0x0C
FUSION_MODES = (0x08, 0x09, 0x0A, 0x0B, 0x0C)  # IMU, COMPASS, M4G, NDOF_FMC_OFF, NDOF
CONFIG_TO_ANY_S = 0.007
ANY_TO_CONFIG_S = 0.019
RESET_S = 0.650
FUSION_PERIOD_S = 0.010
BAUD = 115200
MAX_TRANSACTION = 128

_PAGE0_WRITABLE = {PAGE_ID, UNIT_SEL, OPR_MODE, PWR_MODE, SYS_TRIGGER, TEMP_SOURCE, AXIS_MAP_CONFIG, AXIS_MAP_SIGN,
                   *range(OFFSETS_FIRST, OFFSETS_LAST + 1)}
_PAGE0_CONFIG_ONLY = {UNIT_SEL, AXIS_MAP_CONFIG, AXIS_MAP_SIGN, *range(OFFSETS_FIRST, OFFSETS_LAST + 1)}
_PAGE1_WRITABLE = {PAGE_ID, *range(0x08, 0x20)}

EARTH_FIELD_HORIZONTAL_UT = 25.0
EARTH_FIELD_VERTICAL_UT = -40.0
GRAVITY = 9.80665


_DATA = struct.Struct("<22h")  # the data registers ACC_DATA .. GRV_DATA


class EmulatedBno055:
    """The emulated chip. `set_truth()` is fed by the plant (or `heading_deg` standalone)."""

    def __init__(self, params: SimParams | None = None, heading_deg: float = 0.0, clock_start: float = 0.0):
        self.params = params or SimParams()
        self.rng = random.Random(int(self.params["SIM_IMU_SEED"]))
        self.pages = [bytearray(128), bytearray(128)]
        self._rx = bytearray()
        self.replies = ReplyQueue()
        self._line_free_at = clock_start
        self.silent_until = -math.inf
        self.mode_ready_at = clock_start
        self._fusion_tick = -(2**62)
        self.sim_time = clock_start
        self.counters = {"reads": 0, "writes": 0, "errors": 0, "dropped": 0}
        # truth
        self.yaw_rad = math.radians(-heading_deg)
        self.yaw_rate_radps = 0.0
        self.accel_body = (0.0, 0.0)
        self.fusion_since = math.inf
        self._defaults()

    # -- registers ------------------------------------------------------------------------------------
    def _defaults(self) -> None:
        p0, p1 = bytearray(128), bytearray(128)
        p0[CHIP_ID], p0[0x01], p0[0x02], p0[0x03] = 0xA0, 0xFB, 0x32, 0x0F
        p0[0x04], p0[0x05], p0[0x06] = 0x11, 0x03, 0x15  # SW revision 3.11, bootloader 0x15
        p0[ST_RESULT] = 0x0F
        p0[UNIT_SEL] = 0x80
        p0[AXIS_MAP_CONFIG] = 0x24
        p1[PAGE_ID] = 1
        p1[0x08], p1[0x09], p1[0x0A], p1[0x0B] = 0x0D, 0x6D, 0x38, 0x00
        self.pages = [p0, p1]
        self.fusion_since = math.inf

    @property
    def page(self) -> int:
        return self.pages[0][PAGE_ID] & 1

    @property
    def mode(self) -> int:
        return self.pages[0][OPR_MODE] & 0x0F

    def _mag_body(self) -> tuple[float, float]:
        """Horizontal field in the body frame (uT): the earth's, turned by a disturbance, plus hard iron."""
        true = math.radians((-math.degrees(self.yaw_rad)) % 360.0 + self.params["SIM_IMU_MAG_DIST_DEG"])
        return (EARTH_FIELD_HORIZONTAL_UT * math.cos(true) + self.params["SIM_IMU_HARD_IRON_UT"],
                EARTH_FIELD_HORIZONTAL_UT * math.sin(true))

    def heading_deg(self) -> float:
        """The compass heading the chip reports from its magnetometer (errors included, noise excluded)."""
        mx, my = self._mag_body()
        return math.degrees(math.atan2(my, mx)) % 360.0

    def set_truth(self, yaw_rad: float, yaw_rate_radps: float, accel_body: tuple[float, float] = (0.0, 0.0)) -> None:
        """The plant's yaw (CCW positive), yaw rate and planar acceleration in the body frame."""
        self.yaw_rad = yaw_rad
        self.yaw_rate_radps = yaw_rate_radps
        self.accel_body = accel_body

    def set_heading_deg(self, heading_deg: float) -> None:
        self.yaw_rad = math.radians(-heading_deg)

    def _update_outputs(self, now: float) -> None:
        """The 100 Hz fusion output, written into the data registers."""
        p0 = self.pages[0]
        mode = self.mode
        if mode == MODE_CONFIG or now < self.mode_ready_at or self.params["SIM_IMU_FREEZE"]:
            return
        unit = p0[UNIT_SEL]
        heading = self.heading_deg()
        noise = self.params["SIM_IMU_NOISE_DEG"]
        if noise:
            heading = (heading + self.rng.gauss(0.0, noise)) % 360.0
        gyro_dps = math.degrees(self.yaw_rate_radps) + self.params["SIM_IMU_GYRO_BIAS_DPS"]
        if self.params["SIM_IMU_GYRO_NOISE_DPS"]:
            gyro_dps += self.rng.gauss(0.0, self.params["SIM_IMU_GYRO_NOISE_DPS"])
        euler = math.radians(heading) * 900.0 if unit & 0x04 else heading * 16.0  # 900 LSB/rad, else 16 LSB/deg
        gyro = gyro_dps * 16.0 if not unit & 0x02 else math.radians(gyro_dps) * 900.0
        ax, ay = self.accel_body
        acc_scale = 100.0 if not unit & 0x01 else 1000.0 / GRAVITY
        mx, my = self._mag_body()
        half = -math.radians(heading) / 2.0
        # ACC, MAG, GYR, EUL, QUA, LIA, GRV: 22 int16 from 0x08, written at once
        values = (ax * acc_scale, ay * acc_scale, GRAVITY * acc_scale, mx * 16, my * 16, EARTH_FIELD_VERTICAL_UT * 16,
                  0, 0, gyro, euler, 0, 0, math.cos(half) * 16384, 0, 0, math.sin(half) * 16384,
                  ax * acc_scale, ay * acc_scale, 0, 0, 0, GRAVITY * acc_scale)
        _DATA.pack_into(p0, ACC_DATA, *(max(-32768, min(32767, int(round(v)))) for v in values))
        p0[TEMP] = 25
        calibrated = now - self.fusion_since >= 1.0
        p0[CALIB_STAT] = 0xFF if calibrated else 0x30  # gyro calibrates at once, the rest after a second
        p0[SYS_STATUS] = 5

    # -- time ------------------------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        self.sim_time = now
        if now >= self.silent_until and self.silent_until > -math.inf:
            self.silent_until = -math.inf
            self._defaults()
        tick = math.floor(now / FUSION_PERIOD_S + 1e-9)  # the fusion output changes on a 100 Hz grid
        if tick > self._fusion_tick:
            self._fusion_tick = tick
            self._update_outputs(tick * FUSION_PERIOD_S)

    def next_due(self) -> float | None:
        return self.replies.next_due()

    def next_change(self) -> float:
        """When advance() will next change something on its own: the next fusion output or the end of a reset."""
        t = (self._fusion_tick + 1) * FUSION_PERIOD_S
        return min(t, self.silent_until) if self.silent_until > self.sim_time else t

    def poll(self, now: float) -> bytes:
        return self.replies.pop_due(now)

    def _reply(self, data: bytes, now: float) -> None:
        if self.params["SIM_IMU_DROPOUT"]:
            self.counters["dropped"] += 1
            return
        t = max(now, self._line_free_at) + 50e-6 + len(data) * 10.0 / BAUD
        self._line_free_at = t
        self.replies.push(t, bytes(data))

    def _status(self, code: int, now: float) -> None:
        if code != WRITE_SUCCESS:
            self.counters["errors"] += 1
        self._reply(bytes((RESP_STATUS, code)), now)

    # -- input -----------------------------------------------------------------------------------------
    def feed(self, data: bytes, now: float) -> None:
        self.advance(now)
        if now < self.silent_until:
            return  # resetting: input ignored
        self._rx += data
        self._parse(now)

    def line_idle(self, now: float) -> None:
        """No byte for a character timeout: a partial transaction is answered RECEIVE_CHARACTER_TIMEOUT."""
        if self._rx:
            self._rx.clear()
            self._status(RECEIVE_CHARACTER_TIMEOUT, now)

    def _parse(self, now: float) -> None:
        rx = self._rx
        while rx:
            if rx[0] != START:
                # answer once, then skip to the next start byte
                k = rx.find(bytes((START,)))
                del rx[: len(rx) if k < 0 else k]
                self._status(WRONG_START_BYTE, now)
                continue
            if len(rx) < 4:
                return
            op, reg, length = rx[1], rx[2], rx[3]
            if op == OP_READ:
                del rx[:4]
                self._read(reg, length, now)
            elif op == OP_WRITE:
                if length == 0:
                    del rx[:4]
                    self._status(MIN_LENGTH, now)
                    continue
                if len(rx) < 4 + length:
                    return
                data = bytes(rx[4 : 4 + length])
                del rx[: 4 + length]
                self._write(reg, data, now)
            else:
                del rx[:1]
                self._status(WRONG_START_BYTE, now)

    def _read(self, reg: int, length: int, now: float) -> None:
        self.counters["reads"] += 1
        if length == 0:
            self._status(MIN_LENGTH, now)
            return
        if length > MAX_TRANSACTION:
            self._status(MAX_LENGTH, now)
            return
        if reg + length > 128:
            self._status(REGMAP_INVALID_ADDRESS, now)
            return
        page = self.pages[self.page]
        self._reply(bytes((RESP_READ, length)) + bytes(page[reg : reg + length]), now)

    def _write(self, reg: int, data: bytes, now: float) -> None:
        self.counters["writes"] += 1
        if len(data) > MAX_TRANSACTION:
            self._status(MAX_LENGTH, now)
            return
        page_no = self.page
        writable = _PAGE0_WRITABLE if page_no == 0 else _PAGE1_WRITABLE
        regs = range(reg, reg + len(data))
        if reg + len(data) > 128:
            self._status(REGMAP_INVALID_ADDRESS, now)
            return
        if any(r not in writable for r in regs):
            self._status(REGMAP_WRITE_DISABLED, now)
            return
        in_config = self.mode == MODE_CONFIG
        if not in_config and (page_no == 1 and any(r != PAGE_ID for r in regs)
                              or page_no == 0 and any(r in _PAGE0_CONFIG_ONLY for r in regs)):
            self._status(WRITE_FAIL, now)
            return
        for r, value in zip(regs, data, strict=True):
            if page_no == 0 and r == SYS_TRIGGER and value & 0x20:
                # reset: no acknowledgement, silent while the chip boots
                self.silent_until = now + RESET_S
                self._rx.clear()
                return
            if page_no == 0 and r == OPR_MODE:
                new = value & 0x0F
                old = self.mode
                if new != old:
                    self.mode_ready_at = now + (ANY_TO_CONFIG_S if new == MODE_CONFIG else CONFIG_TO_ANY_S)
                    if new == MODE_CONFIG:
                        self.pages[0][SYS_STATUS] = 0
                        self.fusion_since = math.inf
                    else:
                        self.fusion_since = self.mode_ready_at
                self.pages[0][OPR_MODE] = new
                continue
            if r == PAGE_ID:
                value &= 1
                self.pages[0][PAGE_ID] = value
                self.pages[1][PAGE_ID] = value
                page_no = value
                continue
            self.pages[page_no][r] = value
        self._status(WRITE_SUCCESS, now)
