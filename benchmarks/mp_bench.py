"""MicroPython unix port: µs per codec operation (median of 7 runs of 2000). Run with MICROPYPATH set to the
checkout: `MICROPYPATH=. micropython benchmarks/mp_bench.py`."""

import time

from firmware_py.dxl2_full import FullEncoder, FullReceiver
from firmware_py.fishlink import LinkEncoder, LinkReceiver
from firmware_py.gen.fishlink_msgs import Command, Telemetry

N = 2000


def median(values):
    values = sorted(values)
    return values[len(values) // 2]


def bench(name, fn, arg):
    runs = []
    for _ in range(7):
        t0 = time.ticks_us()
        fn(arg, N)
        runs.append(time.ticks_diff(time.ticks_us(), t0) / N)
    print(name, "%.2f" % median(runs))


def sync_write(rig, n):
    enc = rig[0]
    ids = rig[1]
    goals = rig[2]
    for _ in range(n):
        enc.sync_write(104, 4, ids, goals, 2)


def status_decode(rig, n):
    rx = rig[3]
    reply = rig[4]
    for _ in range(n):
        rx.feed(reply)
        rx.poll_packet()
        rx.param_i32(4)
        rx.poll_packet()
        rx.param_i32(4)


def telemetry_encode(rig, n):
    link = rig[5]
    tel = rig[6]
    for _ in range(n):
        link.encode(tel)


def command_decode(rig, n):
    lrx = rig[7]
    frame = rig[8]
    cmd = rig[9]
    for _ in range(n):
        lrx.feed(frame)
        lrx.poll_message()
        lrx.decode_into(cmd)


def main():
    enc = FullEncoder()
    status = FullEncoder()
    n1 = status.status(1, 0, b"\x64\x00\x00\x00\x00\x08\x00\x00", 8)
    reply = bytes(status.buf[:n1])
    n2 = status.status(2, 0, b"\x9c\xff\xff\xff\x00\xf0\xff\xff", 8)
    reply += bytes(status.buf[:n2])
    link = LinkEncoder(from_fish=True)  # the fish's telemetry
    cmd = Command()
    cmd.command = 2
    cmd.freq_mhz = 1000
    frame = bytes(LinkEncoder(from_fish=False).encode(cmd))  # a command from the host
    rig = [
        enc,
        bytearray((1, 2)),
        [100, -100],
        FullReceiver(),
        reply,
        link,
        Telemetry(),
        LinkReceiver(from_fish=False),
        frame,
        Command(),
    ]
    bench("us_sync_write_encode_2_servos", sync_write, rig)
    bench("us_sync_read_reply_decode_2_statuses", status_decode, rig)
    bench("us_fishlink_telemetry_encode", telemetry_encode, rig)
    bench("us_fishlink_command_decode", command_decode, rig)


main()
