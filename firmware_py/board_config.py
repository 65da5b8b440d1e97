"""The board config (JSON), read and checked at the start: a config the fish cannot run with (not two distinct
servo IDs, an unknown HAL, a port missing) is refused with one line naming the key, before anything is opened.
firmware_py.boot loads this module for the start and drops it (its code is not kept in the heap)."""

import json

HALS = ("board", "unix", "lockstep")
MAX_CONFIG_BYTES = 8192  # a board config is under 1 KiB: anything larger is not one


def load(path):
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


def check(config):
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
