"""Fixtures that start emulators on real pseudo-terminals, each in a process of its own (DynamixelSDK and
pyserial busy-poll their ports: an emulator thread beside them in this process would wait for the GIL); every
one is stopped (with a timeout) afterwards."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from hil_sim.server import DeviceProcess

# xdist (pyproject: --dist loadgroup): a file's tests on one worker; these files, one after the other on one worker,
# never side by side: the operator tests drive a fish in real time from a terminal, the others start many processes
# (campaigns on process pools and a Dask cluster, plant fits): beside them the console's fish missed its servos.
_ONE_AT_A_TIME = {"test_operator.py", "test_campaign.py", "test_fidelity.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("one-at-a-time" if name in _ONE_AT_A_TIME else name))


@pytest.fixture
def bus_server(tmp_path):
    """A 2-servo bus on a pty published as a symlink; the bus runs at 1 Mbit/s (Baud Rate 3)."""
    server = DeviceProcess("bus", tmp_path / "ttyDXL0", ids=(1, 2), baud_code=3)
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
    # an ideal compass (no fusion dynamics): these tests check the protocol and the registers
    server = DeviceProcess("imu", tmp_path / "ttyIMU0", heading_deg=0.0, faults=("SIM_IMU_FUSION_TAU_S=0",))
    yield server
    server.stop()
