"""Emulated devices a client cannot tell from real ones: the gaps found with ROBOTIS's own example programs and
other clients, each against the e-Manual / BNO055 datasheet behaviour, and the sequences of ROBOTIS's
Protocol 2.0 examples (DynamixelSDK as the client, `crankfish sim bus` as the servos, the examples' own
addresses and values)."""

from __future__ import annotations

import math
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    DXL_HIBYTE,
    DXL_HIWORD,
    DXL_LOBYTE,
    DXL_LOWORD,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from hil_sim import bno055 as b
from hil_sim.control_table import DATA_LENGTH_ERROR, ControlTable
from hil_sim.params import SimParams
from hil_sim.servo_bus import ServoBus

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)

ROOT = Path(__file__).resolve().parent.parent
# the examples' X-series addresses and values (DynamixelSDK python/tests/protocol2_0/*.py)
ADDR_TORQUE_ENABLE, ADDR_LED_RED, ADDR_GOAL_POSITION, ADDR_MOVING, ADDR_PRESENT_POSITION = 64, 65, 116, 122, 132
ADDR_OPERATING_MODE, ADDR_BAUDRATE = 11, 8
ADDR_INDIRECTADDRESS_FOR_WRITE, ADDR_INDIRECTADDRESS_FOR_READ = 168, 178
ADDR_INDIRECTDATA_FOR_WRITE, ADDR_INDIRECTDATA_FOR_READ = 224, 229
DXL_MINIMUM_POSITION_VALUE, DXL_MAXIMUM_POSITION_VALUE = 0, 4095
DXL_MOVING_STATUS_THRESHOLD = 20
BAUDRATE = 57600


def four(value: int) -> list[int]:
    return [DXL_LOBYTE(DXL_LOWORD(value)), DXL_HIBYTE(DXL_LOWORD(value)), DXL_LOBYTE(DXL_HIWORD(value)),
            DXL_HIBYTE(DXL_HIWORD(value))]


def ok(result) -> None:
    """(comm, error) or (value, comm, error) of a DynamixelSDK call: both must say success."""
    comm, error = result[-2], result[-1]
    assert (comm, error) == (COMM_SUCCESS, 0), (comm, error)


class SimBus:
    """`crankfish sim bus` in its own process on a pty; stopped with SIGTERM (and killed if it must be)."""

    def __init__(self, link: Path, ids: str = "1,2"):
        self.link = link
        self.proc = subprocess.Popen([sys.executable, "-m", "host_sdk.cli", "sim", "bus", "--link", str(link),
                                      "--ids", ids], cwd=str(ROOT), stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while not link.exists() and time.monotonic() < deadline and self.proc.poll() is None:
            time.sleep(0.05)
        if not link.exists():
            self.close()
            pytest.fail("crankfish sim bus did not publish its link")
        time.sleep(0.2)  # its loop is running

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate(timeout=5)


@pytest.fixture
def sim_bus(tmp_path):
    bus = SimBus(tmp_path / "ttyDXL0")
    port = PortHandler(str(bus.link))
    assert port.openPort() and port.setBaudRate(BAUDRATE)
    yield port, PacketHandler(2.0)
    port.closePort()
    bus.close()


def move_until_reached(ph, port, dxl_id: int, goal: int, timeout_s: float = 10.0) -> int:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        present, comm, error = ph.read4ByteTxRx(port, dxl_id, ADDR_PRESENT_POSITION)
        if comm == COMM_SUCCESS and error == 0 and abs(goal - present) <= DXL_MOVING_STATUS_THRESHOLD:
            return present
    pytest.fail(f"ID {dxl_id} never reached {goal}")


# -- ROBOTIS's example sequences --------------------------------------------------------------------------------
def test_example_ping_and_broadcast_ping(sim_bus):
    port, ph = sim_bus
    model, comm, error = ph.ping(port, 1)
    assert (model, comm, error) == (1070, COMM_SUCCESS, 0)
    found, comm = ph.broadcastPing(port)
    assert comm == COMM_SUCCESS and sorted(found) == [1, 2] and all(v[0] == 1070 for v in found.values())


def test_example_read_write(sim_bus):
    port, ph = sim_bus
    ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE_ENABLE, 1))
    for goal in (DXL_MINIMUM_POSITION_VALUE, DXL_MAXIMUM_POSITION_VALUE, DXL_MINIMUM_POSITION_VALUE):
        ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL_POSITION, goal))
        move_until_reached(ph, port, 1, goal)
    ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE_ENABLE, 0))


