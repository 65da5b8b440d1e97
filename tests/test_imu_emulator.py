"""The BNO055 emulator: Adafruit's BNO055_UART driver (over pyserial) as the real peer, then the protocol's
status codes, mode and reset timing, and each fault, on a simulated clock."""

from __future__ import annotations

import math
import random
import statistics
import struct
import time

import pytest
import serial

from hil_sim import bno055 as b
from hil_sim.params import SimParams

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)


def ideal(values: dict | None = None) -> SimParams:
    """SIM parameters of an ideal compass (no fusion dynamics): for the tests of the protocol and registers."""
    return SimParams({"SIM_IMU_FUSION_TAU_S": 0.0, **(values or {})})


def test_adafruit_driver_initialises_and_reads_the_heading(imu_server):
    import adafruit_bno055

    imu_server.call("set_heading_deg", 123.5)
    with serial.Serial(imu_server.path, 115200, timeout=0.1) as uart:
        sensor = adafruit_bno055.BNO055_UART(uart)  # chip id, reset, page 1 config, NDOF
        assert sensor.mode == adafruit_bno055.NDOF_MODE
        heading, roll, pitch = sensor.euler
        assert heading == pytest.approx(123.5, abs=1 / 16) and roll == 0 and pitch == 0
        imu_server.call("set_truth", math.radians(-200.0), math.radians(-15.0))
        time.sleep(0.03)  # the fusion output is refreshed at 100 Hz
        assert sensor.euler[0] == pytest.approx(200.0, abs=1 / 16)
        assert sensor.gyro[2] == pytest.approx(math.radians(-15.0), abs=0.002)
        assert sensor.temperature == 25
        w, x, y, z = sensor.quaternion
        assert math.degrees(-2 * math.atan2(z, w)) % 360 == pytest.approx(200.0, abs=0.1)


def transact(imu: b.EmulatedBno055, data: bytes, t: float) -> bytes:
    imu.advance(t)
    imu.feed(data, t)
    return imu.poll(t + 0.05)


@pytest.mark.parametrize(
    "request_bytes,reply",
    [
        (bytes((0xAA, 0x01, 0x00, 0x01)), bytes((0xBB, 0x01, 0xA0))),  # chip id
        (bytes((0xAA, 0x01, 0x7F, 0x02)), bytes((0xEE, b.REGMAP_INVALID_ADDRESS))),
        (bytes((0xAA, 0x00, 0x1A, 0x01, 0x00)), bytes((0xEE, b.REGMAP_WRITE_DISABLED))),  # Euler is read-only
        (bytes((0x55, 0x01, 0x00, 0x01)), bytes((0xEE, b.WRONG_START_BYTE))),
        (bytes((0xAA, 0x01, 0x00, 0x00)), bytes((0xEE, b.MIN_LENGTH))),
        (bytes((0xAA, 0x01, 0x00, 0x81)), bytes((0xEE, b.MAX_LENGTH))),
        (bytes((0xAA, 0x00, 0x3B, 0x01, 0x80)), bytes((0xEE, b.WRITE_SUCCESS))),
    ],
)
def test_protocol_status_codes(request_bytes, reply):
    assert transact(b.EmulatedBno055(), request_bytes, 0.0) == reply


def test_config_registers_refused_outside_config_mode_and_timeout():
    imu = b.EmulatedBno055()
    assert transact(imu, bytes((0xAA, 0x00, 0x3D, 0x01, 0x0C)), 0.0) == b"\xee\x01"
    assert transact(imu, bytes((0xAA, 0x00, 0x3B, 0x01, 0x84)), 0.1) == bytes((0xEE, b.WRITE_FAIL))
    imu.feed(bytes((0xAA, 0x01)), 0.2)
    imu.line_idle(0.21)
    assert imu.poll(0.3) == bytes((0xEE, b.RECEIVE_CHARACTER_TIMEOUT))


def read_heading(imu: b.EmulatedBno055, t: float) -> float:
    reply = transact(imu, bytes((0xAA, 0x01, b.EUL_DATA, 0x02)), t)
    assert reply[:2] == b"\xbb\x02"
    return struct.unpack("<h", reply[2:4])[0] / 16.0


