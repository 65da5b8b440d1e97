"""Bosch BNO055 in UART mode (datasheet BST-BNO055-DS000-14 §4.7; docs/micropython.md §4). No I/O:
bytes in with `feed()`, replies out of `poll()` at their time, `advance()` for the 100 Hz fusion output.

Protocol: write `AA 00 reg len data..` -> `EE 01` (or `EE status`); read `AA 01 reg len` -> `BB len data..`
(or `EE status`). Two register pages, CONFIG/fusion operation modes with their switch times (CONFIG -> any
7 ms, any -> CONFIG 19 ms), reset through SYS_TRIGGER (silent for 650 ms), Euler angles in 1/16 degree,
gyro in 1/16 dps, accelerometer in 1/100 m/s^2, magnetometer in 1/16 uT, quaternion in 2^-14.

Conventions: the plant's yaw psi is counter-clockwise positive (rad); the BNO055 heading is a compass
heading, clockwise from magnetic north, 0..360 deg, so heading = -psi (mod 360) plus the magnetometer's
errors. Body axes: x forward, y left, z up; gyro z = +psi_dot.

Operation modes as the datasheet (§3.3) has them: CONFIG zeroes every output; a non-fusion mode fills only its
sensors' registers (the fusion ones read 0); IMU (IMUPLUS) fuses gyro and accelerometer only: a relative
heading, 0 where the mode started, drifting with the gyro's errors; COMPASS is the magnetometer's heading;
M4G, NDOF_FMC_OFF and NDOF fuse all three. Axis remap (AXIS_MAP_CONFIG/SIGN, §3.4) turns every vector output
and the heading into the remapped frame. Sensor configuration on page 1 is writable in CONFIG and the
non-fusion modes, refused in a fusion mode (§3.5: the fusion controls it).

Fusion model (documented so heading control is tested against a chip, not an ideal compass): the estimate
follows the gyro, turns read (1 + SIM_IMU_GYRO_SCALE) long, and is pulled toward the magnetometer heading with
time constant SIM_IMU_FUSION_TAU_S. So after a fast turn it overshoots by the scale error times the turn and
comes back within a few tau; a magnetic disturbance is followed with tau (the heading drifts to it); tau 0 is an
ideal compass. Calibration levels (CALIB_STAT) rise as the sensor is used: gyro 3 after 0.5 s of a mode with
the gyro on, accelerometer 3 after 1 s (a chip needs several orientations a fish never shows; simplified),
magnetometer 1/2/3 once the headings seen cover 60/120/180 deg, system = the magnetometer's once the other two
are 3.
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
MODE_IMU, MODE_COMPASS = 0x08, 0x09
MODE_NDOF = 0x0C
FUSION_MODES = (0x08, 0x09, 0x0A, 0x0B, 0x0C)  # IMU, COMPASS, M4G, NDOF_FMC_OFF, NDOF
# the sensors each mode runs (accelerometer, magnetometer, gyro), Table 3-3
SENSORS = {0x01: (1, 0, 0), 0x02: (0, 1, 0), 0x03: (0, 0, 1), 0x04: (1, 1, 0), 0x05: (1, 0, 1), 0x06: (0, 1, 1),
           0x07: (1, 1, 1), 0x08: (1, 0, 1), 0x09: (1, 1, 0), 0x0A: (1, 1, 0), 0x0B: (1, 1, 1), 0x0C: (1, 1, 1)}
DEFAULT_AXIS_MAP, DEFAULT_AXIS_SIGN = 0x24, 0x00
MAG_CALIB_DEG = (60, 120, 180)  # headings covered for magnetometer calibration levels 1, 2, 3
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
        self._estimate_deg: float | None = None  # the fused heading (compass degrees), None until a mode starts
        self._last_true_deg = 0.0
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
        self._estimate_deg = None
        self._seen_sectors = bytearray(36)  # 10-degree heading sectors seen since power-on (magnetometer calibration)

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

    def _true_heading_deg(self) -> float:
        return (-math.degrees(self.yaw_rad)) % 360.0

    def _fuse(self, mode: int, missed: int = 0) -> float:
        """One 100 Hz step of the fusion model (module docstring), after `missed` steps nobody looked at (the
        magnetometer's pull over them, at once); the heading estimate in compass degrees."""
        true = self._true_heading_deg()
        mag = self.heading_deg()
        if self._estimate_deg is None:  # a mode just started: from the magnetometer (IMU mode: from 0)
            self._estimate_deg = 0.0 if mode == MODE_IMU else mag
            self._last_true_deg = true
        turned = (true - self._last_true_deg + 180.0) % 360.0 - 180.0
        self._last_true_deg = true
        if mode == MODE_COMPASS:
            self._estimate_deg = mag
            return mag
        p = self.params
        est = self._estimate_deg + turned * (1.0 + p["SIM_IMU_GYRO_SCALE"])
        est -= p["SIM_IMU_GYRO_BIAS_DPS"] * FUSION_PERIOD_S
        if mode != MODE_IMU:  # the magnetometer pulls it in (tau 0: an ideal compass, the magnetometer's heading)
            tau = p["SIM_IMU_FUSION_TAU_S"]
            if tau <= FUSION_PERIOD_S:
                est = mag
            else:
                kept = (1.0 - FUSION_PERIOD_S / tau) ** (missed + 1)
                est += ((mag - est + 180.0) % 360.0 - 180.0) * (1.0 - kept)
        self._estimate_deg = est % 360.0
        return self._estimate_deg

    def _remap(self, v: tuple[float, float, float]) -> tuple[float, float, float]:
        """A sensor-frame vector in the frame AXIS_MAP_CONFIG/SIGN selects (an invalid map is not applied)."""
        p0 = self.pages[0]
        config, sign = p0[AXIS_MAP_CONFIG], p0[AXIS_MAP_SIGN]
        if config == DEFAULT_AXIS_MAP and not sign & 0x07:
            return v
        axes = (config & 3, (config >> 2) & 3, (config >> 4) & 3)
        if sorted(axes) != [0, 1, 2]:
            return v
        signs = (-1.0 if sign & 4 else 1.0, -1.0 if sign & 2 else 1.0, -1.0 if sign & 1 else 1.0)
        return (signs[0] * v[axes[0]], signs[1] * v[axes[1]], signs[2] * v[axes[2]])

    def _remapped_heading(self, heading: float) -> float:
        """The heading of the remapped frame's x axis (tilt-compensated), for a sensor frame at `heading`."""
        h = math.radians(heading)
        up = self._remap((0.0, 0.0, 1.0))
        north = self._remap((math.cos(h), math.sin(h), 0.0))  # horizontal north, in the remapped frame
        east = (north[1] * up[2] - north[2] * up[1], north[2] * up[0] - north[0] * up[2],
                north[0] * up[1] - north[1] * up[0])
        x_up = up[0]
        x_h = (1.0 - x_up * up[0], -x_up * up[1], -x_up * up[2])
        return math.degrees(math.atan2(sum(a * b for a, b in zip(x_h, east, strict=True)),
                                       sum(a * b for a, b in zip(x_h, north, strict=True)))) % 360.0

    def _calibration(self, now: float, acc_on: int, mag_on: int, gyro_on: int) -> int:
        running = now - self.fusion_since
        self._seen_sectors[int(self._true_heading_deg() // 10) % 36] = 1
        covered = 10 * sum(self._seen_sectors)
        gyro = 3 if gyro_on and running >= 0.5 else 0
        acc = 3 if acc_on and running >= 1.0 else 0
        mag = sum(covered >= d for d in MAG_CALIB_DEG) if mag_on else 0
        system = mag if gyro == 3 and acc == 3 else 0
        return system << 6 | gyro << 4 | acc << 2 | mag

    def _update_outputs(self, now: float, missed: int = 0) -> None:
        """The 100 Hz output, written into the data registers (CONFIG: all zero)."""
        p0 = self.pages[0]
        mode = self.mode
        if self.params["SIM_IMU_FREEZE"]:
            return
        if mode == MODE_CONFIG or now < self.mode_ready_at:
            if mode == MODE_CONFIG:
                p0[ACC_DATA:TEMP] = bytes(TEMP - ACC_DATA)
                self._estimate_deg = None
            return
        acc_on, mag_on, gyro_on = SENSORS.get(mode, (0, 0, 0))
        fusion = mode in FUSION_MODES
        unit = p0[UNIT_SEL]
        gyro_dps = math.degrees(self.yaw_rate_radps) + self.params["SIM_IMU_GYRO_BIAS_DPS"]
        if self.params["SIM_IMU_GYRO_NOISE_DPS"]:
            gyro_dps += self.rng.gauss(0.0, self.params["SIM_IMU_GYRO_NOISE_DPS"])
        gyro_scale = 16.0 if not unit & 0x02 else 900.0 * math.pi / 180.0  # 16 LSB per dps, or 900 per rad/s
        ax, ay = self.accel_body
        acc_scale = 100.0 if not unit & 0x01 else 1000.0 / GRAVITY
        mx, my = self._mag_body()
        acc = self._remap((ax * acc_scale, ay * acc_scale, GRAVITY * acc_scale)) if acc_on else (0, 0, 0)
        mag = self._remap((mx * 16, my * 16, EARTH_FIELD_VERTICAL_UT * 16)) if mag_on else (0, 0, 0)
        gyr = self._remap((0.0, 0.0, gyro_dps * gyro_scale)) if gyro_on else (0, 0, 0)
        euler, quat, lia, grv = 0.0, (0.0, 0.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0)
        if fusion:
            heading = self._fuse(mode, missed)
            noise = self.params["SIM_IMU_NOISE_DEG"]
            if noise:
                heading = (heading + self.rng.gauss(0.0, noise)) % 360.0
            if p0[AXIS_MAP_CONFIG] != DEFAULT_AXIS_MAP or p0[AXIS_MAP_SIGN] & 0x07:
                heading = self._remapped_heading(heading)
            # 900 LSB/rad, else 16 LSB/deg; 0 .. just under a full turn, as the chip has it
            euler = round(math.radians(heading) * 900.0) % 5655 if unit & 0x04 else round(heading * 16.0) % 5760
            half = -math.radians(heading) / 2.0
            quat = (math.cos(half) * 16384, 0.0, 0.0, math.sin(half) * 16384)
            lia = self._remap((ax * acc_scale, ay * acc_scale, 0.0))
            grv = self._remap((0.0, 0.0, GRAVITY * acc_scale))
        # ACC, MAG, GYR, EUL (heading, roll, pitch), QUA (w, x, y, z), LIA, GRV: 22 int16 from 0x08, at once
        values = (*acc, *mag, *gyr, euler, 0, 0, *quat, *lia, *grv)
        # saturated to int16 (a comprehension with compares: max/min in a generator took 4x as long, 100 times a
        # simulated second)
        words = [-32768 if r < -32768 else 32767 if r > 32767 else r for r in map(round, values)]
        _DATA.pack_into(p0, ACC_DATA, *words)
        p0[TEMP] = 25
        p0[CALIB_STAT] = self._calibration(now, acc_on, mag_on, gyro_on)
        p0[SYS_STATUS] = 5 if fusion else 4  # fusion algorithm running / sensor system running without it

    # -- time ------------------------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        self.sim_time = now
        if now >= self.silent_until and self.silent_until > -math.inf:
            self.silent_until = -math.inf
            self._defaults()
        tick = math.floor(now / FUSION_PERIOD_S + 1e-9)  # the fusion output changes on a 100 Hz grid
        if tick > self._fusion_tick:
            missed = min(tick - self._fusion_tick - 1, 1 << 20)
            self._fusion_tick = tick
            self._update_outputs(tick * FUSION_PERIOD_S, missed)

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
        fusion = self.mode in FUSION_MODES  # page 1's sensor configuration: CONFIG or a non-fusion mode (§3.5)
        if not in_config and (page_no == 1 and fusion and any(r != PAGE_ID for r in regs)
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
                    self._estimate_deg = None  # the fusion starts again in the new mode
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
