"""Start the firmware from a board config (JSON): check it, then HAL, fish, boot sequence, loop.

A config the fish cannot run with (not two distinct servo IDs, an unknown HAL, a port missing) is refused
with one line naming the key, before anything is opened.
"""

import json

HALS = ("board", "unix", "lockstep")
MAX_CONFIG_BYTES = 8192  # a board config is under 1 KiB: anything larger is not one

# The firmware's modules, each after the firmware_py modules it imports (tests/test_layers.py checks the order
# and that nothing is missing). preload() loads them one at a time with a collection after each: a nested import
# keeps every outer module's half-run top level alive until it returns: on the unix port importing app in one
# chain failed in a 136 KiB heap, preloaded the same modules load in 128 KiB.
MODULES = (
    "firmware_py.message", "firmware_py.gen.fishlink_msgs", "firmware_py.gen.dxl_consts", "firmware_py.units",
    "firmware_py.control", "firmware_py.framing", "firmware_py.dxl2", "firmware_py.dxl_master",
    "firmware_py.modes", "firmware_py.commands", "firmware_py.timebase", "firmware_py.failsafe", "firmware_py.imu",
    "firmware_py.imu_health", "firmware_py.signing", "firmware_py.link_auth", "firmware_py.fishlink",
    "firmware_py.link_server", "firmware_py.outbox", "firmware_py.param_server", "firmware_py.params",
    "firmware_py.supervisor", "firmware_py.telemetry", "firmware_py.crash", "firmware_py.app",
    "firmware_py.hal.storage",
)
HAL_MODULES = {"board": "firmware_py.hal.board", "unix": "firmware_py.hal.unix", "lockstep": "firmware_py.hal.unix"}


def preload(hal="unix"):
    """Import the firmware leaf first, collecting after each module (the smallest heap peak at start)."""
    import gc

    gc.collect()
    for name in MODULES + (HAL_MODULES[hal], "firmware_py.hal"):
        __import__(name)
        gc.collect()


def load_config(path):
    """The board config: read as bytes, any damage one error (OSError or ValueError), never another exception."""
    with open(path, "rb") as f:
        data = f.read(MAX_CONFIG_BYTES + 1)
    if len(data) > MAX_CONFIG_BYTES:
        raise ValueError("over " + str(MAX_CONFIG_BYTES) + " bytes")
    why = None
    try:
        return json.loads(data.decode())
    except Exception as exc:  # UnicodeError, a parser's RuntimeError on deep nesting...: one kind of error
        why = type(exc).__name__
    raise ValueError("not valid JSON (" + why + ")")


def check_config(config):
    """None, or one line saying what is wrong with a board config."""
    if not isinstance(config, dict):
        return "the config is not a JSON object"
    ids = config.get("servo_ids", [1, 2])
    if not isinstance(ids, list) or len(ids) != 2:
        return "servo_ids: the fish has two servos (motor 1, motor 2), got " + repr(ids)
    for dxl_id in ids:
        if not isinstance(dxl_id, int) or isinstance(dxl_id, bool) or not 0 <= dxl_id <= 252:
            return "servo_ids: " + repr(dxl_id) + " is not a DYNAMIXEL ID (0..252)"
    if ids[0] == ids[1]:
        return "servo_ids: the two servos need distinct IDs, got " + repr(ids)
    hal = config.get("hal", "unix")
    if hal not in HALS:
        return "hal: " + repr(hal) + " is not one of board, unix, lockstep"
    ports = config.get("ports", {})
    for name in ("dxl", "imu", "link"):
        if not isinstance(ports, dict) or name not in ports:
            return "ports: no " + repr(name) + " port"
    if hal == "lockstep" and "clock_fifos" not in config:
        return "clock_fifos: the lockstep HAL needs the simulator's clock FIFOs"
    return None


def run(config_path, max_cycles=-1, hal=None, boots=-1):
    """Read and check the config, then run the fish inside one handler: no exception ends the firmware. One
    that escapes the loop is recorded (firmware_py.crash) and the fish is reset (a board: machine.reset(); the
    unix port: started again in this process); the next boot reports it, and after crash.SAFE_AFTER crashes in
    a row boots into safe mode. A REBOOT command ends the loop the same way, without a crash. (`hal` and
    `boots`, the most boots to run, are for tests.)"""
    try:
        config = load_config(config_path)
    except (OSError, ValueError) as exc:
        print("crankfish firmware: cannot read the config " + str(config_path) + ": " + str(exc))
        return 2
    problem = check_config(config)
    if problem is not None:
        print("crankfish firmware: config " + str(config_path) + ": " + problem)
        return 2
    from firmware_py.crash import CrashRecord

    if hal is None:
        from firmware_py.hal import make_hal

        hal = make_hal(config)
    record = CrashRecord(hal.crash_store)
    while boots != 0:
        boots -= 1
        try:
            fish = start(config, hal, record)
            fish.run(max_cycles)
            if not fish.reboot_requested:
                return 0
            record.clear()
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 (the one place that takes everything: the fish must go on)
            record.crashed(exc)
            print("crankfish firmware: crash " + str(record.count) + ": " + record.cause)
        hal.reset()  # a board does not come back from here; the unix HAL returns and the fish boots again
    return 1


def start(config, hal=None, record=None):
    """The fish of a checked config, its code loaded and its boot sequence run; `hal` by default the one the
    config names; `record` the crash record its boot reports (safe mode after too many)."""
    import gc

    preload(config.get("hal", "unix"))
    from firmware_py.app import Firmware

    if hal is None:
        from firmware_py.hal import make_hal

        hal = make_hal(config)
    fish = Firmware(hal, config, record=record)
    fish.boot()
    gc.collect()
    return fish
