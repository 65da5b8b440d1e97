"""Hardware abstraction: the only place the firmware touches time, UARTs and storage (ArduPilot's AP_HAL).

`make_hal(config)` returns an object with `clock`, `open_port(name)`, `storage` (parameters), `key_file` and
`link_state` (the signing key and the newest timestamps accepted per link id), `crash_store` (the crash record,
firmware_py.crash), `wdt` (a board's machine.WDT, fed every cycle; None elsewhere), `reset()` and
`reset_cause()`, chosen by the board
config: `"hal": "board"` (machine.UART + direction pin or the USB serial, time.ticks_*), `"unix"` (pty paths,
real time) or `"lockstep"` (pty paths, time owned by the simulator over a pair of FIFOs, "clock_fifos"). On the
last two, `"clock_offset_us"` starts the 30-bit tick counter that far along its circle (tests cross the wrap).
"""


WATCHDOG_MS = 5000  # a board's machine.WDT: longer than the boot's longest step (servo retries, the IMU's reset)


class Hal:
    def __init__(self, clock, port_factory, storage, key_file=None, link_state=None, crash_store=None):
        self.clock = clock
        self._port_factory = port_factory
        self._ports = {}
        self.storage = storage
        self.key_file = key_file
        self.link_state = link_state
        self.crash_store = crash_store
        self.wdt = None

    def open_port(self, name):
        """The serial port named in the config's "ports" table ("dxl", "imu", "link"); opened once (a fish started
        again after a crash gets the same port)."""
        port = self._ports.get(name)
        if port is None:
            port = self._ports[name] = self._port_factory(name)
        return port

    def reset(self):
        """After a crash or a REBOOT: here (the unix port) the caller starts the fish again."""

    def reset_cause(self):
        """Why the board last reset, as a text, or None (power on, or no way to tell)."""
        return None


class BoardHal(Hal):
    """A MicroPython board: its watchdog runs from the start (a cycle that hangs resets the board), reset() is
    machine.reset(), reset_cause() machine.reset_cause()."""

    def __init__(self, clock, port_factory, storage, key_file, link_state, crash_store, watchdog_ms):
        Hal.__init__(self, clock, port_factory, storage, key_file, link_state, crash_store)
        import machine

        self._machine = machine
        self._cause = machine.reset_cause() if hasattr(machine, "reset_cause") else -1
        if watchdog_ms and hasattr(machine, "WDT"):
            self.wdt = machine.WDT(timeout=watchdog_ms)

    def reset(self):
        self._machine.reset()

    def reset_cause(self):
        m = self._machine
        if self._cause == getattr(m, "WDT_RESET", -2):
            return "the watchdog (the loop hung)"
        return None


def make_hal(config):
    from firmware_py.hal.storage import FileStorage, KeyFile, MirroredStorage

    kind = config.get("hal", "unix")
    ports = config.get("ports", {})
    if kind == "board":
        from firmware_py.hal import board

        clock = board.BoardClock()
        storage = FileStorage(config, "crankfish_params.json")
        return BoardHal(clock, lambda name: board.open_port(ports[name], clock), storage,
                        KeyFile(config, "crankfish.key"),
                        MirroredStorage(FileStorage(config, "crankfish_link.json", "link_state_file")),
                        FileStorage(config, "crankfish_crash.json", "crash_file"),
                        config.get("watchdog_ms", WATCHDOG_MS))
    from firmware_py.hal import unix

    offset = config.get("clock_offset_us", 0)  # tests: start the tick counter just before its wrap
    if kind == "lockstep":
        clock = unix.LockstepClock(config["clock_fifos"], offset)
    elif kind == "unix":
        clock = unix.SystemClock(offset)
    else:
        raise ValueError("hal: must be board, unix or lockstep")
    def open_port(name):
        port = unix.PtyPort(ports[name]["path"], clock)
        if kind == "lockstep":
            clock.watch(name, port)  # its byte count goes with every clock request
        return port

    return Hal(clock, open_port, FileStorage(config), KeyFile(config),
               MirroredStorage(FileStorage(config, "crankfish_link.json", "link_state_file")),
               FileStorage(config, "crankfish_crash.json", "crash_file"))