def test_mode_switch_times_and_fusion_rate():
    imu = b.EmulatedBno055(ideal(), heading_deg=90.0)
    transact(imu, bytes((0xAA, 0x00, 0x3D, 0x01, 0x0C)), 1.0)
    assert read_heading(imu, 1.005) == 0.0  # CONFIG -> NDOF takes 7 ms
    assert read_heading(imu, 1.020) == 90.0
    imu.set_heading_deg(91.0)
    assert read_heading(imu, 1.0205) == 90.0  # the fusion output updates at 100 Hz only
    assert read_heading(imu, 1.032) == 91.0
    transact(imu, bytes((0xAA, 0x00, 0x3D, 0x01, 0x00)), 2.0)
    assert imu.mode_ready_at == pytest.approx(2.0 + 0.019)


def test_reset_is_silent_then_defaults():
    imu = b.EmulatedBno055()
    transact(imu, bytes((0xAA, 0x00, 0x3D, 0x01, 0x0C)), 0.0)
    assert transact(imu, bytes((0xAA, 0x00, 0x3F, 0x01, 0x20)), 1.0) == b""  # no acknowledgement
    assert transact(imu, bytes((0xAA, 0x01, 0x00, 0x01)), 1.3) == b""  # still booting
    assert transact(imu, bytes((0xAA, 0x01, 0x3D, 0x01)), 1.7) == bytes((0xBB, 0x01, 0x00))  # back, in CONFIG


def ndof(imu: b.EmulatedBno055, t: float = 0.0) -> float:
    transact(imu, bytes((0xAA, 0x00, 0x3D, 0x01, 0x0C)), t)
    return t + 0.02


def test_heading_noise_has_the_configured_sigma():
    imu = b.EmulatedBno055(ideal({"SIM_IMU_NOISE_DEG": 2.0, "SIM_IMU_SEED": 3}), heading_deg=180.0)
    t = ndof(imu)
    samples = []
    for k in range(400):
        samples.append(read_heading(imu, t + 0.01 * k))
    assert statistics.mean(samples) == pytest.approx(180.0, abs=0.4)
    assert statistics.stdev(samples) == pytest.approx(2.0, rel=0.15)


def test_gyro_bias_freeze_dropout_and_magnetic_errors():
    params = ideal({"SIM_IMU_GYRO_BIAS_DPS": 1.5})
    imu = b.EmulatedBno055(params, heading_deg=0.0)
    t = ndof(imu)
    reply = transact(imu, bytes((0xAA, 0x01, b.GYR_DATA, 0x06)), t)
    assert struct.unpack("<hhh", reply[2:])[2] == 24  # 1.5 dps x 16
    # magnetic disturbance: a heading offset
    params.set("SIM_IMU_MAG_DIST_DEG", 20.0)
    assert read_heading(imu, t + 0.1) == pytest.approx(20.0, abs=1 / 16)
    params.set("SIM_IMU_MAG_DIST_DEG", 0.0)
    # hard iron: an error that depends on the heading (none at 0 deg, most near 90 deg)
    params.set("SIM_IMU_HARD_IRON_UT", 10.0)
    assert read_heading(imu, t + 0.2) == pytest.approx(0.0, abs=1 / 16)
    imu.set_heading_deg(90.0)
    expected = math.degrees(math.atan2(25.0, 10.0))
    assert read_heading(imu, t + 0.3) == pytest.approx(expected, abs=1 / 16)
    params.set("SIM_IMU_HARD_IRON_UT", 0.0)
    # freeze: the output stays
    params.set("SIM_IMU_FREEZE", 1)
    imu.set_heading_deg(45.0)
    assert read_heading(imu, t + 0.4) == pytest.approx(expected, abs=1 / 16)
    params.set("SIM_IMU_FREEZE", 0)
    assert read_heading(imu, t + 0.5) == 45.0
    # dropout: no answer at all
    params.set("SIM_IMU_DROPOUT", 1)
    assert transact(imu, bytes((0xAA, 0x01, 0x00, 0x01)), t + 0.6) == b""
    params.set("SIM_IMU_DROPOUT", 0)
    assert transact(imu, bytes((0xAA, 0x01, 0x00, 0x01)), t + 0.7) == bytes((0xBB, 0x01, 0xA0))


def test_garbage_never_crashes_the_imu():
    imu = b.EmulatedBno055()
    rng = random.Random(9)
    t = 0.0
    for _ in range(500):
        t += 0.002
        imu.feed(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30))), t)
        imu.poll(t)
        if rng.random() < 0.1:
            imu.line_idle(t)
    imu.line_idle(t + 0.01)
    imu.poll(t + 1)
    assert transact(imu, bytes((0xAA, 0x01, 0x00, 0x01)), t + 1) == bytes((0xBB, 0x01, 0xA0))
