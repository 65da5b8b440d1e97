"""The servo-bus emulator against the real peer (DynamixelSDK over a pty) and, where timing must be exact,
driven directly on a simulated clock."""

from __future__ import annotations

import math
import random
import struct
import time

import numpy as np
import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
)

from hil_sim.params import SimParams
from hil_sim.servo_bus import ServoBus
from hil_sim.xc430 import NO_LOAD_SPEED_RADPS_12V, RADPS_PER_VEL_LSB, STALL_TORQUE_NM_12V
from protocol import dxl

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)

ALERT = 0x80
TORQUE, MODE, GOAL_VEL, GOAL_POS, GOAL_PWM = 64, 11, 104, 116, 100


def s32(value: int) -> int:
    return struct.unpack("<i", struct.pack("<I", value))[0]


def s16(value: int) -> int:
    return struct.unpack("<h", struct.pack("<H", value))[0]


def set_mode(ph, port, dxl_id, mode, torque=True):
    assert ph.write1ByteTxRx(port, dxl_id, TORQUE, 0) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, dxl_id, MODE, mode) == (COMM_SUCCESS, 0)
    if torque:
        assert ph.write1ByteTxRx(port, dxl_id, TORQUE, 1) == (COMM_SUCCESS, 0)


def wait_until(predicate, timeout_s=3.0, step_s=0.02):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step_s)
    return False


# -- the real peer over the pty ----------------------------------------------------------------------------
def test_ping_model_and_firmware(sdk):
    port, ph, _ = sdk
    assert ph.ping(port, 1) == (1070, COMM_SUCCESS, 0)
    assert ph.ping(port, 2) == (1070, COMM_SUCCESS, 0)
    assert ph.ping(port, 7)[1] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 1, 6) == (52, COMM_SUCCESS, 0)


def test_broadcast_ping_finds_both(sdk):
    port, ph, _ = sdk
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS and sorted(found) == [1, 2] and found[1][0] == 1070


@pytest.mark.parametrize("address,size,value", [(65, 1, 1), (84, 2, 800), (112, 4, 123456 % 32768), (9, 1, 0)])
def test_write_and_read_back_every_item_size(sdk, address, size, value):
    port, ph, _ = sdk
    write = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[size]
    read = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[size]
    assert write(port, 2, address, value) == (COMM_SUCCESS, 0)
    assert read(port, 2, address) == (value, COMM_SUCCESS, 0)


def test_sync_write_goal_velocity_and_sync_read_both(sdk):
    port, ph, _ = sdk
    for dxl_id in (1, 2):
        set_mode(ph, port, dxl_id, 1)
    sw = GroupSyncWrite(port, ph, GOAL_VEL, 4)
    sw.addParam(1, list(struct.pack("<i", 150)))
    sw.addParam(2, list(struct.pack("<i", -150)))
    assert sw.txPacket() == COMM_SUCCESS
    sr = GroupSyncRead(port, ph, 128, 8)
    sr.addParam(1)
    sr.addParam(2)

    def speeds():
        assert sr.txRxPacket() == COMM_SUCCESS
        return s32(sr.getData(1, 128, 4)), s32(sr.getData(2, 128, 4))

    assert wait_until(lambda: all(abs(abs(v) - 150) <= 4 for v in speeds()))
    v1, v2 = speeds()
    assert v1 > 0 > v2
    # fast sync read gives the same data in one reply
    assert sr.fastSyncRead() == COMM_SUCCESS
    assert abs(s32(sr.getData(1, 128, 4)) - 150) <= 4 and abs(s32(sr.getData(2, 128, 4)) + 150) <= 4


def test_bulk_write_and_bulk_read(sdk):
    port, ph, server = sdk
    bw = GroupBulkWrite(port, ph)
    bw.addParam(1, 65, 1, [1])
    bw.addParam(2, 84, 2, list(struct.pack("<H", 900)))
    assert bw.txPacket() == COMM_SUCCESS
    br = GroupBulkRead(port, ph)
    br.addParam(1, 144, 2)
    br.addParam(2, 84, 2)
    assert br.txRxPacket() == COMM_SUCCESS
    volts = round(server.get("battery.voltage_v") * 10)
    assert abs(br.getData(1, 144, 2) - volts) <= 1 and br.getData(2, 84, 2) == 900
    assert ph.read1ByteTxRx(port, 1, 65) == (1, COMM_SUCCESS, 0)
    assert br.fastBulkRead() == COMM_SUCCESS
    assert br.getData(2, 84, 2) == 900


