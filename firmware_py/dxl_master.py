"""DYNAMIXEL 2.0 master for the two XC430-T150BB-T servos: start-up, cyclic bulk write of goals and one
sync read of present load/velocity/position, slow reads of hardware error and voltage, timeouts and
retries with counters. Buffers are made once; the cyclic path allocates nothing."""

from firmware_py.dxl2 import Dxl2Receiver, InstructionEncoder, i16, i32, u16
from firmware_py.framing import crc16
from firmware_py.gen.dxl_consts import (
    ADDR_BUS_WATCHDOG,
    ADDR_GOAL_POSITION,
    ADDR_GOAL_VELOCITY,
    ADDR_HARDWARE_ERROR_STATUS,
    ADDR_HOMING_OFFSET,
    ADDR_OPERATING_MODE,
    ADDR_PRESENT_INPUT_VOLTAGE,
    ADDR_PRESENT_LOAD,
    ADDR_RETURN_DELAY_TIME,
    ADDR_STATUS_RETURN_LEVEL,
    ADDR_TORQUE_ENABLE,
    ALERT_BIT,
    ERROR_NAMES,
    INST_STATUS,
    MODE_POSITION,
    MODE_VELOCITY,
    MODEL_NUMBER,
)

STATE_LEN = 10  # Present Load (2) + Present Velocity (4) + Present Position (4), from address 126
MOTOR2_HOMING_OFFSET = 2048  # theta2 = 0 at register 2048: +-90 deg never crosses 0/4095 in position mode
BUS_WATCHDOG_20MS = 25  # the servos stop on their own after 500 ms without an instruction (a hung board)


