"""Start the firmware from a board config (JSON): check it (firmware_py.board_config), then HAL, fish, boot
sequence, loop, inside one handler (run).
"""

# The firmware's modules, each after the firmware_py modules it imports (tests/test_layers.py checks the order
# and that nothing is missing). preload() loads them one at a time with a collection after each: a nested import
# keeps every outer module's half-run top level alive until it returns: on the unix port importing app in one
# chain failed in a 136 KiB heap, preloaded the same modules load in 128 KiB.
MODULES = (
    "firmware_py.ondemand", "firmware_py.message", "firmware_py.gen.fishlink_msgs", "firmware_py.gen.dxl_consts",
    "firmware_py.units",    "firmware_py.control", "firmware_py.framing", "firmware_py.dxl2", "firmware_py.dxl_master",
    "firmware_py.modes", "firmware_py.commands", "firmware_py.timebase", "firmware_py.failsafe", "firmware_py.imu",
    "firmware_py.imu_health", "firmware_py.signing", "firmware_py.link_auth", "firmware_py.fishlink",
    "firmware_py.link_server", "firmware_py.outbox", "firmware_py.param_server", "firmware_py.params",
    "firmware_py.supervisor", "firmware_py.telemetry", "firmware_py.crash", "firmware_py.app",
    "firmware_py.hal.storage",
)
# loaded when needed and not kept (firmware_py.ondemand): the board config's checks (at the start), a crash's
# report (at a crash), the signing state's reading and KEY_SET (firmware_py.link_auth._rare)
ON_DEMAND = ("firmware_py.board_config", "firmware_py.crash_report", "firmware_py.link_setup")
HAL_MODULES = {"board": "firmware_py.hal.board", "unix": "firmware_py.hal.unix", "lockstep": "firmware_py.hal.unix"}


def preload(hal="unix"):
    """Import the firmware leaf first, collecting after each module (the smallest heap peak at start)."""
    import gc

    gc.collect()
    for name in MODULES + (HAL_MODULES[hal], "firmware_py.hal"):
        __import__(name)
        gc.collect()


def load_config(path):
    """The board config (firmware_py.board_config.load, loaded for the start only: firmware_py.ondemand)."""
    from firmware_py.ondemand import load_once

    return load_once("firmware_py.board_config").load(path)


def check_config(config):
    """None, or one line saying what is wrong with a board config (firmware_py.board_config.check)."""
    from firmware_py.ondemand import load_once

    return load_once("firmware_py.board_config").check(config)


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
    preload(config.get("hal", "unix"))  # before the HAL: one module at a time (see MODULES)
    from firmware_py.crash import CrashRecord

    if hal is None:
        from firmware_py.hal import make_hal

        hal = make_hal(config)
    record = CrashRecord(hal.crash_store)
    while boots != 0:
        boots -= 1
        safe = record.safe_mode()
        booted = False
        fish = None  # the last boot's fish is garbage before the next is made (the heap holds one)
        try:
            fish = start(config, hal, record)
            booted = True
            fish.run(max_cycles)
            if not fish.reboot_requested:
                return 0
            record.clear()
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 (the one place that takes everything: the fish must go on)
            record.crashed(exc)
            print("crankfish firmware: crash " + str(record.count) + ": " + record.cause)
            try:
                from firmware_py.crash_report import print_traceback

                print_traceback(exc)
            except Exception:  # noqa: BLE001, S110 (no heap for it: the line above said what)
                pass
            if safe and not booted:
                # not even safe mode boots (no heap for the code, a broken build): resetting would loop for ever;
                # the firmware ends (a board: its REPL shows this, the servos' Bus Watchdog has stopped them)
                print("crankfish firmware: safe mode cannot boot: giving up")
                return 1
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