def test_example_sync_read_write(sim_bus):
    port, ph = sim_bus
    write = GroupSyncWrite(port, ph, ADDR_GOAL_POSITION, 4)
    read = GroupSyncRead(port, ph, ADDR_PRESENT_POSITION, 4)
    for dxl_id in (1, 2):
        ok(ph.write1ByteTxRx(port, dxl_id, ADDR_TORQUE_ENABLE, 1))
        assert read.addParam(dxl_id)
    for goal in (DXL_MAXIMUM_POSITION_VALUE, DXL_MINIMUM_POSITION_VALUE):
        for dxl_id in (1, 2):
            assert write.addParam(dxl_id, four(goal))
        assert write.txPacket() == COMM_SUCCESS
        write.clearParam()
        end = time.monotonic() + 10
        while True:
            assert read.txRxPacket() == COMM_SUCCESS
            present = [read.getData(i, ADDR_PRESENT_POSITION, 4) for i in (1, 2)]
            if all(abs(goal - p) <= DXL_MOVING_STATUS_THRESHOLD for p in present):
                break
            assert time.monotonic() < end, present


def test_example_bulk_read_write(sim_bus):
    port, ph = sim_bus
    write, read = GroupBulkWrite(port, ph), GroupBulkRead(port, ph)
    for dxl_id in (1, 2):
        ok(ph.write1ByteTxRx(port, dxl_id, ADDR_TORQUE_ENABLE, 1))
    assert read.addParam(1, ADDR_PRESENT_POSITION, 4) and read.addParam(2, ADDR_LED_RED, 1)
    for goal, led in ((DXL_MAXIMUM_POSITION_VALUE, 1), (DXL_MINIMUM_POSITION_VALUE, 0)):
        assert write.addParam(1, ADDR_GOAL_POSITION, 4, four(goal)) and write.addParam(2, ADDR_LED_RED, 1, [led])
        assert write.txPacket() == COMM_SUCCESS
        write.clearParam()
        end = time.monotonic() + 10
        while True:
            assert read.txRxPacket() == COMM_SUCCESS
            position, led_now = read.getData(1, ADDR_PRESENT_POSITION, 4), read.getData(2, ADDR_LED_RED, 1)
            if abs(goal - position) <= DXL_MOVING_STATUS_THRESHOLD and led_now == led:
                break
            assert time.monotonic() < end, (position, led_now)


def to_one_mbps(port, ph) -> None:
    """The fast-read examples run at 1 Mbps: set both servos' Baud Rate (the status comes at the old rate),
    then the port."""
    for dxl_id in (1, 2):
        ok(ph.write1ByteTxRx(port, dxl_id, ADDR_BAUDRATE, 3))
    assert port.setBaudRate(1_000_000)


def test_example_fast_sync_read(sim_bus):
    port, ph = sim_bus
    to_one_mbps(port, ph)
    write = GroupSyncWrite(port, ph, ADDR_GOAL_POSITION, 4)
    read = GroupSyncRead(port, ph, ADDR_PRESENT_POSITION, 4)
    for dxl_id in (1, 2):
        ok(ph.write1ByteTxRx(port, dxl_id, ADDR_TORQUE_ENABLE, 1))
        assert read.addParam(dxl_id) and write.addParam(dxl_id, four(DXL_MAXIMUM_POSITION_VALUE))
    assert write.txPacket() == COMM_SUCCESS
    end = time.monotonic() + 10
    while True:
        assert read.fastSyncRead() == COMM_SUCCESS
        present = [read.getData(i, ADDR_PRESENT_POSITION, 4) for i in (1, 2)]
        if all(abs(DXL_MAXIMUM_POSITION_VALUE - p) <= DXL_MOVING_STATUS_THRESHOLD for p in present):
            break
        assert time.monotonic() < end, present


