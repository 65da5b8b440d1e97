"""Start the firmware from a board config (JSON): HAL, fish, boot sequence, loop."""

import json


def load_config(path):
    with open(path) as f:
        return json.load(f)


def run(config_path, max_cycles=-1):
    from firmware_py.app import Fish
    from firmware_py.hal import make_hal

    config = load_config(config_path)
    fish = Fish(make_hal(config), config)
    fish.boot()
    fish.run(max_cycles)
    return 0
