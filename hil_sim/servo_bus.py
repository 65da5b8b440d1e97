"""Emulated XC430-T150BB-T servos on one DYNAMIXEL 2.0 bus. No I/O: bytes in with `feed()`, replies out of
`poll()` when their time has come, physics moved on with `advance()`; `hil_sim.server` puts it on a pty.

Behaves as a real servo where a client can tell (docs/dynamixel.md §1.3-1.6, §4.4, §6): Status Return
Level and the broadcast rules (never a late or unasked-for status), Return Delay Time, the error byte and
the alert bit, EEPROM writes only with torque off, REG_WRITE/ACTION, REBOOT/FACTORY_RESET (silent while
booting), CLEAR, CONTROL_TABLE_BACKUP, (fast) sync and bulk reads with one status per servo in order or one
combined unstuffed reply, bus watchdog, hardware errors with the Shutdown mask; writes through indirect data
grouped into whole items; Baud Rate (a client at another rate gets no reply; the servo switches after the status
at its old rate), Protocol Type 1 (Protocol 1.0 ping, read and write), Drive Mode (reverse direction, time-based
profile).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import numpy as np

from hil_sim import control_table as ct
from hil_sim import xc430
from hil_sim.battery import Battery
from hil_sim.jit import slot
from hil_sim.params import SimParams
from hil_sim.replies import ReplyQueue
from hil_sim.xc430 import (
    H_LATCHED,
    H_OVERLOAD_S,
    H_TEMPERATURE_C,
    HEAT_STATE_SIZE,
    HW_INPUT_VOLTAGE,
    LOOP_DT_S,
    MODE_EXTENDED_POSITION,
    MODE_POSITION,
    MODE_PWM,
    MODE_VELOCITY,
    PULSES_PER_REV,
    RAD_PER_PULSE,
    RADPS_PER_VEL_LSB,
    STALL_TORQUE_NM_12V,
    InertiaLoad,
    LoopGains,
    ServoLoops,
)
from protocol import dxl

INST = dxl.INSTRUCTIONS
BAUD_RATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)
CLEAR_KEY = bytes(dxl.SPEC["clear_key"])
BACKUP_KEY = bytes(dxl.SPEC["backup_key"])


class Physics(Protocol):
    """What drives the shafts instead of each servo's own load (hil_sim.plant.swimmer.FishPlant)."""

    def advance(self, n: int, dt: float, now: float) -> float: ...


DRIVE_REVERSE, DRIVE_TIME_BASED = 0x01, 0x04  # Drive Mode bits
_STATUS = ct.ItemRun(("REALTIME_TICK", "MOVING", "MOVING_STATUS"))
_MOTION = ct.ItemRun(("PRESENT_PWM", "PRESENT_LOAD", "PRESENT_VELOCITY", "PRESENT_POSITION"))
_SLOW = ct.ItemRun(("VELOCITY_TRAJECTORY", "POSITION_TRAJECTORY", "PRESENT_INPUT_VOLTAGE", "PRESENT_TEMPERATURE",
                    "BACKUP_READY"))
_STATE = ct.ItemRun(("REGISTERED_INSTRUCTION", "HARDWARE_ERROR_STATUS"))
_INDIRECT_DATA = ct.INDIRECT_DATA
_MOTION_ADDRESS, _MOTION_END = _MOTION.address, _MOTION.end
_STATUS_ADDRESS, _STATUS_END = _STATUS.address, _STATUS.end
_SLOW_ADDRESS, _SLOW_END = _SLOW.address, _SLOW.end
_STATE_ADDRESS, _STATE_END = _STATE.address, _STATE.end