def test_example_fast_bulk_read(sim_bus):
    port, ph = sim_bus
    to_one_mbps(port, ph)
    write, read = GroupBulkWrite(port, ph), GroupBulkRead(port, ph)
    for dxl_id in (1, 2):
        ph.write1ByteTxRx(port, dxl_id, ADDR_TORQUE_ENABLE, 1)
    assert read.addParam(1, ADDR_PRESENT_POSITION, 4) and read.addParam(2, ADDR_LED_RED, 1)
    assert write.addParam(1, ADDR_GOAL_POSITION, 4, four(DXL_MAXIMUM_POSITION_VALUE))
    assert write.addParam(2, ADDR_LED_RED, 1, [1]) and write.txPacket() == COMM_SUCCESS
    end = time.monotonic() + 10
    while True:
        assert read.fastBulkRead() == COMM_SUCCESS
        assert read.isAvailable(1, ADDR_PRESENT_POSITION, 4) and read.isAvailable(2, ADDR_LED_RED, 1)
        position, led = read.getData(1, ADDR_PRESENT_POSITION, 4), read.getData(2, ADDR_LED_RED, 1)
        if abs(DXL_MAXIMUM_POSITION_VALUE - position) <= DXL_MOVING_STATUS_THRESHOLD and led == 1:
            break
        assert time.monotonic() < end, (position, led)


def test_example_indirect_address(sim_bus):
    """Indirect Data 1-5 -> Goal Position (116-119) + LED (65), written as one 5-byte sync write at 224; Indirect
    Data 6-10 -> Present Position (132-135) + Moving (122), read as one 5-byte sync read at 229."""
    port, ph = sim_bus
    ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE_ENABLE, 0))
    for k in range(4):
        ok(ph.write2ByteTxRx(port, 1, ADDR_INDIRECTADDRESS_FOR_WRITE + 2 * k, ADDR_GOAL_POSITION + k))
    ok(ph.write2ByteTxRx(port, 1, ADDR_INDIRECTADDRESS_FOR_WRITE + 8, ADDR_LED_RED))
    for k in range(4):
        ok(ph.write2ByteTxRx(port, 1, ADDR_INDIRECTADDRESS_FOR_READ + 2 * k, ADDR_PRESENT_POSITION + k))
    ok(ph.write2ByteTxRx(port, 1, ADDR_INDIRECTADDRESS_FOR_READ + 8, ADDR_MOVING))
    ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE_ENABLE, 1))
    write = GroupSyncWrite(port, ph, ADDR_INDIRECTDATA_FOR_WRITE, 5)
    read = GroupSyncRead(port, ph, ADDR_INDIRECTDATA_FOR_READ, 5)
    assert read.addParam(1)
    for goal, led in ((DXL_MAXIMUM_POSITION_VALUE, 1), (DXL_MINIMUM_POSITION_VALUE, 0)):
        assert write.addParam(1, four(goal) + [led])
        assert write.txPacket() == COMM_SUCCESS
        write.clearParam()
        assert ph.read1ByteTxRx(port, 1, ADDR_LED_RED)[0] == led  # the LED byte went to the LED
        end = time.monotonic() + 10
        while True:
            assert read.txRxPacket() == COMM_SUCCESS
            position = read.getData(1, ADDR_INDIRECTDATA_FOR_READ, 4)
            moving = read.getData(1, ADDR_INDIRECTDATA_FOR_READ + 4, 1)
            if abs(goal - position) <= DXL_MOVING_STATUS_THRESHOLD and moving == 0:
                break
            assert time.monotonic() < end, (position, moving)