@pytest.mark.parametrize(
    "call,expected",
    [
        (lambda ph, port: ph.write1ByteTxRx(port, 1, 11, 1), 7),  # EEPROM with torque on
        (lambda ph, port: ph.write2ByteTxRx(port, 1, 0, 1), 7),  # read-only
        (lambda ph, port: ph.write1ByteTxRx(port, 1, 15, 0), 7),  # undefined address
        (lambda ph, port: ph.readTxRx(port, 1, 700, 2)[1:], 7),  # past the table
        (lambda ph, port: ph.write2ByteTxRx(port, 1, 104, 5), 5),  # 2 bytes into a 4-byte item
        (lambda ph, port: ph.write1ByteTxRx(port, 1, 68, 3), 4),  # Status Return Level 3
        (lambda ph, port: ph.write4ByteTxRx(port, 1, 104, 1000), 6),  # over Velocity Limit 460
        (lambda ph, port: ph.write4ByteTxRx(port, 1, 116, 5000), 6),  # over Max Position Limit (mode 3)
    ],
)
def test_error_numbers(sdk, call, expected):
    port, ph, _ = sdk
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    result = call(ph, port)
    assert result[0] == COMM_SUCCESS and result[1] == expected


def test_out_of_range_eeprom_value_and_unknown_instruction(sdk):
    port, ph, _ = sdk
    assert ph.write1ByteTxRx(port, 1, MODE, 2) == (COMM_SUCCESS, 4)  # no mode 2 on the XC430
    _, result, error = ph.txRxPacket(port, [0xFF, 0xFF, 0xFD, 0x00, 1, 3, 0, 0x30, 0, 0])
    assert (result, error) == (COMM_SUCCESS, 2)


def test_reg_write_then_action_and_action_with_nothing_registered(sdk):
    port, ph, _ = sdk
    assert ph.regWriteTxRx(port, 1, 65, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, 65)[0] == 0 and ph.read1ByteTxRx(port, 1, 69)[0] == 1
    raw = dxl.build_instruction("ACTION", 1)
    port.clearPort()
    port.writePort(list(raw))
    port.setPacketTimeout(11)
    reply, result = ph.rxPacket(port, False)  # a real servo answers a unicast ACTION (the SDK does not wait)
    assert result == COMM_SUCCESS and reply[8] == 0
    assert ph.read1ByteTxRx(port, 1, 65)[0] == 1 and ph.read1ByteTxRx(port, 1, 69)[0] == 0
    port.clearPort()
    port.writePort(list(raw))
    port.setPacketTimeout(11)
    reply, result = ph.rxPacket(port, False)
    assert result == COMM_SUCCESS and reply[8] == 2


def test_bad_crc_gets_crc_error_status(sdk):
    port, ph, _ = sdk
    bad = bytearray(dxl.encode_read(1, 132, 4))
    bad[-1] ^= 0x5A
    port.clearPort()
    port.writePort(list(bad))
    port.setPacketTimeout(11)
    reply, result = ph.rxPacket(port, False)
    assert result == COMM_SUCCESS and reply[4] == 1 and reply[8] == 3


def test_status_return_levels(sdk):
    port, ph, _ = sdk
    assert ph.write1ByteTxRx(port, 1, 68, 1) == (COMM_SUCCESS, 0)  # reply to the write that sets it: old level
    assert ph.read1ByteTxRx(port, 1, 68) == (1, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 65, 1)[0] == COMM_RX_TIMEOUT  # level 1: writes get no status
    assert ph.read1ByteTxRx(port, 1, 65) == (1, COMM_SUCCESS, 0)  # ... but it was applied
    ph.write1ByteTxOnly(port, 1, 68, 0)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(port, 1, 68)[1] == COMM_RX_TIMEOUT  # level 0: not even reads
    assert ph.ping(port, 1) == (1070, COMM_SUCCESS, 0)  # ping is always answered
    ph.write1ByteTxOnly(port, 1, 68, 2)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(port, 1, 68) == (2, COMM_SUCCESS, 0)