class EmulatedServo:
    """One servo: control table and its behaviour on the bus. Its loops, shaft, heat and the load on its shaft
    are float arrays (rows of the bus's arrays, or its own) that the compiled steps work on: xc430.bus_advance
    standalone, the plant's kernel in the SIL; one model either way."""

    def __init__(self, dxl_id: int, params: SimParams, battery: Battery, load: InertiaLoad | None = None,
                 rows: tuple[np.ndarray, ...] | None = None):
        self.params = params
        self.battery = battery
        self.table = ct.ControlTable(dxl_id=dxl_id)
        self.table.on_write = self._on_write
        inputs, loops, heat, shaft, load_row = rows or (np.zeros(xc430.SERVO_INPUT_SIZE),
                                                        np.zeros(xc430.LOOP_STATE_SIZE), np.zeros(HEAT_STATE_SIZE),
                                                        np.zeros(xc430.SHAFT_STATE_SIZE), np.zeros(xc430.LOAD_SIZE))
        self.inputs = inputs  # what the compiled steps read of its settings (loop_inputs fills it)
        self.loops = ServoLoops(loops)
        self.gains = LoopGains()
        self.load = load or InertiaLoad()
        self.load_row = load_row
        self.load_row[:] = (self.load.inertia_kgm2, self.load.viscous_nms, self.load.coulomb_nm)
        self.shaft = shaft
        self.shaft[:] = 0.0
        self.base_pulses = 0  # multiple of 4096 subtracted from the raw count (mode 3 / CLEAR rebase it)
        self.heat = heat  # latched hardware errors, winding temperature, overload time
        self.heat[:] = 0.0
        self.temperature_c = xc430.AMBIENT_C
        self.offline_until = -math.inf
        self.boot_s = 0.0
        self.registered: tuple[int, bytes] | None = None
        self.backup: bytes | None = None
        self.last_comm_s = 0.0
        self.srl_at_rx = 2
        self._version = -1
        self._params_seq = 0  # bumped by every SIM_* change (forced errors, stall, overload time)
        self._inputs_key: tuple = ()  # what loop_inputs last filled its array from
        self.brownout_pending = False  # SIM_DXLn_BROWNOUT was set: reboot at the bus's next step
        self._sync()
        params.observe(self._param_changed)
        self._param_changed("", 0)

    def _param_changed(self, name: str, value: float) -> None:
        self._params_seq += 1
        dxl_id = self.id
        p = self.params
        self.forced_hw = int(p[f"SIM_DXL{dxl_id}_HWERR"]) if dxl_id in (1, 2) else 0
        self.stall_fault = bool(p[f"SIM_DXL{dxl_id}_STALL"]) if dxl_id in (1, 2) else False
        self.overload_limit_s = p["SIM_DXL_OVERLOAD_S"]
        if dxl_id in (1, 2) and name == f"SIM_DXL{dxl_id}_BROWNOUT" and value:
            self.brownout_pending = True  # a one-shot: the parameter reads 0 again
            p.set(name, 0)

    def _sync(self) -> None:
        """Re-read the settings the loops use from the control table (after any change to it)."""
        t = self.table
        self.dxl_id = t.get("ID")
        self.mode = t.get("OPERATING_MODE")
        self.torque_on = t.get("TORQUE_ENABLE") == 1
        self.velocity_limit = t.get("VELOCITY_LIMIT")
        self.pwm_limit = t.get("PWM_LIMIT")
        self.profile_velocity = t.get("PROFILE_VELOCITY")
        self.profile_acceleration = t.get("PROFILE_ACCELERATION")
        self.homing_offset = t.get("HOMING_OFFSET")
        self.shutdown_mask = t.get("SHUTDOWN")
        self.temperature_limit = t.get("TEMPERATURE_LIMIT")
        self.min_voltage_dv = t.get("MIN_VOLTAGE_LIMIT")
        self.max_voltage_dv = t.get("MAX_VOLTAGE_LIMIT")
        self.watchdog = t.get("BUS_WATCHDOG")
        # what every request asks of a servo: read once per settings change, not per packet
        self.protocol_type = t.get("PROTOCOL_TYPE")
        self.baud_index = t.get("BAUD_RATE")
        self.status_return_level = t.get("STATUS_RETURN_LEVEL")
        self.return_delay_time = t.get("RETURN_DELAY_TIME")
        self.moving_threshold = t.get("MOVING_THRESHOLD")
        drive_mode = t.get("DRIVE_MODE")
        self.sign = -1 if drive_mode & DRIVE_REVERSE else 1  # registers in the reversed direction
        self.time_based = bool(drive_mode & DRIVE_TIME_BASED)
        self._version = t.version
        self._sync_goals()

    def _sync_goals(self) -> None:
        t = self.table
        self.goal_pwm = t.get("GOAL_PWM")
        self.goal_velocity = t.get("GOAL_VELOCITY")
        self.goal_position = t.get("GOAL_POSITION")
        self._goal_version = t.goal_version
        if self.time_based and self.mode in (MODE_POSITION, MODE_EXTENDED_POSITION):
            self._time_based_profile()

    def _time_based_profile(self) -> None:
        """Drive Mode bit 2: Profile Velocity is the move's whole time and Profile Acceleration its acceleration
        time (ms, at most half the move); the loops run the trapezoid that takes that time, as the velocity-
        based profile that covers this move's distance (e-Manual, Drive Mode / Profile Velocity)."""
        t_ms, ta_ms = float(self.table.get("PROFILE_VELOCITY")), float(self.table.get("PROFILE_ACCELERATION"))
        if t_ms <= 0:
            self.profile_velocity = self.profile_acceleration = 0.0
            return
        ta_ms = min(ta_ms, t_ms / 2)
        distance = abs(self.goal_position - self.present_position())  # pulses
        v_pulse_per_ms = distance / (t_ms - ta_ms) if t_ms > ta_ms else 0.0
        rpm = v_pulse_per_ms * 1000.0 * 60.0 / PULSES_PER_REV
        self.profile_velocity = max(rpm / 0.229, 1e-3)  # Profile Velocity LSB (0 would mean no profile)
        if ta_ms > 0:
            rev_per_min2 = v_pulse_per_ms / ta_ms * 1e6 * 3600.0 / PULSES_PER_REV
            self.profile_acceleration = max(rev_per_min2 / 214.577, 1e-3)
        else:
            self.profile_acceleration = 0.0

    def synced(self) -> None:
        t = self.table
        if self._version != t.version:
            self._sync()
        elif self._goal_version != t.goal_version:
            self._sync_goals()

    pos_rad = slot("shaft", xc430.SH_POS, "output shaft angle, multi-turn (rad)")
    vel_radps = slot("shaft", xc430.SH_VEL, "output shaft speed (rad/s)")
    torque_nm = slot("shaft", xc430.SH_TORQUE, "output torque, as the servo estimates it (N m)")
    duty = slot("shaft", xc430.SH_DUTY, "PWM duty of the last loop step (-1..1)")
    hw_latched = slot("heat", H_LATCHED, "hardware errors latched until a reboot", int)
    temperature_c = slot("heat", H_TEMPERATURE_C, "winding temperature (deg C)")
    overload_s = slot("heat", H_OVERLOAD_S, "how long the output has been at 90 % of stall torque or more")

    # -- identity and state ------------------------------------------------------------------------
    @property
    def id(self) -> int:
        self.synced()
        return self.dxl_id

    @property
    def hw_error(self) -> int:
        """Hardware Error Status: latched errors, forced ones, and input voltage outside the limits (live)."""
        self.synced()
        return self._hw_error_at(self.battery.voltage_v)

    def _hw_error_at(self, voltage_v: float) -> int:
        voltage = voltage_v * 10
        live = 0 if self.min_voltage_dv <= voltage <= self.max_voltage_dv else HW_INPUT_VOLTAGE
        return self.hw_latched | self.forced_hw | live

    @property
    def shutdown(self) -> bool:
        return bool(self.hw_error & self.shutdown_mask)

    def online(self, now: float) -> bool:
        return now >= self.offline_until

    def raw_pulses(self) -> float:
        return self.pos_rad / RAD_PER_PULSE

    def present_position(self) -> int:
        """Present Position: the shaft's pulses in the register's direction (Drive Mode bit 0 reverses it)."""
        self.synced()
        return self._position_of(self.pos_rad)

    def present_velocity(self) -> int:
        self.synced()
        return self._velocity_of(self.vel_radps)

    def _position_of(self, pos_rad: float) -> int:
        return int(round(self.sign * (pos_rad / RAD_PER_PULSE))) - self.base_pulses + self.homing_offset

    def _velocity_of(self, vel_radps: float) -> int:
        return int(round(self.sign * vel_radps / RADPS_PER_VEL_LSB))

    # -- control table side effects ----------------------------------------------------------------
    def _on_write(self, item: dict[str, Any], old: int, new: int) -> None:
        name = item["name"]
        if name.endswith("_GAIN"):
            attr = {"VELOCITY_I_GAIN": "velocity_i", "VELOCITY_P_GAIN": "velocity_p", "POSITION_D_GAIN": "position_d",
                    "POSITION_I_GAIN": "position_i", "POSITION_P_GAIN": "position_p",
                    "FEEDFORWARD_1ST_GAIN": "feedforward_1st", "FEEDFORWARD_2ND_GAIN": "feedforward_2nd"}[name]
            setattr(self.gains, attr, new)
        elif name == "OPERATING_MODE" and old != new:
            self.table.set("PROFILE_VELOCITY", 0)
            self.table.set("PROFILE_ACCELERATION", 0)
            self.table.set("GOAL_PWM", self.table.get("PWM_LIMIT"))
            if new == MODE_POSITION:
                self._rebase()
        elif name == "TORQUE_ENABLE" and new == 1 and old == 0:
            if self.mode in (MODE_POSITION, MODE_EXTENDED_POSITION):
                self.table.set("GOAL_POSITION", self.present_position())
            self.loops.reset(self._goal_pulses_of(self.present_position()), self.sign * self.present_velocity())
        elif name == "BUS_WATCHDOG" and new == 0:
            self.table.watchdog_tripped = False

    def _rebase(self) -> None:
        """Present Position back within one turn (entering position mode, CLEAR)."""
        self.synced()
        raw = int(round(self.sign * self.raw_pulses())) + self.homing_offset
        self.base_pulses = (raw // PULSES_PER_REV) * PULSES_PER_REV

    def _goal_pulses_of(self, register_position: int) -> float:
        """A register position as the shaft's raw pulse count (the loops' unit)."""
        return self.sign * (register_position + self.base_pulses - self.homing_offset)

    def write(self, address: int, data: bytes) -> int:
        """A protocol write: the table's rules, plus torque-on refused after a shutdown."""
        torque_item = ct.BY_NAME["TORQUE_ENABLE"]["address"]
        if address <= torque_item < address + len(data) and data[torque_item - address] == 1 and self.shutdown:
            return ct.RESULT_FAIL
        self.synced()
        return self.table.write(address, data, self.torque_on, self.mode)

    def refresh(self, now: float, address: int = 0, length: int = ct.TABLE_SIZE) -> None:
        """Bring the read-only items a read of [address, address + length) covers up to date (all by default):
        the cyclic sync read covers only load, velocity and position. Runs before every read (the master's
        cyclic read, twice a control cycle for the two servos): the shaft's and the heat's values are taken
        from their arrays once each, not through a property apiece (the same arithmetic as those properties)."""
        end = address + length
        for lo, hi in _INDIRECT_DATA:
            if lo < end and address < hi:
                address, end = 0, ct.TABLE_SIZE  # indirect data can stand for any item
                break
        t = self.table
        self.synced()
        sign = self.sign
        motion = address < _MOTION_END and _MOTION_ADDRESS < end
        status = address < _STATUS_END and _STATUS_ADDRESS < end
        shaft = self.shaft.tolist()
        if motion or status:  # one position and one velocity for both runs (present_position/velocity)
            position = self._position_of(shaft[xc430.SH_POS])
            velocity = self._velocity_of(shaft[xc430.SH_VEL])
        if motion:
            load = sign * shaft[xc430.SH_TORQUE] / STALL_TORQUE_NM_12V * 1000
            _MOTION.store(t, (round(sign * shaft[xc430.SH_DUTY] * 885),  # PRESENT_PWM
                              max(-1000, min(1000, round(load))),  # PRESENT_LOAD
                              velocity, position))
        if status:
            in_position = self.mode in (MODE_POSITION, MODE_EXTENDED_POSITION) and \
                abs(self.goal_position - position) <= 20
            moving_status = int(in_position) | (int(self.loops.profile_active) << 1)
            profile = 0
            if self.profile_velocity or self.profile_acceleration:
                profile = 3 if self.profile_velocity and self.profile_acceleration else 1
            _STATUS.store(t, (int((now - self.boot_s) * 1000) % 32768,  # REALTIME_TICK
                              int(abs(velocity) > self.moving_threshold),  # MOVING
                              moving_status | (profile << 4)))  # MOVING_STATUS
        slow = address < _SLOW_END and _SLOW_ADDRESS < end
        state = address < _STATE_END and _STATE_ADDRESS < end
        if slow or state:
            voltage_v = self.battery.voltage_v
        if slow:
            loops = self.loops
            traj = loops.traj_pos_pulse
            _SLOW.store(t, (round(sign * loops.traj_vel_lsb),  # VELOCITY_TRAJECTORY
                            round(sign * traj - self.base_pulses + self.homing_offset) if traj is not None else 0,
                            round(voltage_v * 10),  # PRESENT_INPUT_VOLTAGE
                            round(self.temperature_c),  # PRESENT_TEMPERATURE
                            int(self.backup is not None)))  # BACKUP_READY
        if state:
            _STATE.store(t, (int(self.registered is not None), self._hw_error_at(voltage_v)))

    # -- life cycle ---------------------------------------------------------------------------------
    def reboot(self, now: float, eeprom_reset: str | None = None) -> None:
        """Go silent for SIM_DXL_REBOOT_MS, then come back with RAM defaults (and EEPROM too on a factory reset)."""
        if eeprom_reset == "all":
            self.table.reset(eeprom=True)
        elif eeprom_reset == "keep_id":
            self.table.reset(eeprom=True, keep=("ID",))
        elif eeprom_reset == "keep_id_baud":
            self.table.reset(eeprom=True, keep=("ID", "BAUD_RATE"))
        elif eeprom_reset == "restore" and self.backup is not None:
            self.table.mem[:64] = self.backup
        self.table.reset(eeprom=False)
        self.gains = LoopGains()
        self.hw_latched = 0
        self.overload_s = 0.0
        self.registered = None
        self._rebase()
        self.offline_until = now + self.params["SIM_DXL_REBOOT_MS"] / 1000.0
        self.boot_s = self.offline_until

    # -- physics ---------------------------------------------------------------------------------------
    def _loop_goal(self) -> float:
        """The loops' goal in register units: Goal PWM, Goal Velocity (within its limit) or Goal Position
        as a raw pulse count."""
        mode = self.mode
        if mode == MODE_PWM:
            return float(self.sign * self.goal_pwm)
        if mode == MODE_VELOCITY:
            return float(self.sign * max(-self.velocity_limit, min(self.velocity_limit, self.goal_velocity)))
        return float(self._goal_pulses_of(self.goal_position))

    def loop_inputs(self, out: np.ndarray | None = None) -> None:
        """Fill out[xc430.P_*] (its own `inputs` by default) with what the compiled steps need to run this servo
        for a while (its settings stay as they are until the next instruction)."""
        out = self.inputs if out is None else out
        self.synced()
        key = (id(out), self._version, self._goal_version, self._params_seq, self.base_pulses)
        if key != self._inputs_key:  # settings, goals, faults or the turn count changed: fill it all
            self._inputs_key = key
            g = self.gains
            out[:] = (float(self.torque_on), self.mode, self._loop_goal(), self.profile_velocity,
                      self.profile_acceleration, self.pwm_limit, g.velocity_p, g.velocity_i, g.position_p,
                      g.position_i, g.position_d, g.feedforward_1st, float(self.stall_fault), self.forced_hw,
                      self.temperature_limit, self.overload_limit_s, self.watchdog, self.last_comm_s,
                      self.shutdown_mask, self.min_voltage_dv, self.max_voltage_dv)
        else:  # only the time of the last instruction moves with every packet
            out[xc430.P_LAST_COMM_S] = self.last_comm_s

    def protect(self, now: float) -> None:
        """Bus watchdog and the Shutdown mask: what a hardware error or silence does to the control table."""
        if 0 < self.watchdog <= 127 and self.torque_on and now - self.last_comm_s > self.watchdog * 0.020:
            self.table.watchdog_tripped = True
            self.table.set("BUS_WATCHDOG", -1 & 0xFF)
            self.table.set("GOAL_VELOCITY", 0)
            self.table.set("GOAL_PWM", 0)
            if self.mode in (MODE_POSITION, MODE_EXTENDED_POSITION):
                self.table.set("GOAL_POSITION", self.present_position())
        if self.torque_on and self.shutdown:
            self.table.set("TORQUE_ENABLE", 0)


class ServoBus:
    """Any number of emulated servos on one bus. Thread-compatible, not thread-safe: one owner calls it."""

    def __init__(self, ids: Iterable[int] = (1, 2), params: SimParams | None = None, battery: Battery | None = None,
                 loads: dict[int, InertiaLoad] | None = None, clock_start: float = 0.0):
        self.params = params or SimParams()
        self.battery = battery or Battery(self.params)
        ids = list(ids)
        k = len(ids)
        # every servo's state as one row of these (xc430.bus_advance steps them all at once)
        self._arrays = (np.zeros((k, xc430.SERVO_INPUT_SIZE)), np.zeros((k, xc430.LOOP_STATE_SIZE)),
                        np.zeros((k, HEAT_STATE_SIZE)), np.zeros((k, xc430.SHAFT_STATE_SIZE)),
                        np.zeros((k, xc430.LOAD_SIZE)))
        self.servos: list[EmulatedServo] = []
        for i, dxl_id in enumerate(ids):
            rows = tuple(a[i] for a in self._arrays)
            servo = EmulatedServo(dxl_id, self.params, self.battery, (loads or {}).get(dxl_id), rows)
            servo.boot_s = clock_start
            servo.bus_arrays, servo.bus_index = self._arrays, i  # the plant steps the same rows
            self.servos.append(servo)
        self.decoder = dxl.stream_decoder()
        self.decoder.on_bad_crc = self._bad_crc
        self._rx_time = clock_start
        self.replies = ReplyQueue()
        self._bus_free_at = clock_start
        self.sim_time = clock_start
        self.rng = random.Random(int(self.params["SIM_DXL_SEED"]))
        self._param_values = self.params.values  # read a few times a reply
        self.counters = {"packets": 0, "replies": 0, "dropped": 0, "corrupted": 0, "crc_errors": 0}
        self.physics: Physics | None = None  # the plant, when it drives the shafts
        # the bit rate the client's port is set to (a pty reports it; None: unknown, every servo hears it). A
        # servo at another rate sees framing garbage: it never answers.
        self.baud_of_client: Callable[[], int | None] | None = None
        self._client_baud: int | None = None  # baud_of_client() as read at the latest input
        self._p1 = bytearray()  # bytes held by the Protocol 1.0 scanner (servos with Protocol Type 1)

    def warm_up(self) -> None:
        """Load (or compile, the first time on a machine) the compiled steps now, not at the first request: a
        client waiting for its first status would time out meanwhile."""
        copies = [a.copy() for a in self._arrays]
        xc430.bus_advance(0, LOOP_DT_S, 0.0, *copies, self.battery.state.copy(), self.battery.settings)

    def servo(self, dxl_id: int) -> EmulatedServo | None:
        for servo in self.servos:
            servo.synced()  # (the `id` property, without its call)
            if servo.dxl_id == dxl_id:
                return servo
        return None

    # -- time ------------------------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        """Move the physics on to `now` in loop periods (1 ms)."""
        for servo in self.servos:
            if servo.brownout_pending:  # power lost for a moment: the servo reboots with RAM defaults
                servo.brownout_pending = False
                servo.reboot(now)
        if self.physics is not None:  # the plant: servos, swimmer and battery in one run of steps
            t, n = self.sim_time, 0
            while t + LOOP_DT_S <= now + 1e-12:
                t += LOOP_DT_S
                n += 1
            if n:
                self.sim_time = self.physics.advance(n, LOOP_DT_S, self.sim_time)
            return
        t, n = self.sim_time, 0
        while t + LOOP_DT_S <= now + 1e-12:
            t += LOOP_DT_S
            n += 1
        inputs, loops, heat, shafts, loads = self._arrays
        battery = self.battery
        while n > 0:  # the servos on their own loads, compiled; stops where one must act on its control table
            for servo in self.servos:
                servo.loop_inputs()
            done, event = xc430.bus_advance(n, LOOP_DT_S, self.sim_time, inputs, loops, heat, shafts, loads,
                                            battery.state, battery.settings)
            for _ in range(done):
                self.sim_time += LOOP_DT_S
            n -= done
            for i, servo in enumerate(self.servos):
                if event & (1 << i):
                    servo.protect(self.sim_time)

    def next_due(self) -> float | None:
        return self.replies.next_due()

    def poll(self, now: float) -> bytes:
        """Every reply due by `now`, in order."""
        return self.replies.pop_due(now)

    # -- input -------------------------------------------------------------------------------------------
    def _hears(self, servo: EmulatedServo, now: float, protocol: int = 2) -> bool:
        """The servo is up, on the client's bit rate, and speaks this protocol (its Protocol Type)."""
        servo.synced()
        if now < servo.offline_until or servo.protocol_type != protocol:  # (servo.online(now), without its call)
            return False
        baud = self._client_baud
        return baud is None or BAUD_RATES[servo.baud_index] == baud

    def _read_client_baud(self) -> None:
        """The client's bit rate, read once per input (a termios call), not once per servo and packet."""
        self._client_baud = self.baud_of_client() if self.baud_of_client is not None else None

    def feed(self, data: bytes, now: float) -> None:
        self._rx_time = now
        self._read_client_baud()
        for packet in self.decoder.feed(data):
            self.counters["packets"] += 1
            self._handle(packet, now)
        protocol1 = False
        for servo in self.servos:
            servo.synced()
            protocol1 = protocol1 or servo.protocol_type == 1
        if protocol1:
            self._feed_protocol1(data, now)
        else:
            self._p1.clear()

    # -- Protocol 1.0 (Protocol Type 1): ping, read, write, as a client at that protocol uses them ------------
    def _feed_protocol1(self, data: bytes, now: float) -> None:
        """FF FF ID LEN INST PARAMS CHECKSUM, checksum = ~(ID + LEN + INST + PARAMS) & 0xFF."""
        buf = self._p1
        buf += data
        while True:
            start = buf.find(b"\xff\xff")
            if start < 0:
                del buf[:-1]
                return
            del buf[:start]
            if len(buf) >= 3 and buf[2] == 0xFD:  # a Protocol 2.0 header: not ours
                del buf[:2]
                continue
            if len(buf) < 4:
                return
            length = buf[3]
            if length < 2 or buf[2] == 0xFF:
                del buf[:1]
                continue
            if len(buf) < 4 + length:
                if len(buf) > 260:
                    del buf[:2]
                    continue
                return
            frame = bytes(buf[: 4 + length])
            del buf[: 4 + length]
            if (~sum(frame[2:-1])) & 0xFF != frame[-1]:
                continue
            self._handle_protocol1(frame[2], frame[4], frame[5:-1], now)

    def _handle_protocol1(self, dxl_id: int, inst: int, params: bytes, now: float) -> None:
        """PING (1), READ (2), WRITE (3); broadcast (0xFE) is never answered in Protocol 1.0."""
        broadcast = dxl_id == 0xFE
        for servo in [s for s in self.servos if self._hears(s, now, 1) and (broadcast or s.id == dxl_id)]:
            servo.last_comm_s = now
            level = 2 if inst == 0x01 else servo.table.get("STATUS_RETURN_LEVEL")
            if inst == 0x01:
                error, data, needed = 0, b"", 0
            elif inst == 0x02 and len(params) == 2:  # READ: one-byte address, length
                servo.refresh(now, params[0], params[1])
                error, data = servo.table.read(params[0], params[1])
                error, data, needed = _P1_ERRORS.get(error, 0), (data if not error else b""), 1
            elif inst == 0x03 and len(params) >= 2:  # WRITE: one-byte address, data
                error, data, needed = _P1_ERRORS.get(servo.write(params[0], params[1:]), 0), b"", 2
            else:
                error, data, needed = _P1_INSTRUCTION, b"", 2
            if not broadcast and level >= needed:
                self._schedule1(servo, error, data, now)

    def _schedule1(self, servo: EmulatedServo, error: int, data: bytes, now: float) -> None:
        body = bytes([servo.id, len(data) + 2, error | _p1_hw_bits(servo.hw_error)]) + data
        packet = b"\xff\xff" + body + bytes([(~sum(body)) & 0xFF])
        t = max(now, self._bus_free_at) + self._param_values["SIM_DXL_DELAY_MS"] / 1000.0
        t += self._wire_s(len(packet), servo) + servo.return_delay_time * 2e-6
        self._push(t, packet)
        self._bus_free_at = t

    def line_idle(self, now: float) -> None:
        """Called when no byte has come for longer than the 1.5 ms inter-byte timeout: drop a partial packet."""
        self._read_client_baud()
        for packet in self.decoder.flush():
            self._handle(packet, now)

    def _bad_crc(self, frame: bytes) -> None:
        self.counters["crc_errors"] += 1
        servo = self.servo(frame[4])
        if servo is not None and self._hears(servo, self._rx_time) and servo.table.get("STATUS_RETURN_LEVEL") == 2:
            self._schedule([(servo, ct.CRC_ERROR, b"")], self._rx_time)

    # -- replies -------------------------------------------------------------------------------------------
    def _wire_s(self, nbytes: int, servo: EmulatedServo) -> float:
        servo.synced()  # (a write this packet made may have changed its rate or Return Delay Time)
        if not self._param_values["SIM_DXL_WIRE_TIME"]:
            return 0.0
        return nbytes * 10.0 / BAUD_RATES[servo.baud_index]

    def _push(self, due: float, packet: bytes) -> None:
        if self.rng.random() < self._param_values["SIM_DXL_DROP"]:
            self.counters["dropped"] += 1
            return
        if self.rng.random() < self._param_values["SIM_DXL_CORRUPT"]:
            self.counters["corrupted"] += 1
            damaged = bytearray(packet)
            damaged[self.rng.randrange(4, len(damaged))] ^= 1 << self.rng.randrange(8)
            packet = bytes(damaged)
        self.counters["replies"] += 1
        self.replies.push(due, packet)

    def _status(self, servo: EmulatedServo, error: int, data: bytes) -> bytes:
        if servo.hw_error:  # (the property synced the servo: its dxl_id is current)
            error |= dxl.ALERT_BIT
        return dxl.encode_status(servo.dxl_id, error, data)

    def _schedule(self, replies: list[tuple[EmulatedServo, int, bytes]], now: float) -> None:
        """One status per servo, one after another on the half-duplex line, each after its Return Delay Time."""
        t = max(now, self._bus_free_at) + self._param_values["SIM_DXL_DELAY_MS"] / 1000.0
        for servo, error, data in replies:
            packet = self._status(servo, error, data)
            t += self._wire_s(len(packet), servo) + servo.return_delay_time * 2e-6
            self._push(t, packet)
        self._bus_free_at = t

    def _schedule_fast(self, blocks: list[tuple[EmulatedServo, int, bytes]], now: float) -> None:
        first = blocks[0][0]
        packet = dxl.encode_fast_status([(e | (dxl.ALERT_BIT if s.hw_error else 0), s.id, d) for s, e, d in blocks])
        t = max(now, self._bus_free_at) + self._param_values["SIM_DXL_DELAY_MS"] / 1000.0
        t += self._wire_s(len(packet), first) + first.return_delay_time * 2e-6
        self._push(t, packet)
        self._bus_free_at = t

    # -- instructions ------------------------------------------------------------------------------------------
    def _handle(self, p: dxl.Packet, now: float) -> None:
        if p.is_status:
            return  # another device's status on a shared line
        inst = p.instruction
        # (_hears synced the servo first: its dxl_id is current, no `id` property call)
        targets = [s for s in self.servos if self._hears(s, now) and (p.id == dxl.BROADCAST_ID or s.dxl_id == p.id)]
        for servo in targets:
            servo.last_comm_s = now
            servo.srl_at_rx = servo.status_return_level  # a write to it answers at the old level
        if p.id != dxl.BROADCAST_ID and not targets:
            return
        handler = _HANDLERS.get(inst)
        if handler is None:
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(targets[0], 2, ct.INSTRUCTION_ERROR, b"", now)
            return
        handler(self, p, targets, now)

    def _reply_if(self, servo: EmulatedServo, needed_level: int, error: int, data: bytes, now: float) -> None:
        """Reply to a unicast instruction if the Status Return Level allows (ping: always)."""
        if servo.srl_at_rx >= needed_level:
            self._schedule([(servo, error, data)], now)

    def _ping(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        replies = []
        for servo in sorted(targets, key=lambda s: s.id):
            replies.append((servo, 0, servo.table.mem[0:2] + servo.table.mem[6:7]))
        if replies:
            self._schedule(replies, now)

    def _read(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        if p.id == dxl.BROADCAST_ID:
            return
        if len(p.params) != 4:
            self._reply_if(targets[0], 1, ct.INSTRUCTION_ERROR, b"", now)
            return
        address, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:], "little")
        targets[0].refresh(now, address, length)
        error, data = targets[0].table.read(address, length)
        self._reply_if(targets[0], 1, error, data, now)

    def _write(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        if len(p.params) < 3:
            for servo in targets if p.id != dxl.BROADCAST_ID else []:
                self._reply_if(servo, 2, ct.INSTRUCTION_ERROR, b"", now)
            return
        address = int.from_bytes(p.params[:2], "little")
        data = p.params[2:]
        for servo in targets:
            if p.instruction == INST["REG_WRITE"]:
                error = _precheck_write(servo, address, data)
                if not error:
                    servo.registered = (address, data)
            else:
                error = servo.write(address, data)
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(servo, 2, error, b"", now)

    def _action(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        for servo in targets:
            if servo.registered is None:
                error = ct.INSTRUCTION_ERROR
            else:
                address, data = servo.registered
                servo.registered = None
                error = servo.write(address, data)
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(servo, 2, error, b"", now)

    def _reboot(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        for servo in targets:
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(servo, 2, 0, b"", now)
            servo.reboot(now + 0.0005)

    def _factory_reset(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        option = p.params[0] if len(p.params) == 1 else -1
        kinds = {0xFF: "all", 0x01: "keep_id", 0x02: "keep_id_baud"}
        if option not in kinds or (p.id == dxl.BROADCAST_ID and option == 0xFF):
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(targets[0], 2, ct.DATA_RANGE_ERROR if option != -1 else ct.INSTRUCTION_ERROR, b"", now)
            return
        for servo in targets:
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(servo, 2, 0, b"", now)
            servo.reboot(now + 0.0005, kinds[option])

    def _clear(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        ok = p.params == b"\x01" + CLEAR_KEY
        for servo in targets:
            if not ok:
                error = ct.INSTRUCTION_ERROR
            elif abs(servo.present_velocity()) > servo.table.get("MOVING_THRESHOLD"):
                error = ct.RESULT_FAIL
            else:
                servo._rebase()
                error = 0
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(servo, 2, error, b"", now)

    def _backup(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        option = p.params[0] if len(p.params) == 5 and p.params[1:] == BACKUP_KEY else -1
        for servo in targets:
            if option not in (1, 2):
                error = ct.INSTRUCTION_ERROR
            elif servo.torque_on:
                error = ct.RESULT_FAIL
            else:
                error = 0
            if p.id != dxl.BROADCAST_ID:
                self._reply_if(servo, 2, error, b"", now)
            if not error and option == 1:
                servo.backup = servo.table.eeprom_bytes()
            elif not error and option == 2:
                servo.reboot(now + 0.0005, "restore")

    def _sync_read(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        if p.id != dxl.BROADCAST_ID or len(p.params) < 5:
            return
        address, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:4], "little")
        self._group_read([(dxl_id, address, length) for dxl_id in p.params[4:]],
                         p.instruction == INST["FAST_SYNC_READ"], now)

    def _bulk_read(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        if p.id != dxl.BROADCAST_ID or len(p.params) % 5 or not p.params:
            return
        requests = [(p.params[k], int.from_bytes(p.params[k + 1 : k + 3], "little"),
                     int.from_bytes(p.params[k + 3 : k + 5], "little")) for k in range(0, len(p.params), 5)]
        self._group_read(requests, p.instruction == INST["FAST_BULK_READ"], now)

    def _group_read(self, requests: list[tuple[int, int, int]], fast: bool, now: float) -> None:
        """(Fast) sync/bulk read: one status per listed servo in order, or one combined reply (which breaks
        where a listed servo does not answer)."""
        replies = []
        for dxl_id, address, length in requests:
            servo = self.servo(dxl_id)
            if servo is None or not self._hears(servo, now) or servo.status_return_level < 1:
                if fast:
                    return
                continue
            servo.refresh(now, address, length)
            error, data = servo.table.read(address, length)
            replies.append((servo, error, data if not error else bytes(length)))
        if not replies:
            return
        if fast:
            self._schedule_fast(replies, now)
        else:
            self._schedule([(s, e, d if not e else b"") for s, e, d in replies], now)

    def _sync_write(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        if p.id != dxl.BROADCAST_ID or len(p.params) < 4:
            return
        address, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:4], "little")
        body = p.params[4:]
        if length == 0 or len(body) % (length + 1):
            return
        for k in range(0, len(body), length + 1):
            servo = self.servo(body[k])
            if servo is not None and self._hears(servo, now):
                servo.write(address, body[k + 1 : k + 1 + length])

    def _bulk_write(self, p: dxl.Packet, targets: list[EmulatedServo], now: float) -> None:
        if p.id != dxl.BROADCAST_ID:
            return
        k = 0
        body = p.params
        while k + 5 <= len(body):
            dxl_id = body[k]
            address = int.from_bytes(body[k + 1 : k + 3], "little")
            length = int.from_bytes(body[k + 3 : k + 5], "little")
            data = body[k + 5 : k + 5 + length]
            k += 5 + length
            servo = self.servo(dxl_id)
            if servo is not None and self._hears(servo, now) and len(data) == length:
                servo.write(address, data)


# Protocol 1.0's status error bits (a bit set, not a number): 2.0 error numbers mapped to the closest bit
_P1_RANGE, _P1_CHECKSUM, _P1_INSTRUCTION = 0x08, 0x10, 0x40
_P1_ERRORS = {ct.DATA_RANGE_ERROR: _P1_RANGE, ct.DATA_LIMIT_ERROR: _P1_RANGE, ct.DATA_LENGTH_ERROR: _P1_RANGE,
              ct.ACCESS_ERROR: _P1_INSTRUCTION, ct.INSTRUCTION_ERROR: _P1_INSTRUCTION, ct.CRC_ERROR: _P1_CHECKSUM}


def _p1_hw_bits(hw_error: int) -> int:
    """Hardware Error Status in Protocol 1.0's error byte: input voltage bit 0, overheating bit 2, overload bit 5."""
    return (hw_error & 0x01) | (hw_error & 0x04) | (hw_error & 0x20)


def _precheck_write(servo: EmulatedServo, address: int, data: bytes) -> int:
    """REG_WRITE is checked when it is registered: write into a copy of the table."""
    probe = ct.ControlTable()
    probe.mem[:] = servo.table.mem
    return probe.write(address, data, servo.torque_on, servo.mode)


_HANDLERS: dict[int, Callable[[ServoBus, dxl.Packet, list[EmulatedServo], float], None]] = {
    INST["PING"]: ServoBus._ping,
    INST["READ"]: ServoBus._read,
    INST["WRITE"]: ServoBus._write,
    INST["REG_WRITE"]: ServoBus._write,
    INST["ACTION"]: ServoBus._action,
    INST["REBOOT"]: ServoBus._reboot,
    INST["FACTORY_RESET"]: ServoBus._factory_reset,
    INST["CLEAR"]: ServoBus._clear,
    INST["CONTROL_TABLE_BACKUP"]: ServoBus._backup,
    INST["SYNC_READ"]: ServoBus._sync_read,
    INST["FAST_SYNC_READ"]: ServoBus._sync_read,
    INST["BULK_READ"]: ServoBus._bulk_read,
    INST["FAST_BULK_READ"]: ServoBus._bulk_read,
    INST["SYNC_WRITE"]: ServoBus._sync_write,
    INST["BULK_WRITE"]: ServoBus._bulk_write,
}
