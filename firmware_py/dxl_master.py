"""DYNAMIXEL 2.0 master for the two XC430-T150BB-T servos: start-up, cyclic bulk write of goals and one sync
read of everything the firmware needs to know each cycle, timeouts and retries with counters. Buffers are
made once; the cyclic path allocates nothing.

The cyclic read goes through Indirect Data 1-16 (address 224): at start-up each servo's Indirect Address 1-16
is pointed at Present Load, Velocity and Position, Torque Enable, Hardware Error Status, Bus Watchdog, Present
Temperature, Present Input Voltage and Realtime Tick (Indirect Address takes RAM items only: 64..661), so one
sync read a cycle says what each servo really does (its torque, its watchdog), not what it was told. A servo
that rebooted has lost that mapping (RAM defaults): its read then gives Torque Enable 0, which the supervisor
acts on.

Replies are timed by the servo's own clock: Realtime Tick is the servo's millisecond counter when it took the
instruction, so (request time - tick) is the same for every prompt answer (smaller when the request reached
the servo late: its data is then fresher, not older). A reply that came after its timeout and is taken for the
answer to a later, identical read (DynamixelSDK's weakness) carries an older tick: more than LATE_MS older
than that baseline, it is stale, counted and dropped. So a read is either fresh or failed, and no state older
than the timeout is ever acted on.
"""

from array import array

from firmware_py.dxl2 import Dxl2Receiver, InstructionEncoder, dxl_goals_patch, dxl_state_take
from firmware_py.gen.dxl_consts import (
    ADDR_BUS_WATCHDOG,
    ADDR_GOAL_POSITION,
    ADDR_GOAL_VELOCITY,
    ADDR_HARDWARE_ERROR_STATUS,
    ADDR_HOMING_OFFSET,
    ADDR_INDIRECT_ADDRESS_1,
    ADDR_INDIRECT_DATA_1,
    ADDR_OPERATING_MODE,
    ADDR_PRESENT_INPUT_VOLTAGE,
    ADDR_PRESENT_LOAD,
    ADDR_PRESENT_POSITION,
    ADDR_PRESENT_TEMPERATURE,
    ADDR_PRESENT_VELOCITY,
    ADDR_REALTIME_TICK,
    ADDR_RETURN_DELAY_TIME,
    ADDR_STATUS_RETURN_LEVEL,
    ADDR_TORQUE_ENABLE,
    ALERT_BIT,
    ERR_RESULT_FAIL,
    ERROR_NAMES,
    HW_ERROR_NAMES,
    INST_STATUS,
    MODE_POSITION,
    MODE_VELOCITY,
    MODEL_NUMBER,
)

# the cyclic read, through Indirect Data: (item address, size) in the order the bytes come back
STATE_ITEMS = (
    (ADDR_PRESENT_LOAD, 2),
    (ADDR_PRESENT_VELOCITY, 4),
    (ADDR_PRESENT_POSITION, 4),
    (ADDR_TORQUE_ENABLE, 1),
    (ADDR_HARDWARE_ERROR_STATUS, 1),
    (ADDR_BUS_WATCHDOG, 1),
    (ADDR_PRESENT_TEMPERATURE, 1),
    (ADDR_PRESENT_INPUT_VOLTAGE, 2),
    (ADDR_REALTIME_TICK, 2),
)
STATE_LEN = 18  # bytes per servo, decoded in this order by dxl_state_take (firmware_py.viper; a test checks it)
# the freshness rule's figures (ServoMaster._taken): dxl_state_take has them as literals, and a test checks it
# against a model of the rule made from these
LATE_MS = 2  # a reply whose tick is older than this (beyond the baseline) answered an earlier read
FOLLOW_REPLIES = 16  # replies in a row on one side of the baseline before it follows the clocks' drift by 1 ms
REBASE_LATE = 12  # replies of one servo in a row judged late: the baseline is wrong, taken again
TICK_MASK = 0x7FFF  # Realtime Tick counts ms modulo 32768
MOTOR2_HOMING_OFFSET = 2048  # theta2 = 0 at register 2048: +-90 deg never crosses 0/4095 in position mode
BUS_WATCHDOG_20MS = 25  # the servos stop on their own after 500 ms without an instruction (a hung board)
WATCHDOG_TRIPPED = 255  # what Bus Watchdog reads after it ran out (goal writes are then refused)
MAX_STATUS = 96  # the longest status this master takes (ours are at most 27 bytes)