class ServoMaster:
    def __init__(self, port, clock, ids=(1, 2), timeout_us=3000, retries=1):
        self.port = port
        self.clock = clock
        self.ids = bytearray(ids)
        self.n = len(ids)
        self.enc = InstructionEncoder(128)
        self.rx = Dxl2Receiver(256)
        self._chunk = bytearray(64)
        self.timeout_us = timeout_us
        self.retries = retries
        self.pos = [0] * self.n  # Present Position (pulses)
        self.vel = [0] * self.n  # Present Velocity (0.229 rpm)
        self.load = [0] * self.n  # Present Load (0.1 %)
        self.hw_error = [0] * self.n
        self.voltage_dv = [0] * self.n
        self.mode = [MODE_VELOCITY] * self.n
        self.fresh = [False] * self.n
        self._seen = [False] * self.n
        self._bw_ids = bytearray(ids)
        self._bw_addrs = [ADDR_GOAL_VELOCITY] * self.n
        self._bw_sizes = [4] * self.n
        self._bw_values = [0] * self.n
        # constant requests, encoded once
        n = self.enc.sync_read(ADDR_PRESENT_LOAD, STATE_LEN, self.ids, self.n)
        self._req_state = bytes(self.enc.buf[:n])
        n = self.enc.sync_read(ADDR_HARDWARE_ERROR_STATUS, 1, self.ids, self.n)
        self._req_hw = bytes(self.enc.buf[:n])
        n = self.enc.sync_read(ADDR_PRESENT_INPUT_VOLTAGE, 2, self.ids, self.n)
        self._req_voltage = bytes(self.enc.buf[:n])
        # the cyclic goal write: a bulk write template whose address and value bytes are patched in place
        n = self.enc.bulk_write(self._bw_ids, self._bw_addrs, self._bw_sizes, self._bw_values, self.n)
        self._goal = bytearray(self.enc.buf[:n])
        self._goal_len = n
        self.timeouts = 0
        self.stale = 0  # replies that came too late for their transaction, dropped
        self.errors = 0  # status error bytes other than the alert
        self.retried = 0
        self.consecutive_failures = 0
        self.last_error = ""

    # -- plumbing ------------------------------------------------------------------------------------
    def _send(self, n):
        self._flush_stale()
        self.port.send(self.enc.view(n))

    def _request(self, packet):
        self._flush_stale()
        self.port.send(packet)

    def _flush_stale(self):
        """Drop what came in since the last transaction (a reply that came after its timeout) before a new
        instruction, so it cannot pass for the answer to this one (DynamixelSDK clears the port likewise)."""
        self._drain()
        rx = self.rx
        while rx.poll_packet(True) > 0:
            self.stale += 1
        rx.reset()

    def _drain(self):
        rx = self.rx
        port = self.port
        chunk = self._chunk
        n = port.recv_into(chunk)
        while n:
            rx.feed(chunk, n)
            n = port.recv_into(chunk)

    def _index(self, dxl_id):
        ids = self.ids
        for k in range(self.n):
            if ids[k] == dxl_id:
                return k
        return -1

    def _collect(self, count, handler, nparams):
        """Receive `count` statuses (one per servo) with `nparams` parameters, calling handler(k) for each;
        False on timeout. A status of another length answers something else: skipped and counted stale."""
        seen = self._seen
        for k in range(self.n):
            seen[k] = False
        got = 0
        rx = self.rx
        start = self.clock.ticks_us()
        while got < count:
            self._drain()
            while rx.poll_packet() > 0:
                if rx.instruction != INST_STATUS:
                    continue
                k = self._index(rx.id)
                if k < 0 or seen[k]:
                    continue
                if rx.params_len != nparams and not rx.error & 0x7F:
                    self.stale += 1
                    continue
                seen[k] = True
                got += 1
                if rx.error & ALERT_BIT:
                    self.hw_error[k] = self.hw_error[k] | 0x100  # alert seen; the slow read gives the bits
                if rx.error & 0x7F:
                    self.errors += 1
                else:
                    handler(k)
            if got >= count:
                break
            left = self.timeout_us - self.clock.ticks_diff(self.clock.ticks_us(), start)
            if left <= 0 or not self.port.wait(left):
                self._drain()
                if self.rx.poll_packet(True) > 0:
                    continue
                self.timeouts += 1
                return False
        return True

    def _status_ok(self, dxl_id, min_params=0):
        """Wait for one status from dxl_id with at least min_params parameters; True if it came without an
        error number."""
        start = self.clock.ticks_us()
        rx = self.rx
        while True:
            self._drain()
            while rx.poll_packet() > 0:
                if rx.instruction == INST_STATUS and rx.id == dxl_id and rx.params_len >= min_params:
                    if rx.error & 0x7F:
                        self.last_error = ERROR_NAMES[rx.error & 0x7F]
                        return False
                    return True
            left = self.timeout_us - self.clock.ticks_diff(self.clock.ticks_us(), start)
            if left <= 0 or not self.port.wait(left):
                self.timeouts += 1
                self.last_error = "timeout"
                return False

    def write_checked(self, dxl_id, address, value, size):
        for _ in range(self.retries + 1):
            self._send(self.enc.write(dxl_id, address, value, size))
            if self._status_ok(dxl_id):
                return True
        return False

    # -- start-up ----------------------------------------------------------------------------------------
    def startup(self):
        """Ping both servos, check the model, set Return Delay Time, homing, velocity mode, torque on.
        Returns None or a one-line reason."""
        for k in range(self.n):
            dxl_id = self.ids[k]
            model = -1
            for _ in range(3):
                self._send(self.enc.ping(dxl_id))
                if self._status_ok(dxl_id, 3):
                    model = self.rx.param_u16(0)
                    break
            if model < 0:
                return "servo " + str(dxl_id) + ": no answer to ping"
            if model != MODEL_NUMBER:
                return "servo " + str(dxl_id) + ": model " + str(model) + ", expected " + str(MODEL_NUMBER)
            steps = (
                (ADDR_TORQUE_ENABLE, 0, 1),
                (ADDR_STATUS_RETURN_LEVEL, 2, 1),  # a status for every instruction: writes are confirmed
                (ADDR_RETURN_DELAY_TIME, 0, 1),
                (ADDR_HOMING_OFFSET, MOTOR2_HOMING_OFFSET if k == 1 else 0, 4),
                (ADDR_OPERATING_MODE, MODE_VELOCITY, 1),
                (ADDR_GOAL_VELOCITY, 0, 4),
                (ADDR_TORQUE_ENABLE, 1, 1),
            )
            for address, value, size in steps:
                if not self.write_checked(dxl_id, address, value, size):
                    return "servo " + str(dxl_id) + ": write " + str(address) + " failed: " + self.last_error
            self.mode[k] = MODE_VELOCITY
        return None

    def arm_watchdog(self):
        """Arm each servo's Bus Watchdog (after 0, which clears one that tripped and now refuses goals): from
        here on the firmware must talk to the servos at least every 500 ms, or they stop by themselves."""
        for k in range(self.n):
            for value in (0, BUS_WATCHDOG_20MS):
                if not self.write_checked(self.ids[k], ADDR_BUS_WATCHDOG, value, 1):
                    return "servo " + str(self.ids[k]) + ": bus watchdog: " + self.last_error
        return None

    def set_mode(self, k, mode):
        """Operating Mode is in EEPROM: torque off, write, torque on (the servo sets its goal position to the
        present one at torque-on, so nothing jumps)."""
        dxl_id = self.ids[k]
        ok = self.write_checked(dxl_id, ADDR_TORQUE_ENABLE, 0, 1)
        ok = ok and self.write_checked(dxl_id, ADDR_OPERATING_MODE, mode, 1)
        ok = ok and self.write_checked(dxl_id, ADDR_TORQUE_ENABLE, 1, 1)
        if ok:
            self.mode[k] = mode
        return ok

    # -- cyclic ------------------------------------------------------------------------------------------------
    def _on_state(self, k):
        p = self.rx.packet
        o = self.rx.params_start
        self.load[k] = i16(p, o)
        self.vel[k] = i32(p, o + 2)
        self.pos[k] = i32(p, o + 6)
        self.fresh[k] = True

    def request_state(self):
        """Send the sync read of load, velocity and position (collect_state() takes the replies)."""
        for k in range(self.n):
            self.fresh[k] = False
        self._request(self._req_state)

    def collect_state(self):
        """The replies to request_state(), with retries; False if they did not all come."""
        for attempt in range(self.retries + 1):
            if attempt:
                self.retried += 1
                self._request(self._req_state)
            if self._collect(self.n, self._on_state, STATE_LEN):
                self.consecutive_failures = 0
                return True
        self.consecutive_failures += 1
        return False

    def read_state(self):
        """One sync read of load, velocity and position from every servo (with retries)."""
        self.request_state()
        return self.collect_state()

    def write_goals(self, goal1_velocity, goal2):
        """Bulk write: motor 1's Goal Velocity, motor 2's Goal Velocity or Goal Position (by its mode).
        Patches the prebuilt packet; falls back to the encoder if the bytes would need stuffing."""
        address2 = ADDR_GOAL_POSITION if self.mode[1] == MODE_POSITION else ADDR_GOAL_VELOCITY
        b = self._goal
        # layout: header(7) 0x93 | id1 a a l l v v v v | id2 a a l l v v v v | crc
        b[13] = goal1_velocity & 0xFF
        b[14] = (goal1_velocity >> 8) & 0xFF
        b[15] = (goal1_velocity >> 16) & 0xFF
        b[16] = (goal1_velocity >> 24) & 0xFF
        b[18] = address2
        b[22] = goal2 & 0xFF
        b[23] = (goal2 >> 8) & 0xFF
        b[24] = (goal2 >> 16) & 0xFF
        b[25] = (goal2 >> 24) & 0xFF
        if self.n != 2 or b.find(b"\xff\xff\xfd", 7, 26) >= 0:
            self._bw_values[0] = goal1_velocity
            self._bw_values[1] = goal2
            self._bw_addrs[1] = address2
            self._send(self.enc.bulk_write(self._bw_ids, self._bw_addrs, self._bw_sizes, self._bw_values, self.n))
            return
        crc = crc16(b, 0, 26)
        b[26] = crc & 0xFF
        b[27] = crc >> 8
        self.port.send(b)

    def _on_hw(self, k):
        self.hw_error[k] = self.rx.param_u8(0)

    def _on_voltage(self, k):
        self.voltage_dv[k] = u16(self.rx.packet, self.rx.params_start)

    def read_slow(self, which):
        """Hardware Error Status (which = 0) or Present Input Voltage (1) of every servo."""
        if which == 0:
            self._request(self._req_hw)
            return self._collect(self.n, self._on_hw, 1)
        self._request(self._req_voltage)
        return self._collect(self.n, self._on_voltage, 2)
