"""Run the firmware's encode/decode paths and the heading controller under micropython.heap_lock(): any
allocation raises.

    micropython -m firmware_py.selftest_heap
Prints 'heap_lock: N operations, 0 allocations' on success; a MemoryError fails it (exit 1).
"""

import sys

import micropython

from firmware_py.control import HeadingController
from firmware_py.dxl2 import i32
from firmware_py.dxl2_full import FullEncoder, FullReceiver
from firmware_py.fishlink import LinkEncoder, LinkReceiver, set_text
from firmware_py.gen.dxl_consts import ADDR_GOAL_VELOCITY, ADDR_PRESENT_LOAD, ADDR_PRESENT_VELOCITY
from firmware_py.gen.fishlink_msgs import Command, HeadingSample, StatusText, Telemetry
from firmware_py.params import ParamTable
from firmware_py.units import wrap_mrad


class _Port:
    """Serves bytes to fill() the way a UART driver does (recv_into a buffer)."""

    def __init__(self):
        self.data = bytearray(64)
        self.n = 0

    def load(self, frame):
        n = len(frame)
        for i in range(n):
            self.data[i] = frame[i]
        self.n = n

    def recv_into(self, buf):
        n = self.n if self.n < len(buf) else len(buf)
        for i in range(n):
            buf[i] = self.data[i]
        self.n = 0
        return n


class _Clock:
    """ticks_diff as a board's clock has it (30-bit ticks)."""

    def ticks_diff(self, a, b):
        return ((a - b + (1 << 29)) & ((1 << 30) - 1)) - (1 << 29)


class Rig:
    """Every buffer and object the checks use, made before the heap is locked."""

    def __init__(self):
        self.enc = FullEncoder()
        for n in range(64):  # the views the checks ask for (each is made at its first use)
            self.enc.view(n)
        self.status_enc = FullEncoder()
        self.rx = FullReceiver()
        self.ids = bytearray((1, 2))
        self.goals = [100, -100]
        self.addrs = [ADDR_PRESENT_VELOCITY, ADDR_PRESENT_LOAD]
        self.lens = [4, 2]
        self.data = bytearray(b"\xff\xff\xfd\xff\xff\xff")  # needs stuffing
        # the xc430_fast_sync_read_reply vector: ID 1 velocity +100, ID 2 velocity -100
        self.fast = bytes.fromhex("fffffd00fe19005500016400000000080000970400029cffffff00f0ffff1b80")
        self.fast_lens = [8, 8]
        self.garbage = bytearray(b"\x00\xff\xff\xfd\x00\x01\x30\x00\x55\x13\x37")
        self.link = LinkEncoder(from_fish=True)
        self.host = LinkEncoder(from_fish=False)
        self.link_rx = LinkReceiver(from_fish=False)
        self.false_header = bytes((0xA5, 0x5A, 24, 0, 0, 4))  # PARAM_SET's header, then silence
        self.port = _Port()
        self.tel = Telemetry()
        self.cmd = Command()
        self.cmd_in = Command()
        self.sample = HeadingSample()
        self.text = StatusText()
        set_text(self.text.text, "failsafe: link lost")
        self.cmd.token = 7
        self.cmd.command = 2
        self.cmd.freq_mhz = 1000
        self.controller = HeadingController(ParamTable(None))  # the paper's P law (HDG_KI = 0)
        self.clock = _Clock()
        self.ops = 0


def run(rig, rounds):
    enc = rig.enc
    rx = rig.rx
    total = 0
    for k in range(rounds):
        # DYNAMIXEL instructions
        n = enc.sync_write(ADDR_GOAL_VELOCITY, 4, rig.ids, rig.goals, 2)
        n += enc.sync_read(ADDR_PRESENT_VELOCITY, 8, rig.ids, 2)
        n += enc.fast_sync_read(ADDR_PRESENT_VELOCITY, 8, rig.ids, 2)
        n += enc.bulk_read(rig.ids, rig.addrs, rig.lens, 2)
        n += enc.write(1, 64, 1, 1)
        n += enc.read(1, 146, 1)
        n += enc.ping(254)
        view = enc.view(n & 63)
        # a stuffed status, fed one byte at a time
        m = rig.status_enc.status(1, 0, rig.data, 6)
        buf = rig.status_enc.buf
        got = 0
        for i in range(m):
            rx.feed(buf, 1, i)
            got += rx.poll_packet()
        if got == 0 or rx.param_i16(0) != -1:
            raise SystemExit("status decode failed")
        # garbage, then a fast sync read reply
        rx.feed(rig.garbage)
        rx.poll_packet(True)
        rx.feed(rig.fast)
        if rx.poll_packet() == 0 or not rx.fast_blocks_ok(rig.fast_lens, 2):
            raise SystemExit("fast reply decode failed")
        off = rx.fast_block(1, 8)
        if i32(rx.packet, off) != -100:
            raise SystemExit("fast reply data wrong")
        # fishlink
        rig.tel.cycle_lo = k
        rig.tel.theta1_mrad = -k
        frame = rig.link.encode(rig.tel)
        rig.link_rx.feed(frame)  # our own frame echoed back: dropped as foreign
        if rig.link_rx.poll_message() != -1:
            raise SystemExit("echo taken as a host frame")
        rig.link.encode(rig.sample)
        rig.link.encode(rig.text)
        cmd_frame = rig.host.encode(rig.cmd)
        rig.link_rx.feed(rig.false_header)  # a false header of a longer frame must not hold it back
        rig.port.load(cmd_frame)
        rig.link_rx.fill(rig.port)
        if rig.link_rx.poll_message() != 1:
            raise SystemExit("command decode failed")
        rig.link_rx.decode_into(rig.cmd_in)
        # a heading sample through the controller: a heading of many turns, the target 500 mrad ahead
        psi = k * 6283 - 2000000
        q8 = rig.controller.on_sample(wrap_mrad(psi + 500), psi, k * 1000000, rig.clock)
        if q8 <= 0 or rig.controller.error_mrad != 500:
            raise SystemExit("heading controller wrong")
        total += len(view) + len(frame) + rig.cmd_in.freq_mhz
    return total


def main():
    rig = Rig()
    run(rig, 2)  # warm up: first calls may allocate caches (e.g. method lookups)
    micropython.heap_lock()
    try:
        run(rig, 200)
    except MemoryError:
        micropython.heap_unlock()
        print("heap_lock: allocation in the framing or the heading controller path")
        raise
    micropython.heap_unlock()
    print("heap_lock: 200 rounds of 20 codec operations and a heading sample, 0 allocations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
