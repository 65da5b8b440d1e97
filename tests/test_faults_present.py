"""Faults are cleared only when gone (issue 36 items 3 and 5): what makes each IMU fault present, judged by the
monitor itself (the fault matrix runs the same through the whole stack: hil_sim/scenarios/matrix/mag-* and
imu-*-cleared, imu-silent-at-boot-cleared)."""

from __future__ import annotations

from firmware_py.gen import fishlink_msgs as fl
from firmware_py.imu_health import ImuMonitor
from firmware_py.params import ParamTable

STEP_MS = 10
BEATING_LSB = 200  # motor 1's Present Velocity while the tail beats


class Imu:
    """What ImuMonitor reads of the BNO055 driver."""

    def __init__(self):
        self.fresh = True
        self.heading_lsb = 0
        self.gyro_lsb = 0
        self.yaw_mrad = 0
        self.yaw_rate_mradps = 0


def _run(monitor, imu, ms, motor1_lsb, turn_mradps=0, offset_mrad=0):
    """ms of cycles: the head turning at turn_mradps (gyro and heading agree, the heading off by offset_mrad)."""
    for _ in range(ms // STEP_MS):
        if turn_mradps:
            imu.yaw_rate_mradps = turn_mradps
            imu.gyro_lsb = turn_mradps
            imu._true = getattr(imu, "_true", 0) + turn_mradps * STEP_MS / 1000
        imu.yaw_mrad = int(getattr(imu, "_true", 0)) + offset_mrad
        imu.heading_lsb = imu.yaw_mrad
        monitor.update(STEP_MS, imu, motor1_lsb)


def test_a_frozen_imu_stays_frozen_when_the_tail_stops_until_its_output_moves():
    """IMU_FROZEN was present only while the tail beat, so in FAILSAFE (tail parked) CLEAR_FAULT was accepted
    with the IMU still frozen."""
    monitor, imu = ImuMonitor(ParamTable()), Imu()
    _run(monitor, imu, 1000, BEATING_LSB)  # identical output while beating: frozen after IMU_FREEZE_MS
    assert monitor.faults() & fl.FAULT_IMU_FROZEN
    _run(monitor, imu, 5000, 0)  # FAILSAFE: the tail parked, the output still the same
    assert monitor.faults() & fl.FAULT_IMU_FROZEN, "frozen forgotten once the tail stopped"
    _run(monitor, imu, 100, 0, turn_mradps=50)  # the output moves again
    assert not monitor.faults() & fl.FAULT_IMU_FROZEN


def test_a_magnetic_disturbance_that_stays_is_present_until_it_is_gone():
    """The detector's slow filter absorbed a lasting offset in about 5 s: CLEAR_FAULT at 10 s was accepted with
    the heading 65 degrees off. Held while disturbed, the disturbance is present until the heading agrees with
    the gyro's reckoning from before it."""
    monitor, imu = ImuMonitor(ParamTable()), Imu()
    _run(monitor, imu, 6000, BEATING_LSB, turn_mradps=100)  # heading and gyro agree: healthy
    assert monitor.faults() == 0 and monitor.trusted()
    _run(monitor, imu, 1000, BEATING_LSB, turn_mradps=100, offset_mrad=1047)  # 60 degrees of disturbance
    assert monitor.faults() & fl.FAULT_MAG_DISTURBED
    _run(monitor, imu, 30000, BEATING_LSB, turn_mradps=100, offset_mrad=1047)  # it stays, 30 s
    assert monitor.faults() & fl.FAULT_MAG_DISTURBED, "a lasting disturbance taken as gone"
    _run(monitor, imu, 1000, BEATING_LSB, turn_mradps=100)  # the magnet taken away
    assert not monitor.faults() & fl.FAULT_MAG_DISTURBED and monitor.trusted()