def hw_error_text(bits):
    """'OVERLOAD+OVERHEATING' for Hardware Error Status bits (allocates: not for the hot path)."""
    out = ""
    for b in range(8):
        if bits & (1 << b):
            name = HW_ERROR_NAMES[b] or ("bit" + str(b))
            out = name if not out else out + "+" + name
    return out or "none"


def _indirect_map():
    """Indirect Address 1..16 values (2 bytes each, little-endian) for STATE_ITEMS."""
    out = bytearray(2 * STATE_LEN)
    k = 0
    for address, size in STATE_ITEMS:
        for b in range(size):
            out[2 * k] = (address + b) & 0xFF
            out[2 * k + 1] = (address + b) >> 8
            k += 1
    return out


class ServoMaster:
    def __init__(self, port, clock, ids=(1, 2), timeout_us=3000, retries=1):
        if len(ids) != 2:
            raise ValueError("servo_ids: the fish has two servos, got " + str(len(ids)))
        self.port = port
        self.clock = clock
        self.ids = bytearray(ids)
        self.n = len(ids)
        self.enc = InstructionEncoder(128)
        self.rx = Dxl2Receiver(MAX_STATUS)
        self.timeout_us = timeout_us
        self.retries = retries
        # what each servo does, as read back, and the freshness rule's state: one array('i') that dxl_state_take
        # fills where a status lies (its layout is in that function's docstring), seen through one view per item
        self._st = array("i", bytes(4 * 28))
        v = memoryview(self._st)
        self.load = v[0:2]  # Present Load (0.1 %)
        self.vel = v[2:4]  # Present Velocity (0.229 rpm)
        self.pos = v[4:6]  # Present Position (pulses)
        self.torque = v[6:8]  # Torque Enable as read back
        self.hw_error = v[8:10]  # Hardware Error Status as read back (0x100: alert bit seen)
        self.watchdog = v[10:12]  # Bus Watchdog as read back (255: it ran out)
        self.temperature_c = v[12:14]  # Present Temperature
        self.voltage_dv = v[14:16]
        self.tick_offset = v[16:18]  # (request ms - Realtime Tick) of a prompt reply, -1 unknown
        self._drift = v[18:20]  # replies in a row above (+) or below (-) the baseline, 16-bit two's complement
        self._late_run = v[20:22]  # replies in a row judged late
        # st[22]: this master's own ms counter (mod 32768) at the last state request; st[25]: the servos that
        # answered the read under way (bit k)
        self.fresh = v[26:28]  # 1: this cycle's read gave servo k's state (its figures above are this cycle's)
        self.tick_offset[0] = -1
        self.tick_offset[1] = -1
        self._st[23] = self.ids[0]
        self._st[24] = self.ids[1]
        self.mode = [MODE_VELOCITY] * self.n  # the mode this master set
        self.torque_wanted = bytearray(b"\x01\x01")  # the Torque Enable this master set (0: released on purpose)
        self.rebased = 0  # baselines taken again after REBASE_LATE late replies in a row
        self.late = 0  # state replies that answered an earlier read (too old), dropped
        self._ms_us = 0
        self._ms_tick = clock.ticks_us()
        self._bw_ids = bytearray(ids)
        self._bw_addrs = [ADDR_GOAL_VELOCITY] * self.n
        self._bw_sizes = [4] * self.n
        self._bw_values = [0] * self.n
        self._map = _indirect_map()
        # constant requests, encoded once
        n = self.enc.sync_read(ADDR_INDIRECT_DATA_1, STATE_LEN, self.ids, self.n)
        self._req_state = bytes(self.enc.buf[:n])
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
        self.last_status_error = 0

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
        rx = self.rx
        port = self.port
        while True:
            n = rx.fill(port)
            if not n and rx.w == rx.r:
                break  # (as it nearly always is: nothing came, nothing held)
            while rx.poll_packet(True) > 0:
                self.stale += 1
            if not n:
                break
        rx.reset()

    def _index(self, dxl_id):
        """Which of the two servos dxl_id is (0 or 1), -1 for neither."""
        ids = self.ids
        if ids[0] == dxl_id:
            return 0
        if ids[1] == dxl_id:
            return 1
        return -1

    def _collect(self, count, nparams):
        """Receive `count` statuses (one per servo) with `nparams` parameters, each taken by dxl_state_take;
        False on timeout. A status of another length answers something else: skipped and counted stale.
        (In three functions: one would keep 17 words of locals and stack, a frame MicroPython takes from the heap.)"""
        self._st[25] = 0  # the servos that answered this read (bit k)
        got = 0
        start = self.clock.ticks_us()
        while True:
            n = self.rx.fill(self.port)
            if n or self.rx.w > self.rx.r:  # (nothing came, nothing held: no status to look for)
                got += self._take_statuses(nparams)
                if got >= count:
                    return True
            if n or self._wait_reply(start):
                continue
            # the timeout: what came by now is all there is (a status that came just now is taken, not dropped)
            self.rx.fill(self.port)
            got += self._take_statuses(nparams, True)
            if got >= count:
                return True
            self.timeouts += 1
            return False

    def _take_statuses(self, nparams, idle=False):
        """The statuses the receiver holds: each first answer of one of the servos is taken (dxl_state_take) and
        marked in st[25]; returns how many were. idle: the line is quiet, an incomplete frame will not complete."""
        rx = self.rx
        got = self._take_clean() if nparams == STATE_LEN else 0
        while rx.poll_packet(idle) > 0:
            if rx.instruction != INST_STATUS:
                continue
            k = self._index(rx.id)
            if k < 0 or self._st[25] & (1 << k):
                continue
            if rx.params_len != nparams and not rx.error & 0x7F:
                self.stale += 1
                continue
            if rx.error & 0x7F:
                self.errors += 1
                self._st[25] |= 1 << k
            elif not self._on_state():  # a method call, not a bound method passed in: no allocation
                continue  # not an answer to this request: keep waiting for the real one
            if rx.error & ALERT_BIT:
                self.hw_error[k] = self.hw_error[k] | 0x100  # alert seen; the state read gives the bits
            got += 1
        return got

    def _take_clean(self):
        """_take_statuses' common case, at the receiver's read position: each clean state status
        (Dxl2Receiver.poll_clean_status) is taken where it lies by one call (dxl_state_take), not copied out first;
        returns how many were taken. The first that is not clean, and all after it, are left to the general way.
        (The cycle's servo read, the firmware's part: ~105k -> ~52k instructions on the unix port.)"""
        rx = self.rx
        got = 0
        while rx.poll_clean_status(STATE_LEN):
            n = dxl_state_take(rx.buf, rx.frame_start + 9, self._st)
            if n & 3 == 1:  # taken (-1: not ours, or that servo answered already)
                got += 1
            elif n >= 0:
                got += self._taken(n)
        return got

    def _wait_reply(self, start):
        """Wait for more of a reply, until timeout_us after `start`; False at the timeout."""
        left = self.timeout_us - self.clock.ticks_diff(self.clock.ticks_us(), start)
        return left > 0 and self.port.wait(left)

    def _status_ok(self, dxl_id, min_params=0):
        """Wait for one status from dxl_id with at least min_params parameters; True if it came without an
        error number (the error byte is kept in last_status_error either way)."""
        start = self.clock.ticks_us()
        rx = self.rx
        port = self.port
        while True:
            n = rx.fill(port)
            while rx.poll_packet() > 0:
                if rx.instruction == INST_STATUS and rx.id == dxl_id and rx.params_len >= min_params:
                    self.last_status_error = rx.error
                    if rx.error & 0x7F:
                        self.last_error = ERROR_NAMES[rx.error & 0x7F]
                        return False
                    return True
            if n:
                continue
            if not self._wait_reply(start):
                self.timeouts += 1
                self.last_error = "timeout"
                self.last_status_error = -1
                return False

    def write_checked(self, dxl_id, address, value, size):
        for _ in range(self.retries + 1):
            self._send(self.enc.write(dxl_id, address, value, size))
            if self._status_ok(dxl_id):
                return True
        return False

    def _write_bytes_checked(self, dxl_id, address, data):
        for _ in range(self.retries + 1):
            self._send(self.enc.write_bytes(dxl_id, address, data, len(data)))
            if self._status_ok(dxl_id):
                return True
        return False

    def read_u8(self, dxl_id, address):
        """One READ of a byte; -1 if no clean answer."""
        for _ in range(self.retries + 1):
            self._send(self.enc.read(dxl_id, address, 1))
            if self._status_ok(dxl_id, 1):
                return self.rx.param_u8(0)
        return -1

    def _failure(self, k, what):
        """The reason a start-up step failed: the servo's hardware error bits when it has some (a servo with a
        hardware error refuses torque with Result Fail and sets the alert bit), else the status error."""
        dxl_id = self.ids[k]
        why = self.last_error
        if self.last_status_error >= 0 and (self.last_status_error & ALERT_BIT
                                            or self.last_status_error & 0x7F == ERR_RESULT_FAIL):
            bits = self.read_u8(dxl_id, ADDR_HARDWARE_ERROR_STATUS)
            if bits > 0:
                self.hw_error[k] = bits
                return "servo " + str(dxl_id) + ": hardware error " + hw_error_text(bits) + " (" + what + ")"
        return "servo " + str(dxl_id) + ": " + what + " failed: " + why

    # -- start-up ----------------------------------------------------------------------------------------
    def startup(self):
        """Ping both servos, check the model and set each up (setup()). None or a one-line reason."""
        for k in range(self.n):
            error = self.setup(k, MODE_VELOCITY)
            if error is not None:
                return error
        return None

    def setup(self, k, mode):
        """Ping servo k, check its model, then torque off, Status Return Level 2, Return Delay Time 0, homing,
        `mode`, the indirect map of the cyclic read, goal 0 (velocity mode), torque on. None or a reason."""
        dxl_id = self.ids[k]
        self.tick_offset[k] = -1  # a servo set up again may have rebooted: its clock starts again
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
            (ADDR_TORQUE_ENABLE, 0, 1, "torque off"),
            (ADDR_STATUS_RETURN_LEVEL, 2, 1, "status return level"),  # a status for every instruction
            (ADDR_RETURN_DELAY_TIME, 0, 1, "return delay time"),
            (ADDR_HOMING_OFFSET, MOTOR2_HOMING_OFFSET if k == 1 else 0, 4, "homing offset"),
            (ADDR_OPERATING_MODE, mode, 1, "operating mode"),
        )
        for address, value, size, what in steps:
            if not self.write_checked(dxl_id, address, value, size):
                return self._failure(k, what)
        if not self._write_bytes_checked(dxl_id, ADDR_INDIRECT_ADDRESS_1, self._map):
            return self._failure(k, "indirect map")
        if mode == MODE_VELOCITY and not self.write_checked(dxl_id, ADDR_GOAL_VELOCITY, 0, 4):
            return self._failure(k, "goal velocity")
        if not self.write_checked(dxl_id, ADDR_TORQUE_ENABLE, 1, 1):
            return self._failure(k, "torque on")
        self.mode[k] = mode
        self.torque_wanted[k] = 1
        return None

    def arm_watchdog(self, k=-1):
        """Arm the Bus Watchdog of servo k (all with -1), after writing 0, which clears one that ran out and now
        refuses goals: from here on the firmware must talk to the servos at least every 500 ms, or they stop
        by themselves. None or a reason."""
        for j in range(self.n):
            if k >= 0 and j != k:
                continue
            for value in (0, BUS_WATCHDOG_20MS):
                if not self.write_checked(self.ids[j], ADDR_BUS_WATCHDOG, value, 1):
                    return self._failure(j, "bus watchdog")
        return None

    def recover(self, k):
        """Set servo k up again from scratch in the mode it should be in (after a reboot, a brown-out, a tripped
        watchdog): None or a reason. The watchdog is cleared first: while it reads 255 goals are refused."""
        if not self.write_checked(self.ids[k], ADDR_BUS_WATCHDOG, 0, 1):
            return self._failure(k, "bus watchdog")
        error = self.setup(k, self.mode[k])
        if error is None:
            error = self.arm_watchdog(k)
        return error

    def reboot(self, which):
        """REBOOT the servos whose bit is set in `which` and wait for them to boot (~100 ms; a hardware error
        stays until a reboot). Their state is unknown until the next read."""
        clock = self.clock
        for k in range(self.n):
            if which & (1 << k):
                self._send(self.enc.reboot(self.ids[k]))
                self._status_ok(self.ids[k])
                self.hw_error[k] = 0
                self.fresh[k] = False
        clock.sleep_until(clock.ticks_add(clock.ticks_us(), 300000))

    def set_torque(self, k, on):
        """Torque Enable of servo k on (1) or off (0), and expected so (the supervisor compares what it reads back
        with torque_wanted). False if the servo did not confirm."""
        self.torque_wanted[k] = on
        return self.write_checked(self.ids[k], ADDR_TORQUE_ENABLE, on, 1)

    def set_mode(self, k, mode):
        """Operating Mode is in EEPROM: torque off, write, torque on (the servo sets its goal position to the
        present one at torque-on, so nothing jumps). If the servo does not confirm (its replies are lost: the
        failsafe for lost servo comms comes through here), the three writes go out once more unconfirmed, as
        a servo that still hears the bus obeys them; False then, the mode taken as set."""
        dxl_id = self.ids[k]
        ok = self.write_checked(dxl_id, ADDR_TORQUE_ENABLE, 0, 1)
        ok = ok and self.write_checked(dxl_id, ADDR_OPERATING_MODE, mode, 1)
        ok = ok and self.write_checked(dxl_id, ADDR_TORQUE_ENABLE, 1, 1)
        if not ok:
            for address, value in ((ADDR_TORQUE_ENABLE, 0), (ADDR_OPERATING_MODE, mode), (ADDR_TORQUE_ENABLE, 1)):
                self._send(self.enc.write(dxl_id, address, value, 1))
                self.port.wait(self.timeout_us)  # the status, if any, is flushed before the next write
        self.mode[k] = mode
        self.torque_wanted[k] = 1
        return ok

    # -- cyclic ------------------------------------------------------------------------------------------------
    def _on_state(self):
        """The state status the general way copied out (rx.packet), taken as _take_clean's are: 1 or 0."""
        rx = self.rx
        return self._taken(dxl_state_take(rx.packet, rx.params_start, self._st))

    def _taken(self, said):
        """1 if dxl_state_take took the state (it said 4 * k + how: how 1 taken, 2 judged late but the baseline
        taken again from it), 0 if not (how 0: judged late, dropped; -1: not one of ours, or answered already);
        the late ones counted.

        Freshness: d = (request ms - tick) is the clocks' offset less the request's transit delay: a request that
        reached the servo late (a busy board, a slow adapter) gives a smaller d and fresher data, and is taken
        without moving the baseline; a reply to an earlier request gives a larger d, more than LATE_MS: late. The
        baseline follows the clocks' slow drift (FOLLOW_REPLIES replies in a row to one side move it 1 ms), and
        REBASE_LATE replies in a row judged late say the baseline itself is wrong (a stale reply cannot repeat:
        input is flushed before every request), so it is taken again from the reply."""
        if said < 0:
            return 0
        if said & 3 == 1:
            return 1
        self.late += 1
        if not said & 3:
            return 0
        self.rebased += 1
        return 1

    def _stamp(self):
        """This master's ms counter (mod 32768, from wrap-safe tick differences) at a state request."""
        clock = self.clock
        now = clock.ticks_us()
        d = clock.ticks_diff(now, self._ms_tick)
        self._ms_tick = now
        if d > 0:
            us = self._ms_us + d
            ms = us // 1000
            self._ms_us = us - ms * 1000
            self._st[22] = (self._st[22] + ms) & TICK_MASK  # the request's ms (dxl_state_take's st[22])

    def request_state(self):
        """Send the sync read of the cyclic state (collect_state() takes the replies)."""
        self.fresh[0] = 0
        self.fresh[1] = 0
        self._stamp()
        self._request(self._req_state)

    def collect_state(self):
        """The replies to request_state(), with retries; False if they did not all come."""
        for attempt in range(self.retries + 1):
            if attempt:
                self.retried += 1
                self._stamp()
                self._request(self._req_state)
            if self._collect(self.n, STATE_LEN):
                self.consecutive_failures = 0
                return True
        self.consecutive_failures += 1
        return False

    def read_state(self):
        """One sync read of the cyclic state from every servo (with retries)."""
        self.request_state()
        return self.collect_state()

    def write_goals(self, goal1_velocity, goal2):
        """Bulk write: motor 1's Goal Velocity, motor 2's Goal Velocity or Goal Position (by its mode).
        Patches the prebuilt packet; falls back to the encoder if the bytes would need stuffing."""
        address2 = ADDR_GOAL_POSITION if self.mode[1] == MODE_POSITION else ADDR_GOAL_VELOCITY
        # layout: header(7) 0x93 | id1 a a l l v v v v | id2 a a l l v v v v | crc (dxl_goals_patch)
        if dxl_goals_patch(self._goal, goal1_velocity, address2, goal2):
            self.port.send(self._goal)
        else:
            self._write_goals_stuffed(goal1_velocity, goal2, address2)

    def _write_goals_stuffed(self, goal1_velocity, goal2, address2):
        """write_goals' packet when its bytes need stuffing: made by the encoder."""
        self._bw_values[0] = goal1_velocity
        self._bw_values[1] = goal2
        self._bw_addrs[1] = address2
        self._send(self.enc.bulk_write(self._bw_ids, self._bw_addrs, self._bw_sizes, self._bw_values, self.n))
