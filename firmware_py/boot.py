"""Start the firmware from a board config (JSON): check it, then HAL, fish, boot sequence, loop.

A config the fish cannot run with (not two distinct servo IDs, an unknown HAL, a port missing) is refused
with one line naming the key, before anything is opened.
"""

import json

HALS = ("board", "unix", "lockstep")


def load_config(path):
    with open(path) as f:
        return json.load(f)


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


def run(config_path, max_cycles=-1):
    from firmware_py.app import Firmware
    from firmware_py.hal import make_hal

    try:
        config = load_config(config_path)
    except (OSError, ValueError) as exc:
        print("crankfish firmware: cannot read the config " + str(config_path) + ": " + str(exc))
        return 2
    problem = check_config(config)
    if problem is not None:
        print("crankfish firmware: config " + str(config_path) + ": " + problem)
        return 2
    fish = Firmware(make_hal(config), config)
    fish.boot()
    fish.run(max_cycles)
    return 0
