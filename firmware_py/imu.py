"""BNO055 over UART (docs/micropython.md §4): reset, NDOF fusion, heading and yaw rate in one 8-byte
read (gyro 0x14..0x19 + Euler heading 0x1A..0x1B), calibration status, heading unwrap.

Convention: the BNO055 heading is a compass heading (clockwise, degrees x 16); the firmware's yaw psi is
counter-clockwise positive in milliradians, unwrapped: psi = -heading. Gyro z (1/16 dps) is +psi_dot."""

_START, _READ, _WRITE = 0xAA, 0x01, 0x00
_OPR_MODE, _SYS_TRIGGER, _PWR_MODE, _PAGE_ID, _CHIP_ID, _CALIB = 0x3D, 0x3F, 0x3E, 0x07, 0x00, 0x35
_GYR_Z_AND_HEADING = 0x18  # gyro z (2) then Euler heading (2)
MRAD_PER_LSB_NUM = 31416  # 1/16 deg in mrad = pi*1000/(180*16) = 1.0908...: x 31416 / 28800
MRAD_PER_LSB_DEN = 28800
FULL_TURN_MRAD = 6283
CHIP_WAIT_US = 1000000  # the chip answers ~650 ms after power-up or a reset (POR time, datasheet Table 0-2)
WRITE_TRIES = 3


