"""Hardware abstraction: the only place the firmware touches time, UARTs and storage (ArduPilot's AP_HAL).

`make_hal(config)` returns an object with `clock`, `open_port(name)`, `storage` (parameters), `key_file` and
`link_state` (the signing key and the newest timestamps accepted per link id), chosen by the board
config: `"hal": "board"` (machine.UART + direction pin or the USB serial, time.ticks_*), `"unix"` (pty paths,
real time) or `"lockstep"` (pty paths, time owned by the simulator over a pair of FIFOs, "clock_fifos"). On the
last two, `"clock_offset_us"` starts the 30-bit tick counter that far along its circle (tests cross the wrap).
"""


class Hal:
    def __init__(self, clock, port_factory, storage, key_file=None, link_state=None):
        self.clock = clock
        self._port_factory = port_factory
        self.storage = storage
        self.key_file = key_file
        self.link_state = link_state

    def open_port(self, name):
        """The serial port named in the config's "ports" table ("dxl", "imu", "link")."""
        return self._port_factory(name)


def make_hal(config):
    from firmware_py.hal.storage import FileStorage, KeyFile

    kind = config.get("hal", "unix")
    ports = config.get("ports", {})
    if kind == "board":
        from firmware_py.hal import board

        clock = board.BoardClock()
        storage = FileStorage(config, "crankfish_params.json")
        return Hal(clock, lambda name: board.open_port(ports[name], clock), storage, KeyFile(config, "crankfish.key"),
                   FileStorage(config, "crankfish_link.json", "link_state_file"))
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
               FileStorage(config, "crankfish_link.json", "link_state_file"))
