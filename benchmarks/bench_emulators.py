"""Servo-bus emulator figures: DynamixelSDK ping round trip over the pty (median, p99), and sync write +
sync read cycles per second, both end to end with the SDK over the pty and for the emulator alone.

    python benchmarks/bench_emulators.py
Return Delay Time 0 and 4 Mbit/s for the throughput figures (the emulator models serial time at the baud
rate set in the servos; at the default 57600 a 2-servo sync read alone takes ~5 ms of wire time).
"""

from __future__ import annotations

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


def main() -> int:
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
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
