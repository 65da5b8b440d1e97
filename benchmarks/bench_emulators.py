"""Servo-bus emulator figures: DynamixelSDK ping round trip over the pty (median, p99), sync write + sync read
cycles per second, both end to end with the SDK over the pty and for the emulator alone, and reply lateness
(how long after its due time, Return Delay Time plus wire time, each status left: p50, p99, max) idle and beside
a CPU-bound process, with the DynamixelSDK timeouts per 10,000 reads there.

    python benchmarks/bench_emulators.py [--reads N] [--fresh-starts N]
Return Delay Time 0 and 4 Mbit/s for the throughput figures (the emulator models serial time at the baud
rate set in the servos; at the default 57600 a 2-servo sync read alone takes ~5 ms of wire time).
"""

from __future__ import annotations

import argparse
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler  # noqa: E402

from hil_sim.servo_bus import ServoBus  # noqa: E402
from host_sdk import dxl  # noqa: E402


def pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def sdk_figures(results: dict[str, float], tmp: str) -> None:
    """The emulator as a user runs it (`crankfish sim bus`, its own process), DynamixelSDK as the client."""
    link = Path(tmp) / "ttyDXL0"
    proc = subprocess.Popen([sys.executable, "-m", "host_sdk.cli", "sim", "bus", "--link", str(link)],
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 10
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        port = PortHandler(str(link))
        port.openPort()
        port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        for label, rdt, baud_code, baud in (("default_rdt500us_57600", 250, 1, 57600), ("rdt0_4mbps", 0, 6, 4_000_000)):
            for dxl_id in (1, 2):
                ph.write1ByteTxRx(port, dxl_id, 9, rdt)
                ph.write1ByteTxRx(port, dxl_id, 8, baud_code)
            port.setBaudRate(baud)
            rtts = []
            for _ in range(1000):
                t0 = time.perf_counter()
                assert ph.ping(port, 1)[1] == COMM_SUCCESS
                rtts.append((time.perf_counter() - t0) * 1e3)
            results[f"sdk_ping_rtt_ms_median_{label}"] = statistics.median(rtts)
            results[f"sdk_ping_rtt_ms_p99_{label}"] = pct(rtts, 0.99)
        sw = GroupSyncWrite(port, ph, 104, 4)
        sw.addParam(1, list(struct.pack("<i", 10)))
        sw.addParam(2, list(struct.pack("<i", -10)))
        sr = GroupSyncRead(port, ph, 128, 8)
        sr.addParam(1)
        sr.addParam(2)
        n = 3000
        t0 = time.perf_counter()
        for _ in range(n):
            sw.txPacket()
            assert sr.txRxPacket() == COMM_SUCCESS
        results["sdk_sync_write_plus_sync_read_cycles_per_s_over_pty"] = n / (time.perf_counter() - t0)
        port.closePort()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def lateness_figures(results: dict[str, float], tmp: str, reads: int = 10_000) -> None:
    """The emulator in its own process (DeviceProcess, as the tests run it), DynamixelSDK reading Present
    Position: reply lateness from the emulator's own record, and the reads that timed out, idle and with a
    CPU-bound process beside it."""
    from hil_sim.server import DeviceProcess

    for label, hog in (("idle", False), ("cpu_hog", True)):
        burner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
        try:
            with DeviceProcess("bus", Path(tmp) / f"ttyLAT{label}", ids=(1, 2)) as bus:
                port = PortHandler(bus.path)
                port.openPort()
                port.setBaudRate(57600)
                ph = PacketHandler(2.0)
                timeouts = 0
                for _ in range(reads):
                    if ph.read4ByteTxRx(port, 1, 132)[1] != COMM_SUCCESS:
                        timeouts += 1
                port.closePort()
                late_ms = sorted(x * 1e3 for x in bus.get("replies.lateness_s"))
        finally:
            if burner is not None:
                burner.kill()
                burner.wait(timeout=10)
        results[f"reply_lateness_ms_p50_{label}"] = pct(late_ms, 0.50)
        results[f"reply_lateness_ms_p99_{label}"] = pct(late_ms, 0.99)
        results[f"reply_lateness_ms_max_{label}"] = late_ms[-1]
        results[f"sdk_timeouts_per_10000_reads_{label}"] = timeouts * 10_000 / reads


def fresh_start_figures(results: dict[str, float], tmp: str, starts: int) -> None:
    """What a test suite does: a fresh emulator process, DynamixelSDK at 1 Mbit/s writing an item and reading it
    back, beside a CPU-bound process; the transactions that failed (a reply the client never saw in its 34 ms)."""
    from hil_sim.server import DeviceProcess

    cases = [(65, 1, 1), (84, 2, 800), (112, 4, 1000), (9, 1, 0)]
    failed = 0
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        for k in range(starts):
            address, size, value = cases[k % len(cases)]
            with DeviceProcess("bus", Path(tmp) / f"ttyFRESH{k}", ids=(1, 2), baud_code=3) as bus:
                port = PortHandler(bus.path)
                port.openPort()
                port.setBaudRate(1_000_000)
                ph = PacketHandler(2.0)
                write = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[size]
                read = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[size]
                failed += write(port, 2, address, value) != (COMM_SUCCESS, 0)
                failed += read(port, 2, address) != (value, COMM_SUCCESS, 0)
                port.closePort()
    finally:
        burner.kill()
        burner.wait(timeout=10)
    results["fresh_emulators"] = starts
    results["fresh_emulator_failed_transactions_per_1000_cpu_hog"] = failed * 1000 / (2 * starts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reads", type=int, default=10_000, help="reads per lateness run (idle, CPU-bound)")
    parser.add_argument("--fresh-starts", type=int, default=0,
                        help="also start this many fresh emulators beside a CPU-bound process (~2 s each)")
    args = parser.parse_args()
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        lateness_figures(results, tmp, reads=args.reads)
        if args.fresh_starts:
            fresh_start_figures(results, tmp, args.fresh_starts)
        sdk_figures(results, tmp)
    # the emulator alone: decode, dispatch, control table, replies (no pty, no SDK)
    bus = ServoBus((1, 2))
    for servo in bus.servos:
        servo.table.set("RETURN_DELAY_TIME", 0)
    write = dxl.encode_sync_write(104, 4, {1: 10, 2: -10})
    read = dxl.encode_sync_read(128, 8, [1, 2])
    runs = []
    for _ in range(5):
        n = 5000
        t0 = time.perf_counter()
        for k in range(n):
            now = k * 1e-3
            bus.feed(write, now)
            bus.feed(read, now)
            bus.poll(now + 1.0)
        runs.append(n / (time.perf_counter() - t0))
    results["emulator_alone_sync_write_plus_sync_read_cycles_per_s"] = statistics.median(runs)
    width = max(map(len, results))
    for key, value in results.items():
        print(f"{key:<{width}}  {value:12.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