def test_hardware_error_alert_shutdown_and_reboot(sdk):
    port, ph, server = sdk
    set_mode(ph, port, 1, 1)
    server.set_param("SIM_DXL1_HWERR", 32)  # overload
    assert wait_until(lambda: ph.read1ByteTxRx(port, 1, 64)[0] == 0)  # Shutdown: torque off
    value, result, error = ph.read1ByteTxRx(port, 1, 70)
    assert (value, result, error) == (32, COMM_SUCCESS, ALERT)
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, ALERT | 1)  # refused until reboot
    assert ph.ping(port, 2) == (1070, COMM_SUCCESS, 0)  # the other servo is fine
    server.set_param("SIM_DXL1_HWERR", 0)
    assert ph.read1ByteTxRx(port, 1, 70) == (32, COMM_SUCCESS, ALERT)  # latched
    assert ph.reboot(port, 1) == (COMM_SUCCESS, ALERT)  # answered before it reboots, error still latched
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT  # silent while it boots
    assert wait_until(lambda: ph.ping(port, 1)[1] == COMM_SUCCESS)
    assert ph.read1ByteTxRx(port, 1, 70) == (0, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)


def test_factory_reset_keeps_the_id_and_restores_eeprom(sdk):
    port, ph, _ = sdk
    assert ph.write1ByteTxRx(port, 2, 9, 0) == (COMM_SUCCESS, 0)  # Return Delay Time 0
    assert ph.factoryReset(port, 2, 0x02) == (COMM_SUCCESS, 0)
    assert wait_until(lambda: ph.ping(port, 2)[1] == COMM_SUCCESS)
    assert ph.read1ByteTxRx(port, 2, 9)[0] == 250
    assert ph.read1ByteTxRx(port, 2, 8)[0] == 3  # option 0x02 keeps the baud rate


def test_clear_multi_turn_refused_while_moving(sdk):
    port, ph, _ = sdk
    set_mode(ph, port, 1, 1)
    assert ph.write4ByteTxRx(port, 1, GOAL_VEL, 400) == (COMM_SUCCESS, 0)
    assert wait_until(lambda: s32(ph.read4ByteTxRx(port, 1, 132)[0]) > 5000)
    assert ph.clearMultiTurn(port, 1) == (COMM_SUCCESS, 1)
    assert ph.write4ByteTxRx(port, 1, GOAL_VEL, 0) == (COMM_SUCCESS, 0)
    assert wait_until(lambda: ph.read1ByteTxRx(port, 1, 122)[0] == 0)
    assert ph.clearMultiTurn(port, 1) == (COMM_SUCCESS, 0)
    assert 0 <= s32(ph.read4ByteTxRx(port, 1, 132)[0]) < 4096


def test_client_close_and_reopen_keeps_the_bus(sdk):
    port, ph, _ = sdk
    port.closePort()
    assert port.openPort() and port.setBaudRate(1_000_000)  # setBaudRate reopens the port (the bus's rate)
    assert ph.ping(port, 1) == (1070, COMM_SUCCESS, 0)


def test_reply_faults_seen_by_the_sdk(sdk):
    port, ph, server = sdk
    server.set_param("SIM_DXL_DROP", 1.0)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    server.set_param("SIM_DXL_DROP", 0.0)
    server.set_param("SIM_DXL_CORRUPT", 1.0)
    assert ph.ping(port, 1)[1] in (COMM_RX_CORRUPT, COMM_RX_TIMEOUT)
    server.set_param("SIM_DXL_CORRUPT", 0.0)
    server.set_param("SIM_DXL_DELAY_MS", 45)  # past the SDK's ~34 ms window
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    server.set_param("SIM_DXL_DELAY_MS", 0)
    time.sleep(0.06)
    port.clearPort()
    assert ph.ping(port, 1) == (1070, COMM_SUCCESS, 0)


def test_battery_sag_and_low_voltage_error(sdk):
    port, ph, server = sdk
    before = ph.read2ByteTxRx(port, 1, 144)[0]
    server.set_param("SIM_BATT_SAG_V", 3.0)
    assert wait_until(lambda: abs(ph.read2ByteTxRx(port, 1, 144)[0] - (before - 30)) <= 2)
    server.set_param("SIM_BATT_SAG_V", 7.0)  # below Min Voltage Limit 6.0 V
    value, result, error = ph.read1ByteTxRx(port, 1, 70)
    assert value & 1 and error & ALERT


# -- exact behaviour on a simulated clock ---------------------------------------------------------------------
def drive(bus: ServoBus, packet: bytes, t: float) -> float:
    bus.advance(t)
    bus.feed(packet, t)
    return bus.next_due()


