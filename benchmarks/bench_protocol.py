"""Protocol codec speed: ours against DynamixelSDK 4.1.0 in the same process, fishlink decode rate on the
host against pymavlink's on a MAVLink 2 message of about the same size (pip install '.[bench]'), and µs per
operation under the MicroPython unix port. Prints figures; not a pass/fail test.

    python benchmarks/bench_protocol.py [--json FILE]

Each figure is the median of 7 repeats (the machine is shared and noisy); ratios compare runs made
moments apart in the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import subprocess
import sys
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler  # noqa: E402

from firmware_py.dxl2_full import FullEncoder, FullReceiver  # noqa: E402
from host_sdk import dxl, fishlink  # noqa: E402
from tests.helpers import MemoryPort  # noqa: E402

REPEATS = 7


def per_call_us(fn, number: int) -> float:
    runs = timeit.repeat(fn, number=number, repeat=REPEATS)
    return statistics.median(runs) / number * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args()
    results: dict[str, float] = {}
    ph = PacketHandler(2.0)
    goals = {1: 100, 2: -100}

    # -- 2-servo sync write, build ----------------------------------------------------------------
    port = MemoryPort()
    port.writePort = len  # swallow writes without recording them: the SDK pays nothing extra
    sw = GroupSyncWrite(port, ph, 104, 4)
    sw.addParam(1, list(struct.pack("<i", 100)))
    sw.addParam(2, list(struct.pack("<i", -100)))
    d1, d2 = list(struct.pack("<i", 100)), list(struct.pack("<i", -100))

    def sdk_sync_write():
        sw.changeParam(1, d1)
        sw.changeParam(2, d2)
        sw.txPacket()

    enc = FullEncoder()
    ids, values = bytearray((1, 2)), [100, -100]
    results["sync_write_build_us_sdk"] = per_call_us(sdk_sync_write, 20000)
    results["sync_write_build_us_host"] = per_call_us(lambda: dxl.encode_sync_write(104, 4, goals), 20000)
    results["sync_write_build_us_firmware_cpython"] = per_call_us(lambda: enc.sync_write(104, 4, ids, values, 2), 20000)

    # -- sync read reply (2 statuses), parse to values ----------------------------------------------
    reply = dxl.encode_status(1, 0, struct.pack("<ii", 100, 2048)) + dxl.encode_status(
        2, 0, struct.pack("<ii", -100, 4095)
    )
    rport = MemoryPort()
    sr = GroupSyncRead(rport, ph, 128, 8)
    sr.addParam(1)
    sr.addParam(2)

    def sdk_parse():
        rport.rx[:] = reply
        sr.rxPacket()
        return sr.getData(1, 132, 4), sr.getData(2, 132, 4)

    stream = dxl.stream_decoder()

    def host_parse():
        a, b = stream.feed(reply)
        return int.from_bytes(a.params[4:8], "little", signed=True), int.from_bytes(
            b.params[4:8], "little", signed=True
        )

    def host_parse_direct():
        n1 = 7 + (reply[5] | reply[6] << 8)
        a, b = dxl.decode_packet(reply[:n1]), dxl.decode_packet(reply[n1:])
        return int.from_bytes(a.params[4:8], "little", signed=True), int.from_bytes(
            b.params[4:8], "little", signed=True
        )

    rx = FullReceiver()

    def firmware_parse():
        rx.feed(reply)
        rx.poll_packet()
        a = rx.param_i32(4)
        rx.poll_packet()
        return a, rx.param_i32(4)

    assert sdk_parse() == (2048, 4095) and host_parse() == (2048, 4095) == firmware_parse() == host_parse_direct()
    results["sync_read_parse_us_sdk"] = per_call_us(sdk_parse, 5000)
    results["sync_read_parse_us_host_stream"] = per_call_us(host_parse, 5000)
    results["sync_read_parse_us_host_decode_packet"] = per_call_us(host_parse_direct, 5000)
    results["sync_read_parse_us_firmware_cpython"] = per_call_us(firmware_parse, 5000)

    sdk_cycle = results["sync_write_build_us_sdk"] + results["sync_read_parse_us_sdk"]
    for who, build, parse in [
        ("host", "sync_write_build_us_host", "sync_read_parse_us_host_stream"),
        ("firmware_cpython", "sync_write_build_us_firmware_cpython", "sync_read_parse_us_firmware_cpython"),
    ]:
        results[f"speedup_vs_sdk_build_plus_parse_{who}"] = sdk_cycle / (results[build] + results[parse])
    results["speedup_vs_sdk_sync_write_build_host"] = (
        results["sync_write_build_us_sdk"] / results["sync_write_build_us_host"]
    )
    results["speedup_vs_sdk_sync_read_parse_host"] = (
        results["sync_read_parse_us_sdk"] / results["sync_read_parse_us_host_stream"]
    )

    # -- declarative construct path, for reference ---------------------------------------------------
    items = [{"id": 1, "data": struct.pack("<i", 100)}, {"id": 2, "data": struct.pack("<i", -100)}]
    results["sync_write_build_us_host_construct"] = per_call_us(
        lambda: dxl.build_instruction("SYNC_WRITE", 254, address=104, length=4, items=items), 2000
    )

    # -- fishlink telemetry decode on the host --------------------------------------------------------
    frame = fishlink.encode("TELEMETRY", seq=1, time_ms=1234, mode="HEADING", theta1_mrad=-100, voltage_mv=11900)
    burst = frame * 1000
    t = statistics.median(timeit.repeat(lambda: fishlink.LinkStream().feed(burst), number=1, repeat=REPEATS))
    results["fishlink_telemetry_decode_frames_per_s"] = 1000 / t
    results["fishlink_telemetry_frame_bytes"] = len(frame)

    # -- pymavlink, the peer: a MAVLink 2 message of about the same size, decoded from the same kind of burst ---
    try:
        from pymavlink.dialects.v20 import common as mavlink2
    except ImportError:  # pip install '.[bench]'
        print("pymavlink not installed (pip install '.[bench]'): no MAVLink comparison", file=sys.stderr)
    else:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        msg = mav.highres_imu_encode(123456789, 1.5, -2.5, 9.81, 0.1, -0.2, 0.3, 0.4, -0.5, 0.6, 1013.25, 1.5,
                                     120.5, 21.5, 0x1FFF, 1)
        mav_frame = msg.pack(mav)
        mav_burst = mav_frame * 1000
        assert len(mavlink2.MAVLink(None).parse_buffer(mav_burst)) == 1000
        t = statistics.median(timeit.repeat(lambda: mavlink2.MAVLink(None).parse_buffer(mav_burst), number=1,
                                            repeat=REPEATS))
        results["pymavlink_highres_imu_decode_frames_per_s"] = 1000 / t
        results["pymavlink_highres_imu_frame_bytes"] = len(mav_frame)
        results["speedup_vs_pymavlink_decode_per_frame"] = (
            results["fishlink_telemetry_decode_frames_per_s"] / results["pymavlink_highres_imu_decode_frames_per_s"]
        )
        # the same ratio from pairs timed back to back (best of 5 bursts each, 7 pairs): a load that comes and goes
        # on a shared machine then falls on both sides of each pair
        pairs = []
        for _ in range(REPEATS):
            ours = min(timeit.repeat(lambda: fishlink.LinkStream().feed(burst), number=1, repeat=5))
            peer = min(timeit.repeat(lambda: mavlink2.MAVLink(None).parse_buffer(mav_burst), number=1, repeat=5))
            pairs.append(peer / ours)
        results["speedup_vs_pymavlink_decode_per_frame_paired"] = statistics.median(pairs)

    # -- MicroPython unix port -----------------------------------------------------------------------
    exe = Path(sys.executable).parent / "micropython"
    proc = subprocess.run(
        [str(exe if exe.exists() else "micropython"), str(ROOT / "benchmarks" / "mp_bench.py")],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, MICROPYPATH=str(ROOT)),
    )
    if proc.returncode != 0:
        print(proc.stderr, file=sys.stderr)
        return 1
    for line in proc.stdout.split("\n"):
        if line.strip():
            key, value = line.split()
            results[f"micropython_{key}"] = float(value)

    width = max(len(k) for k in results)
    for key, value in results.items():
        print(f"{key:<{width}}  {value:12.2f}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
