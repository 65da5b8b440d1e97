"""SIM_* parameters: named, typed, bounded knobs for the simulated hardware and its faults
(ArduPilot SITL's SIM_ parameters are the model). Settable at start (`--fault NAME=VALUE`) and at run time.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class SimParam:
    name: str
    default: float
    min: float
    max: float
    unit: str
    doc: str
    integer: bool = False


# One table for every emulator; each device reads the ones it needs.
PARAMS: tuple[SimParam, ...] = (
    # servo bus
    SimParam("SIM_DXL_DROP", 0.0, 0.0, 1.0, "", "fraction of servo replies silently dropped"),
    SimParam("SIM_DXL_CORRUPT", 0.0, 0.0, 1.0, "", "fraction of servo replies with one byte corrupted"),
    SimParam("SIM_DXL_DELAY_MS", 0.0, 0.0, 1000.0, "ms", "extra delay before every servo reply"),
    SimParam("SIM_DXL_WIRE_TIME", 1, 0, 1, "", "1: replies take their serial time at the servo's baud rate", True),
    SimParam("SIM_DXL_REBOOT_MS", 100.0, 0.0, 5000.0, "ms", "time a servo stays silent after REBOOT/FACTORY_RESET"),
    SimParam("SIM_DXL_OVERLOAD_S", 1.0, 0.01, 60.0, "s", "time at stall torque before the overload error"),
    SimParam("SIM_DXL1_HWERR", 0, 0, 255, "", "Hardware Error bits forced on ID 1 (1 voltage, 4 heat, 32 load)", True),
    SimParam("SIM_DXL2_HWERR", 0, 0, 255, "", "Hardware Error Status bits forced on servo ID 2", True),
    SimParam("SIM_DXL1_STALL", 0, 0, 1, "", "1: servo ID 1's shaft is jammed", True),
    SimParam("SIM_DXL2_STALL", 0, 0, 1, "", "1: servo ID 2's shaft is jammed", True),
    SimParam("SIM_DXL_SEED", 0, 0, 2**31 - 1, "", "random seed of the bus faults", True),
    SimParam("SIM_DXL1_BROWNOUT", 0, 0, 1, "", "1: servo ID 1 loses power a moment and reboots (once)", True),
    SimParam("SIM_DXL2_BROWNOUT", 0, 0, 1, "", "1: servo ID 2 loses power a moment and reboots (once)", True),
    # the fish's host link and its board
    SimParam("SIM_LINK_GARBAGE_BPS", 0.0, 0.0, 1e6, "B/s", "random bytes per second into the fish's host link"),
    SimParam("SIM_LINK_ECHO", 0, 0, 1, "", "1: the fish's own frames are echoed back into its input", True),
    SimParam("SIM_LINK_SEED", 0, 0, 2**31 - 1, "", "random seed of the link garbage", True),
    SimParam("SIM_FW_STALL_MS", 0.0, 0.0, 60000.0, "ms",
             "the firmware gets no time for this long, once (at its next sleep; then this reads 0 again)"),
    # battery (3S LiPo, the servos report its voltage)
    SimParam("SIM_BATT_CAPACITY_MAH", 1800.0, 100.0, 20000.0, "mAh", "battery capacity"),
    SimParam("SIM_BATT_SOC", 1.0, 0.0, 1.0, "", "state of charge at start"),
    SimParam("SIM_BATT_R_OHM", 0.06, 0.0, 2.0, "ohm", "internal resistance of the pack"),
    SimParam("SIM_BATT_SAG_V", 0.0, 0.0, 12.0, "V", "extra voltage drop (a sagging or failing pack)"),
    SimParam("SIM_BATT_BASE_A", 0.15, 0.0, 5.0, "A", "current of the MCU board and sensors"),
    SimParam("SIM_BATT_PC_W", 14.0, 0.0, 100.0, "W",
             "onboard computer's power (Khadas VIM4 with WiFi and ROS, the paper's; 0: none on board)"),
    SimParam("SIM_BATT_DCDC_EFF", 0.9, 0.3, 1.0, "", "efficiency of the onboard computer's DC-DC converter"),
    # IMU (BNO055)
    SimParam("SIM_IMU_DROPOUT", 0, 0, 1, "", "1: the IMU stops answering", True),
    SimParam("SIM_IMU_FREEZE", 0, 0, 1, "", "1: the IMU's outputs freeze at their last values", True),
    SimParam("SIM_IMU_NOISE_DEG", 0.0, 0.0, 90.0, "deg", "white noise (1 sigma) on the fused heading"),
    SimParam("SIM_IMU_GYRO_NOISE_DPS", 0.0, 0.0, 100.0, "deg/s", "white noise (1 sigma) on the gyro"),
    SimParam("SIM_IMU_GYRO_BIAS_DPS", 0.0, -100.0, 100.0, "deg/s", "constant gyro z bias"),
    SimParam("SIM_IMU_HARD_IRON_UT", 0.0, 0.0, 200.0, "uT", "uncompensated hard-iron offset along the body x axis"),
    SimParam("SIM_IMU_MAG_DIST_DEG", 0.0, -180.0, 180.0, "deg", "magnetic disturbance: heading offset"),
    SimParam("SIM_IMU_SEED", 0, 0, 2**31 - 1, "", "random seed of the IMU noise", True),
    SimParam("SIM_IMU_FUSION_TAU_S", 1.0, 0.0, 60.0, "s",
             "fusion: time constant pulling the gyro-integrated heading to the magnetometer's (0: an ideal compass)"),
    SimParam("SIM_IMU_GYRO_SCALE", 0.02, -0.2, 0.2, "", "fusion: gyro scale error (0.02: turns read 2 % long)"),
)

BY_NAME: dict[str, SimParam] = {p.name: p for p in PARAMS}


class SimParams:
    """The current values; thread-safe; observers are told of every change."""

    def __init__(self, values: dict[str, float] | None = None):
        # the current values by name: read them here in a hot path (one dict lookup, no call); never write them
        # here: set() checks a value and tells the observers
        self.values = {p.name: p.default for p in PARAMS}
        self._lock = threading.Lock()
        self._observers: list[Callable[[str, float], None]] = []
        for name, value in (values or {}).items():
            self.set(name, value)

    def get(self, name: str) -> float:
        if name not in self.values:
            raise ValueError(f"{name}: unknown SIM parameter")
        return self.values[name]

    def __getitem__(self, name: str) -> float:
        try:  # the emulators ask a dozen times a millisecond: one lookup
            return self.values[name]
        except KeyError:
            raise ValueError(f"{name}: unknown SIM parameter") from None

    def set(self, name: str, value: float | str) -> float:
        """Set one parameter; ValueError naming it if unknown, not a number, or out of bounds."""
        spec = BY_NAME.get(name)
        if spec is None:
            raise ValueError(f"{name}: unknown SIM parameter (known: {', '.join(sorted(BY_NAME))})")
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: {value!r} is not a number") from None
        if spec.integer:
            if number != int(number):
                raise ValueError(f"{name}: {value!r} is not an integer")
            number = int(number)
        if not spec.min <= number <= spec.max:
            raise ValueError(f"{name}: {value!r} is outside [{spec.min:g}, {spec.max:g}] {spec.unit}".rstrip())
        with self._lock:
            self.values[name] = number
            observers = list(self._observers)
        for observer in observers:
            observer(name, number)
        return number

    def update(self, assignments: Iterable[str]) -> None:
        """Apply 'NAME=VALUE' strings (the CLI's --fault options)."""
        for text in assignments:
            name, sep, value = text.partition("=")
            if not sep:
                raise ValueError(f"{text}: expected NAME=VALUE")
            self.set(name.strip(), value.strip())

    def observe(self, callback: Callable[[str, float], None]) -> None:
        self._observers.append(callback)

    def as_dict(self) -> dict[str, float]:
        with self._lock:
            return dict(self.values)