def test_return_delay_time_and_wire_time():
    bus = ServoBus((1, 2))
    ping = dxl.encode_ping(1)
    due = drive(bus, ping, 1.0)
    assert due == pytest.approx(1.0 + 500e-6 + 14 * 10 / 57600)  # RDT 250 x 2 us + 14 bytes at 57600
    bus.poll(2.0)
    bus.servos[0].table.set("RETURN_DELAY_TIME", 0)
    bus.servos[0].table.set("BAUD_RATE", 3)
    due = drive(bus, ping, 3.0)
    assert due == pytest.approx(3.0 + 14 * 10 / 1e6)
    assert bus.poll(due - 1e-6) == b"" and len(bus.poll(due)) == 14
    # a sync read: two statuses, the second after the first
    bus.feed(dxl.encode_sync_read(132, 4, [1, 2]), 4.0)
    first, second = bus.replies.due_times()
    assert second - first == pytest.approx(500e-6 + 15 * 10 / 57600)


def test_velocity_mode_no_load_speed_matches_the_datasheet_line():
    bus = ServoBus((1,), SimParams({"SIM_BATT_SAG_V": 0.0}))
    servo = bus.servos[0]
    servo.table.set("OPERATING_MODE", 16)
    servo.table.set("TORQUE_ENABLE", 1)
    servo.table.set("GOAL_PWM", 885)
    bus.advance(1.0)
    voltage = bus.battery.voltage_v
    load = servo.load
    # steady state of tau_stall (V/12 - w/w_nl) = b w + c
    k = STALL_TORQUE_NM_12V / NO_LOAD_SPEED_RADPS_12V
    expected = (STALL_TORQUE_NM_12V * voltage / 12 - load.coulomb_nm) / (k + load.viscous_nms)
    assert servo.vel_radps == pytest.approx(expected, rel=0.01)
    assert abs(servo.vel_radps - NO_LOAD_SPEED_RADPS_12V * voltage / 12) / NO_LOAD_SPEED_RADPS_12V < 0.12


def test_stalled_servo_reports_stall_load_and_then_overload():
    params = SimParams({"SIM_DXL1_STALL": 1, "SIM_DXL_OVERLOAD_S": 0.5})
    bus = ServoBus((1,), params)
    servo = bus.servos[0]
    servo.table.set("OPERATING_MODE", 1)
    servo.table.set("TORQUE_ENABLE", 1)
    servo.table.set("GOAL_VELOCITY", 300)
    bus.advance(0.3)
    servo.refresh(0.3)
    assert servo.vel_radps == 0 and servo.table.get("PRESENT_LOAD") >= 900
    assert servo.hw_error == 0
    bus.advance(1.5)
    assert servo.hw_error & 0x20 and not servo.torque_on  # overload, Shutdown turned torque off


def test_position_modes_and_profiles():
    bus = ServoBus((1,))
    servo = bus.servos[0]
    t = servo.table
    t.set("OPERATING_MODE", 3)
    assert servo.write(64, b"\x01") == 0
    assert servo.write(116, (3000).to_bytes(4, "little")) == 0
    bus.advance(1.0)
    assert abs(servo.present_position() - 3000) <= 10
    # profile velocity limits the trajectory speed
    assert servo.write(112, (50).to_bytes(4, "little")) == 0  # 50 x 0.229 rpm
    assert servo.write(116, (1000).to_bytes(4, "little")) == 0
    peak = 0.0
    for k in range(1, 1500):
        bus.advance(1.0 + k * 0.001)
        peak = max(peak, abs(servo.vel_radps))
    assert peak == pytest.approx(50 * RADPS_PER_VEL_LSB, rel=0.15)
    bus.advance(6.0)
    assert abs(servo.present_position() - 1000) <= 10
    # extended position: many turns
    assert servo.write(64, b"\x00") == 0 and servo.write(11, b"\x04") == 0 and servo.write(64, b"\x01") == 0
    assert servo.write(116, (20000).to_bytes(4, "little", signed=True)) == 0
    bus.advance(15.0)
    assert abs(servo.present_position() - 20000) <= 10