def test_example_reboot_factory_reset_and_clear_multi_turn(sim_bus):
    port, ph = sim_bus
    ok(ph.write1ByteTxRx(port, 1, ADDR_LED_RED, 1))
    ok(ph.reboot(port, 1))
    time.sleep(0.3)  # silent while it boots
    assert ph.read1ByteTxRx(port, 1, ADDR_LED_RED)[0] == 0  # RAM back to its defaults
    # factory_reset.py: reset all but the ID (0x01), the baud rate falls back to 57600, then set to 1 (57600)
    ok(ph.write1ByteTxRx(port, 1, ADDR_BAUDRATE, 3))
    assert port.setBaudRate(1_000_000)
    ok(ph.factoryReset(port, 1, 0x01))
    time.sleep(0.3)
    assert port.setBaudRate(57600)
    baud, comm, error = ph.read1ByteTxRx(port, 1, ADDR_BAUDRATE)
    assert (baud, comm, error) == (1, COMM_SUCCESS, 0)
    ok(ph.write1ByteTxRx(port, 1, ADDR_BAUDRATE, 1))
    # clear_multi_turn.py: extended position mode, a long move, stop where it is, clear the turns
    ok(ph.write1ByteTxRx(port, 1, ADDR_OPERATING_MODE, 4))
    ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE_ENABLE, 1))
    ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL_POSITION, 1048575))
    time.sleep(1.0)
    present = ph.read4ByteTxRx(port, 1, ADDR_PRESENT_POSITION)[0]
    assert present > 4096  # more than a turn on
    ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL_POSITION, present))
    time.sleep(0.3)
    ok(ph.clearMultiTurn(port, 1))
    after = ph.read4ByteTxRx(port, 1, ADDR_PRESENT_POSITION)[0]
    assert 0 <= after < 4096 and abs(after - present % 4096) <= 30


def test_example_multi_port(tmp_path):
    buses = [SimBus(tmp_path / "ttyDXL1", "1"), SimBus(tmp_path / "ttyDXL2", "2")]
    ports = [PortHandler(str(bus.link)) for bus in buses]
    ph = PacketHandler(2.0)
    try:
        for port in ports:
            assert port.openPort() and port.setBaudRate(BAUDRATE)
        ok(ph.write1ByteTxRx(ports[0], 1, ADDR_TORQUE_ENABLE, 1))
        ok(ph.write1ByteTxRx(ports[1], 2, ADDR_TORQUE_ENABLE, 1))
        assert ph.ping(ports[0], 2)[1] == COMM_RX_TIMEOUT  # ID 2 is on the other port
        for goal in (DXL_MAXIMUM_POSITION_VALUE, DXL_MINIMUM_POSITION_VALUE):
            ok(ph.write4ByteTxRx(ports[0], 1, ADDR_GOAL_POSITION, goal))
            ok(ph.write4ByteTxRx(ports[1], 2, ADDR_GOAL_POSITION, goal))
            move_until_reached(ph, ports[0], 1, goal)
            move_until_reached(ph, ports[1], 2, goal)
    finally:
        for port in ports:
            port.closePort()
        for bus in buses:
            bus.close()


# -- the gaps, one by one ----------------------------------------------------------------------------------------
def test_indirect_writes_go_to_whole_items_across_items():
    table = ControlTable()
    for k, target in enumerate((116, 117, 118, 119, 65)):
        assert table.write(168 + 2 * k, target.to_bytes(2, "little"), False, 3) == 0
    assert table.write(224, (3000).to_bytes(4, "little") + b"\x01", True, 3) == 0
    assert table.get("GOAL_POSITION") == 3000 and table.get("LED") == 1
    # through indirection a write still has to cover whole items: two bytes of Goal Position are refused
    assert table.write(224, b"\x10\x00", True, 3) == DATA_LENGTH_ERROR
    assert table.get("GOAL_POSITION") == 3000  # and nothing of it was applied


def test_baud_rate_mismatch_and_switch(sim_bus):
    port, ph = sim_bus
    assert port.setBaudRate(1_000_000)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT  # the servos are at 57600: garbage to them, no reply
    assert port.setBaudRate(57600)
    ok(ph.write1ByteTxRx(port, 1, ADDR_BAUDRATE, 3))  # its status still at 57600
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT and ph.ping(port, 2)[0] == 1070
    assert port.setBaudRate(1_000_000)
    assert ph.ping(port, 1)[:2] == (1070, COMM_SUCCESS) and ph.ping(port, 2)[1] == COMM_RX_TIMEOUT


