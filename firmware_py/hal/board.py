"""HAL for a MicroPython board: machine.UART with a half-duplex direction pin for the DYNAMIXEL bus
(docs/micropython.md §3), the USB CDC serial (the REPL's) for a host link on a board whose UARTs are
taken (RP2040, ESP32), time.ticks_* and the board's flash filesystem. Imported only on a board, or on the
unix port under the SIL's machine shim (hil_sim/mp_shim): `machine` on the unix port has no UART."""

import time


class BoardClock:
    """time.ticks_* as they are: on a board they count on a 2**30 circle, and ticks_diff / ticks_add follow the
    port's own period (masking here broke them on the unix port, whose period is 2**62: deadlines were passed
    at once). time's own functions are bound on the instance, so clock.ticks_us() is one C call, not a bytecode
    call around one (~1k instructions each on the unix port, and a cycle makes about 15)."""

    def __init__(self):
        self.ticks_us = time.ticks_us
        self.cpu_us = time.ticks_us
        self.ticks_diff = time.ticks_diff
        self.ticks_add = time.ticks_add

    def sleep_until(self, t_us):
        while True:
            left = time.ticks_diff(t_us, time.ticks_us())
            if left <= 0:
                return
            time.sleep_us(left if left < 100000 else 100000)

    def wait_readable(self, port, timeout_us):
        start = time.ticks_us()
        while not port.any():
            if time.ticks_diff(time.ticks_us(), start) >= timeout_us:
                return False
        return True


def open_port(cfg, clock):
    """The port a board config's entry describes: {"usb_cdc": true} or a UART."""
    if cfg.get("usb_cdc"):
        return UsbCdcPort(clock)
    return UartPort(cfg, clock)


class UsbCdcPort:
    """The host link over the board's USB serial (sys.stdin / sys.stdout as bytes). Ctrl-C is switched off
    (micropython.kbd_intr(-1)): a 0x03 in a frame is data, not a KeyboardInterrupt. Read a byte at a time
    while poll says one waits (a board's stdin read blocks until its buffer is full)."""

    def __init__(self, clock):
        import select
        import sys

        import micropython

        micropython.kbd_intr(-1)
        self.clock = clock
        self._in = sys.stdin.buffer
        self._out = sys.stdout.buffer
        self._poll = select.poll()
        self._poll.register(sys.stdin, select.POLLIN)
        self._ipoll = self._poll.ipoll
        for _ in self._ipoll(0):  # the first ipoll allocates its result tuple
            pass
        self._one = bytearray(1)

    def _ready(self, timeout_ms):
        for _ in self._ipoll(timeout_ms):
            return True
        return False

    def send(self, data):
        self._out.write(data)

    def recv_into(self, buf):
        n = 0
        one = self._one
        while n < len(buf) and self._ready(0):
            if not self._in.readinto(one):
                break
            buf[n] = one[0]
            n += 1
        return n

    def any(self):
        return 1 if self._ready(0) else 0

    def wait(self, timeout_us):
        return self._ready(timeout_us // 1000 if timeout_us > 1000 else 1)


class UartPort:
    """config: {"uart": id, "baud": 1000000, "tx": pin, "rx": pin, "dir_pin": pin or null}."""

    def __init__(self, cfg, clock):
        from machine import UART, Pin

        kwargs = {"baudrate": cfg.get("baud", 1000000), "timeout": 0, "timeout_char": 0, "rxbuf": 512}
        if "tx" in cfg:
            kwargs["tx"] = Pin(cfg["tx"])
            kwargs["rx"] = Pin(cfg["rx"])
        self.uart = UART(cfg["uart"], **kwargs)
        self.clock = clock
        self.dir = Pin(cfg["dir_pin"], Pin.OUT, value=0) if cfg.get("dir_pin") is not None else None
        self.echo = cfg.get("echo", False)  # TX tied to RX: drop what we sent
        self._drop = bytearray(64)

    def send(self, data):
        if self.dir is not None:
            self.dir.value(1)
        self.uart.write(data)
        self.uart.flush()  # returns when the last stop bit is out (stm32, esp32; rp2 >= 1.22.2)
        if self.dir is not None:
            self.dir.value(0)
        if self.echo:
            left = len(data)
            while left > 0:
                n = self.uart.readinto(self._drop, min(left, 64)) or 0
                if n == 0:
                    break
                left -= n

    def recv_into(self, buf):
        return self.uart.readinto(buf) or 0

    def any(self):
        return self.uart.any()

    def wait(self, timeout_us):
        return self.clock.wait_readable(self, timeout_us)