def test_profile_acceleration_in_velocity_mode():
    bus = ServoBus((1,))
    servo = bus.servos[0]
    servo.table.set("OPERATING_MODE", 1)
    assert servo.write(64, b"\x01") == 0
    assert servo.write(108, (10).to_bytes(4, "little")) == 0  # 10 x 214.577 rev/min^2 = 3.75 rad/s^2
    assert servo.write(104, (300).to_bytes(4, "little")) == 0
    bus.advance(0.5)
    assert servo.vel_radps == pytest.approx(0.5 * 10 * 214.577 * 2 * math.pi / 3600, rel=0.15)


def test_bus_watchdog_stops_the_servo():
    bus = ServoBus((1,))
    servo = bus.servos[0]
    servo.table.set("OPERATING_MODE", 1)
    servo.table.set("TORQUE_ENABLE", 1)
    bus.feed(dxl.encode_write(1, 98, 5, 1), 0.0)  # 100 ms
    bus.feed(dxl.encode_write(1, 104, 200, 4), 0.01)
    bus.advance(0.05)
    assert servo.table.get("GOAL_VELOCITY") == 200
    bus.advance(0.3)
    assert servo.table.get("GOAL_VELOCITY") == 0 and servo.table.get("BUS_WATCHDOG") == 255
    assert servo.write(104, (100).to_bytes(4, "little")) == 4  # goal writes refused while tripped
    assert servo.write(98, b"\x00") == 0 and servo.write(104, (100).to_bytes(4, "little")) == 0


def test_backup_store_and_restore():
    bus = ServoBus((1,))
    servo = bus.servos[0]
    assert servo.write(9, b"\x10") == 0
    bus.feed(dxl.build_instruction("CONTROL_TABLE_BACKUP", 1, option=1, key=b"CTRL"), 0.0)
    assert servo.backup is not None
    assert servo.write(9, b"\x20") == 0
    bus.feed(dxl.build_instruction("CONTROL_TABLE_BACKUP", 1, option=2, key=b"CTRL"), 0.1)
    bus.advance(0.5)
    assert servo.table.get("RETURN_DELAY_TIME") == 0x10


def test_drop_fraction_is_about_right_and_seeded():
    def replies(seed):
        bus = ServoBus((1,), SimParams({"SIM_DXL_DROP": 0.3, "SIM_DXL_SEED": seed}))
        got = 0
        for k in range(400):
            bus.feed(dxl.encode_ping(1), k * 0.01)
            got += len(bus.poll(k * 0.01 + 0.009)) // 14
        return got

    assert 0.6 * 400 < replies(1) < 0.8 * 400
    assert replies(1) == replies(1)


def test_indirect_address_maps_present_position():
    bus = ServoBus((1,))
    servo = bus.servos[0]
    for k in range(4):
        assert servo.write(168 + 2 * k, (132 + k).to_bytes(2, "little")) == 0
    servo.pos_rad = 1.0
    servo.refresh(0.0)
    error, data = servo.table.read(224, 4)
    assert error == 0 and int.from_bytes(data, "little") == servo.present_position()


def test_garbage_never_crashes_and_the_bus_still_answers():
    bus = ServoBus((1, 2))
    rng = random.Random(5)
    t = 0.0
    for _ in range(300):
        t += 0.001
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
        if rng.random() < 0.3:
            junk += b"\xff\xff\xfd\x00" + bytes(rng.randrange(256) for _ in range(6))
        bus.feed(junk, t)
        bus.advance(t)
        bus.poll(t)
    bus.line_idle(t + 0.01)
    bus.poll(t + 1)
    bus.feed(dxl.encode_ping(2), t + 1)
    assert dxl.decode_packet(bus.poll(t + 2)).id == 2


def test_battery_model_and_motor_line():
    from hil_sim.battery import Battery, open_circuit_voltage
    from hil_sim.xc430 import motor_torque

    assert open_circuit_voltage(1.0) == pytest.approx(12.6) and open_circuit_voltage(0.0) == pytest.approx(9.81)
    battery = Battery(SimParams({"SIM_BATT_PC_W": 0.0}))  # the servos and the MCU board only
    for _ in range(600):
        battery.step(2.0 - 0.15, 0.1)  # 2 A in all for 60 s
    assert battery.soc == pytest.approx(1 - 2.0 * 60 / (1800 * 3.6), rel=1e-6)
    # 1800 mAh at ~2.2 A lasts about 50 minutes, as in the paper
    assert 1.8 / 2.16 * 60 == pytest.approx(50, abs=0.5)
    # the datasheet line: 1.6 N m / 106 rpm at 12 V; 1.48 N m / 98 rpm at 11.1 V (datasheet 1.4 / 99)
    assert motor_torque(1.0, 0.0, 12.0) == pytest.approx(1.6)
    assert motor_torque(1.0, NO_LOAD_SPEED_RADPS_12V, 12.0) == pytest.approx(0.0, abs=1e-12)
    assert motor_torque(1.0, 0.0, 11.1) == pytest.approx(1.4, rel=0.07)
    assert motor_torque(0.5, 0.0, 12.0) == pytest.approx(0.8)