def test_protocol_type_1_speaks_protocol_1(sim_bus):
    port, ph = sim_bus
    ok(ph.write1ByteTxRx(port, 1, 13, 1))  # Protocol Type: the status at 2.0, then it speaks 1.0
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    p1 = PacketHandler(1.0)
    assert p1.ping(port, 1) == (1070, COMM_SUCCESS, 0)
    assert p1.read2ByteTxRx(port, 1, 0) == (1070, COMM_SUCCESS, 0)
    assert p1.write1ByteTxRx(port, 1, ADDR_LED_RED, 1) == (COMM_SUCCESS, 0)
    assert p1.read1ByteTxRx(port, 1, ADDR_LED_RED) == (1, COMM_SUCCESS, 0)
    assert p1.write1ByteTxRx(port, 1, ADDR_OPERATING_MODE, 99) == (COMM_SUCCESS, 0x08)  # range error bit
    assert p1.write1ByteTxRx(port, 1, 13, 2) == (COMM_SUCCESS, 0)
    assert ph.ping(port, 1)[:2] == (1070, COMM_SUCCESS)


def test_drive_mode_reverse_direction_and_time_based_profile():
    bus = ServoBus((1,))
    servo = bus.servos[0]
    servo.table.set("OPERATING_MODE", 1)
    servo.table.set("DRIVE_MODE", 1)  # reverse
    assert servo.write(64, b"\x01") == 0 and servo.write(104, (100).to_bytes(4, "little")) == 0
    bus.advance(1.0)
    servo.refresh(1.0)
    assert servo.vel_radps < 0 and servo.table.get("PRESENT_VELOCITY") == pytest.approx(100, abs=3)
    assert servo.present_position() > 0 > servo.raw_pulses()
    bus = ServoBus((1,))
    servo = bus.servos[0]
    servo.table.set("DRIVE_MODE", 4)  # time-based profile: Profile Velocity 2000 ms, Acceleration 500 ms
    assert servo.write(64, b"\x01") == 0
    bus.advance(0.5)
    start = servo.present_position()
    assert servo.write(112, (2000).to_bytes(4, "little")) == 0 and servo.write(108, (500).to_bytes(4, "little")) == 0
    assert servo.write(116, (start + 2048).to_bytes(4, "little")) == 0
    bus.advance(0.5 + 1.0)
    assert servo.present_position() - start == pytest.approx(1024, abs=80)  # half way at half the time
    bus.advance(0.5 + 1.9)
    assert servo.present_position() - start < 2048 - DXL_MOVING_STATUS_THRESHOLD  # not early
    bus.advance(0.5 + 2.1)
    assert servo.present_position() - start == pytest.approx(2048, abs=DXL_MOVING_STATUS_THRESHOLD)


def transact(imu: b.EmulatedBno055, request: bytes, t: float) -> bytes:
    imu.feed(request, t)
    return imu.poll(t + 0.05)


def write(imu, reg: int, value: int, t: float) -> bytes:
    return transact(imu, bytes((0xAA, 0x00, reg, 0x01, value)), t)


def read(imu, reg: int, n: int, t: float) -> bytes:
    reply = transact(imu, bytes((0xAA, 0x01, reg, n)), t)
    assert reply[:2] == bytes((0xBB, n)), reply
    return reply[2:]


def heading(imu, t: float) -> float:
    return struct.unpack("<h", read(imu, b.EUL_DATA, 2, t))[0] / 16.0


def test_bno055_axis_remap_is_applied():
    imu = b.EmulatedBno055(SimParams({"SIM_IMU_FUSION_TAU_S": 0.0}), heading_deg=30.0)
    imu.set_truth(math.radians(-30.0), math.radians(10.0))
    assert write(imu, b.AXIS_MAP_CONFIG, 0x21, 0.0) == b"\xee\x01"  # X <- Y, Y <- X, Z <- Z
    assert write(imu, b.AXIS_MAP_SIGN, 0x01, 0.1) == b"\xee\x01"  # Z negative (a right-handed frame again)
    write(imu, b.OPR_MODE, b.MODE_NDOF, 0.2)
    acc = struct.unpack("<3h", read(imu, b.ACC_DATA, 6, 0.5))
    gyr = struct.unpack("<3h", read(imu, b.GYR_DATA, 6, 0.5))
    assert acc[2] == pytest.approx(-981, abs=2)  # gravity now on -Z
    assert gyr[2] == pytest.approx(-160, abs=2)  # the yaw rate too (10 dps x 16)
    # the remapped frame's x is the chip's y: 90 deg to the left of the nose
    assert heading(imu, 0.6) == pytest.approx((30.0 - 90.0) % 360.0, abs=0.2)


