"""Fixtures that start emulators on real pseudo-terminals, each in a process of its own (DynamixelSDK and
pyserial busy-poll their ports: an emulator thread beside them in this process would wait for the GIL); every
one is stopped (with a timeout) afterwards."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from hil_sim.server import DeviceProcess

# xdist (pyproject: -n 2 --dist loadgroup). The tests marked wall_clock (real time, timeouts on the wall clock, or
# many processes: process pools, a Dask cluster, plant fits) run one after another on one worker, never beside each
# other: a fish in real time then has at most one CPU-bound neighbour (the other worker's lockstep test, which
# no load can change), as every wall-clock test must stand. The rest go a file at a time to either worker.
WALL_CLOCK_GROUP = "wall-clock"
# fixtures that serve devices or a fish in real time: a test using one is wall_clock without saying so
WALL_CLOCK_FIXTURES = {"bus_server", "sdk", "imu_server", "sim_bus", "served"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if WALL_CLOCK_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.wall_clock)
        group = WALL_CLOCK_GROUP if item.get_closest_marker("wall_clock") else item.path.name
        item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(autouse=True)
def _wall_clock_guard(request, monkeypatch):
    """A test not marked wall_clock that starts a real-time SIL (realtime=True, a board run) or device emulators in
    this process fails at once, naming the mark it needs: unmarked, it could run beside anything on the other
    worker. (A `sim serve` started as a subprocess is not seen here: mark such a test yourself.)"""
    if request.node.get_closest_marker("wall_clock"):
        return
    from hil_sim import server, sil

    def refuse(cls, what, needs_mark=lambda kwargs: True):
        original = cls.__init__

        def guarded(self, *args, **kwargs):
            if needs_mark(kwargs):
                pytest.fail(f"{request.node.nodeid} starts {what}: mark it @pytest.mark.wall_clock (tests/conftest.py)")
            original(self, *args, **kwargs)

        monkeypatch.setattr(cls, "__init__", guarded)

    refuse(sil.LockstepSil, "the SIL in real time", lambda kwargs: bool(kwargs.get("realtime") or kwargs.get("board")))
    refuse(server.DeviceProcess, "device emulators answering in real time")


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
