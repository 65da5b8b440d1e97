"""Fixtures that start emulators on real pseudo-terminals; every one is stopped (with a timeout) afterwards."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from hil_sim.bno055 import Bno055
from hil_sim.params import SimParams
from hil_sim.server import DeviceServer
from hil_sim.servo_bus import ServoBus


@pytest.fixture
def bus_server(tmp_path):
    """A 2-servo bus on a pty published as a symlink; the bus runs at 1 Mbit/s (Baud Rate 3)."""
    params = SimParams()
    bus = ServoBus((1, 2), params)
    for servo in bus.servos:
        servo.table.set("BAUD_RATE", 3)
    server = DeviceServer(bus, tmp_path / "ttyDXL0", "bus").start()
    yield server
    server.stop()


@pytest.fixture
def sdk(bus_server):
    """DynamixelSDK's PortHandler + PacketHandler on the emulated bus."""
    port = PortHandler(bus_server.path)
    assert port.openPort() and port.setBaudRate(1_000_000)
    yield port, PacketHandler(2.0), bus_server
    port.closePort()


@pytest.fixture
def imu_server(tmp_path):
    imu = Bno055(SimParams(), heading_deg=0.0)
    server = DeviceServer(imu, tmp_path / "ttyIMU0", "imu").start()
    yield server
    server.stop()