def test_bno055_modes_zero_what_they_do_not_run_and_imuplus_is_relative():
    imu = b.EmulatedBno055(heading_deg=120.0)
    write(imu, b.OPR_MODE, 0x01, 0.0)  # ACCONLY
    data = struct.unpack("<22h", read(imu, b.ACC_DATA, 44, 0.5))
    assert data[2] == pytest.approx(981, abs=2) and not any(data[3:])  # accelerometer only, no fusion output
    write(imu, b.OPR_MODE, b.MODE_CONFIG, 1.0)
    assert not any(read(imu, b.ACC_DATA, 44, 1.5))  # CONFIG: all output zero
    write(imu, b.OPR_MODE, b.MODE_IMU, 2.0)  # IMUPLUS: gyro and accelerometer only, relative heading
    assert heading(imu, 2.5) == 0.0 and not any(read(imu, b.MAG_DATA, 6, 2.5))
    imu.set_truth(math.radians(-150.0), 0.0)  # turned 30 deg clockwise
    assert heading(imu, 2.8) == pytest.approx(30.0 * 1.02, abs=0.1)  # by the gyro (2 % scale error)


def test_bno055_page1_sensor_config_outside_fusion_modes_as_adafruits_driver_uses_it(imu_server):
    import adafruit_bno055
    import serial

    with serial.Serial(imu_server.path, 115200, timeout=0.1) as uart:
        sensor = adafruit_bno055.BNO055_UART(uart)
        sensor.mode = adafruit_bno055.ACCONLY_MODE
        sensor.magnet_rate = adafruit_bno055.MAGNET_30HZ  # page 1 in a non-fusion mode (datasheet 3.5)
        assert sensor.magnet_rate == adafruit_bno055.MAGNET_30HZ
        sensor.mode = adafruit_bno055.NDOF_MODE  # back on page 0: the mode and the heading read right
        time.sleep(0.05)
        assert sensor.mode == adafruit_bno055.NDOF_MODE and sensor.euler[0] is not None
    imu = b.EmulatedBno055()
    write(imu, b.OPR_MODE, b.MODE_NDOF, 0.0)
    write(imu, b.PAGE_ID, 1, 0.1)
    assert write(imu, 0x09, 0x6D, 0.2) == bytes((0xEE, b.WRITE_FAIL))  # a fusion mode: the fusion controls it


def test_bno055_fusion_lags_overshoots_drifts_and_calibrates():
    imu = b.EmulatedBno055(SimParams({"SIM_IMU_FUSION_TAU_S": 1.0, "SIM_IMU_GYRO_SCALE": 0.03}), heading_deg=0.0)
    write(imu, b.OPR_MODE, b.MODE_NDOF, 0.0)
    t = 0.1
    calib0 = read(imu, b.CALIB_STAT, 1, t)[0]
    assert calib0 & 0x03 == 0  # magnetometer not calibrated yet
    for k in range(100):  # a fast 90 deg turn clockwise in 1 s
        t += 0.01
        imu.set_truth(math.radians(-0.9 * (k + 1)), math.radians(-90.0))
        imu.advance(t)
    after_turn = heading(imu, t)
    assert 90.5 < after_turn < 90.0 * 1.03  # ran ahead with the gyro's scale error
    later = heading(imu, t + 4.0)
    assert abs(later - 90.0) < 0.3  # and came back to the magnetometer's within a few tau
    imu.params.set("SIM_IMU_MAG_DIST_DEG", 40.0)  # a magnetic disturbance: followed with tau, not at once
    t += 4.0
    assert abs(heading(imu, t + 0.05) - 90.0) < 3.0
    assert heading(imu, t + 1.0) == pytest.approx(90.0 + 40.0 * (1 - math.exp(-1.0)), abs=2.0)
    for k in range(100):  # keep turning: the magnetometer's calibration level rises with the headings seen
        imu.set_truth(math.radians(-90.0 - 1.2 * (k + 1)), math.radians(-120.0))
        imu.advance(t + 1.0 + 0.01 * (k + 1))
    calib = read(imu, b.CALIB_STAT, 1, t + 2.1)[0]
    assert calib & 0x03 == 3 and (calib >> 4) & 0x03 == 3 and calib >> 6 == 3  # mag, gyro, system