class Bno055:
    def __init__(self, port, clock, timeout_us=5000):
        self.port = port
        self.clock = clock
        self.timeout_us = timeout_us
        self._tx = bytearray(5)
        self._rx = bytearray(16)
        self._mv = memoryview(self._rx)
        # a read resumes where the last stopped: one view per offset a reply can stop at (the longest is 6 bytes,
        # the cyclic read's; 32 bytes of heap each on the unix port)
        self._views = [self._mv[k:] for k in range(6)]
        self._tx4 = memoryview(self._tx)[:4]
        # the cyclic read's request, made once: one send a cycle, no bytes to write (~1.6k instructions a cycle)
        self._read_cyclic = bytes((_START, _READ, _GYR_Z_AND_HEADING, 4))
        self.heading_mrad = 0  # wrapped compass heading converted to CCW yaw, -pi..pi
        self.yaw_mrad = 0  # unwrapped CCW yaw
        self.ready = False  # init() succeeded (in NDOF): until then its registers are no heading
        self.yaw_rate_mradps = 0
        self.calib = 0  # CALIB_STAT: sys, gyro, accel, mag levels (2 bits each, 3 = calibrated)
        self.ok = False  # the last read gave data
        self.fresh = False  # this cycle's read gave data
        self.errors = 0
        self.bad_data = 0  # replies whose values are out of the chip's range
        self.heading_lsb = -1  # the raw values of the last good read (the health checks compare them)
        self.gyro_lsb = 0
        self._have = False
        self._prev_heading_lsb = 0
        self._turns = 0

    def _request(self, op, reg, length, value=0):
        tx = self._tx
        tx[0] = _START
        tx[1] = op
        tx[2] = reg
        tx[3] = length
        if op == _WRITE:
            tx[4] = value
            self.port.send(tx)
        else:
            self.port.send(self._tx4)

    def _receive(self, want):
        """Read a reply of `want` bytes into _rx; the count received (fewer on timeout or error)."""
        got = 0
        start = self.clock.ticks_us()
        while got < want:
            n = self.port.recv_into(self._views[got])
            if n:
                got += n
                if got >= 2 and self._rx[0] == 0xEE:
                    return got
                continue
            left = self.timeout_us - self.clock.ticks_diff(self.clock.ticks_us(), start)
            if left <= 0 or not self.port.wait(left):
                break
        return got

    def write(self, reg, value):
        self._request(_WRITE, reg, 1, value)
        got = self._receive(2)
        return got == 2 and self._rx[0] == 0xEE and self._rx[1] == 0x01

    def read_reg(self, reg):
        self._request(_READ, reg, 1)
        got = self._receive(3)
        if got == 3 and self._rx[0] == 0xBB:
            return self._rx[2]
        return -1

    def init(self):
        """Chip id, reset (the chip does not acknowledge it), normal power, page 0, NDOF. None or a reason.
        The chip is silent for 650 ms after power-up or a reset: its id is polled until it answers, and each
        write is tried WRITE_TRIES times (a late or lost acknowledgement at boot is not a dead IMU)."""
        clock = self.clock
        self.ready = False
        error = self._wait_for_chip(CHIP_WAIT_US)
        if error is not None:
            return error
        self.write(_OPR_MODE, 0x00)
        self._request(_WRITE, _SYS_TRIGGER, 1, 0x20)
        clock.sleep_until(clock.ticks_add(clock.ticks_us(), 650000))
        error = self._wait_for_chip(CHIP_WAIT_US)
        if error is not None:
            return error + " after reset"
        for reg, value in ((_PWR_MODE, 0x00), (_PAGE_ID, 0x00), (_SYS_TRIGGER, 0x00), (_OPR_MODE, 0x0C)):
            tries = 1
            while not self.write(reg, value):
                if tries >= WRITE_TRIES:
                    return "IMU: write " + str(reg) + " failed"
                tries += 1
                self._drain()
        clock.sleep_until(clock.ticks_add(clock.ticks_us(), 20000))
        self.ready = True
        return None

    def _wait_for_chip(self, within_us):
        """Read the chip id until it answers (every 10 ms, up to within_us): None, or why not."""
        clock = self.clock
        start = clock.ticks_us()
        while True:
            chip = self.read_reg(_CHIP_ID)
            if chip == 0xA0:
                return None
            if chip >= 0:
                return "IMU: not a BNO055 (chip id " + str(chip) + ")"
            if clock.ticks_diff(clock.ticks_us(), start) >= within_us:
                return "IMU: no BNO055 (chip id)"
            self._drain()
            clock.sleep_until(clock.ticks_add(clock.ticks_us(), 10000))

    def _drain(self):
        while self.port.recv_into(self._rx):
            pass

    def read_calibration(self):
        value = self.read_reg(_CALIB)
        if value >= 0:
            self.calib = value
        return value >= 0

    def update(self):
        """One read of yaw rate and heading; False (and counted) if it failed."""
        self.request()
        return self.collect()

    def request(self):
        """Ask for yaw rate and heading (collect() reads the answer): the bus work can overlap the wait."""
        self.fresh = False
        self.port.send(self._read_cyclic)

    def collect(self):
        got = self._receive(6)
        rx = self._rx
        if got != 6 or rx[0] != 0xBB or rx[1] != 4:
            self.errors += 1
            self.ok = False
            self._drain()
            return False
        gz = rx[2] | (rx[3] << 8)
        if gz & 0x8000:
            gz -= 0x10000
        heading = rx[4] | (rx[5] << 8)  # 0..5759 (1/16 deg)
        if heading >= 5760 or gz > 32000 or gz < -32000:  # not a heading; gyro beyond its 2000 dps range
            self.errors += 1
            self.bad_data += 1
            self.ok = False
            return False
        self.heading_lsb = heading
        self.gyro_lsb = gz
        self.yaw_rate_mradps = gz * MRAD_PER_LSB_NUM // MRAD_PER_LSB_DEN
        # unwrap: a jump of more than half a turn is a wrap
        if self._have:
            step = heading - self._prev_heading_lsb
            if step > 2880:
                self._turns -= 1
            elif step < -2880:
                self._turns += 1
        self._have = True
        self._prev_heading_lsb = heading
        unwrapped_lsb = heading + 5760 * self._turns
        self.yaw_mrad = -(unwrapped_lsb * MRAD_PER_LSB_NUM // MRAD_PER_LSB_DEN)
        yaw = -(heading * MRAD_PER_LSB_NUM // MRAD_PER_LSB_DEN)
        if yaw < -3142:
            yaw += FULL_TURN_MRAD
        self.heading_mrad = yaw
        self.ok = True
        self.fresh = True
        return True