def test_low_state_of_charge_reaches_the_servos():
    bus = ServoBus((1,), SimParams({"SIM_BATT_SOC": 0.05}))
    bus.advance(0.01)
    servo = bus.servos[0]
    servo.refresh(0.01)
    assert servo.table.get("PRESENT_INPUT_VOLTAGE") == round(bus.battery.voltage_v * 10)
    assert 100 <= servo.table.get("PRESENT_INPUT_VOLTAGE") <= 109  # about 10.8 V


_BUS_RUN = """
import sys
import numpy as np
from hil_sim.servo_bus import ServoBus
from hil_sim.params import SimParams
from protocol import dxl
bus = ServoBus((1, 2), SimParams())
t = 0.0
for packet in (dxl.encode_write(1, 11, 1, 1), dxl.encode_write(1, 64, 1, 1), dxl.encode_write(1, 104, 300, 4),
               dxl.encode_write(2, 64, 1, 1), dxl.encode_write(2, 116, 3000, 4)):
    bus.feed(packet, t)
    t += 0.002
    bus.advance(t)
bus.advance(1.5)
rows = [[s.pos_rad, s.vel_radps, s.torque_nm, s.duty, s.temperature_c] for s in bus.servos]
np.save(sys.argv[1], np.array(rows + [[bus.battery.voltage_v, bus.battery.soc, 0, 0, 0]]))
"""


def test_the_standalone_bus_runs_the_one_compiled_servo_model(tmp_path):
    """`crankfish sim bus` and the standalone tests run xc430.bus_advance, the servo model the SIL's plant
    runs too (loops, speed-torque line, heat, battery: one source); compiled and as plain Python (what a
    machine without numba runs) they give the same motion."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from hil_sim import xc430

    assert xc430.bus_advance is not xc430.bus_advance.py_func  # compiled here
    runs = {}
    for name, flag in (("compiled", "0"), ("plain", "1")):
        out = tmp_path / f"{name}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
        subprocess.run([sys.executable, "-c", _BUS_RUN, str(out)], env=env, check=True, timeout=100)
        runs[name] = np.load(out)
    compiled, plain = runs["compiled"], runs["plain"]
    assert abs(compiled[0][1]) > 5.0 and abs(compiled[1][0] - 3000 * 2 * np.pi / 4096) < 0.05  # it moved
    np.testing.assert_allclose(compiled, plain, rtol=0, atol=1e-9)


def test_present_value_runs_store_as_they_are_and_saturate_out_of_range_values():
    """The servo's present values go into its table as packed runs (ItemRun): values in range exactly, a value
    outside its item's range saturated as ControlTable.set saturates it, and the wrong count refused."""
    from hil_sim import control_table as ct

    run = ct.ItemRun(("PRESENT_PWM", "PRESENT_LOAD", "PRESENT_VELOCITY", "PRESENT_POSITION"))
    table = ct.ControlTable()
    version = table.version
    run.store(table, (-885, 1000, -262, 123456))
    assert [table.get(n) for n in ("PRESENT_PWM", "PRESENT_LOAD", "PRESENT_VELOCITY", "PRESENT_POSITION")] == \
        [-885, 1000, -262, 123456]
    run.store(table, (40000, -40000, 1 << 40, -(1 << 40)))  # each beyond its item's bounds
    reference = ct.ControlTable()
    for name, value in zip(("PRESENT_PWM", "PRESENT_LOAD", "PRESENT_VELOCITY", "PRESENT_POSITION"),
                           (40000, -40000, 1 << 40, -(1 << 40)), strict=True):
        reference.set(name, value)
        assert table.get(name) == reference.get(name)
    assert table.get("PRESENT_PWM") == 32767 and table.get("PRESENT_POSITION") == -(1 << 31)
    assert table.version == version  # read-only items: no settings change
    with pytest.raises(ValueError, match="3 values for 4 items"):
        run.store(table, (1, 2, 3))
