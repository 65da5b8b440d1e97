"""The servo emulator's request path a control cycle: the firmware's cyclic traffic (its sync read of the state and
its goal write) recorded from a lockstep swim, then fed to a ServoBus with its physics as the SIL feeds it, cycle
after cycle, in this process. Prints µs per cycle (median of 7 repeats) and, where valgrind is installed, the
instructions per cycle (callgrind: the difference of two replays of different lengths, the same count on every
run, whatever else the machine is doing), with a digest of the replies (a change to the emulator that alters them
shows). The SIL's Python side spends most of its time here (bench_sil.py's "servo requests" part).

    python benchmarks/bench_request_path.py
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

RECORD_UNTIL_S = 3.1  # boot, the SWIM command at 1.5 s, then swimming
SWIM_FROM_S = 3.0  # the cyclic packets are taken from here on


def record() -> list[tuple[str, float]]:
    """Every input the servo bus got in a lockstep swim to RECORD_UNTIL_S: (hex bytes, sim time)."""
    from hil_sim.servo_bus import ServoBus
    from hil_sim.sil import LockstepSil

    chunks: list[tuple[str, float]] = []
    feed = ServoBus.feed

    def recording(self, data, now):
        chunks.append((bytes(data).hex(), now))
        return feed(self, data, now)

    ServoBus.feed = recording
    try:
        with tempfile.TemporaryDirectory() as tmp, LockstepSil(tmp) as sil:
            sil.run_until(1.5)
            sil.command("SWIM", token=1, freq_mhz=1000)
            sil.run_until(RECORD_UNTIL_S)
    finally:
        ServoBus.feed = feed
    return chunks


def replayer(chunks: list[tuple[str, float]]):
    """A bus + plant as LockstepSil builds them, booted by the recorded boot traffic; returns run(cycles) -> the
    replies' digest, which feeds the two cyclic packets `cycles` times, 10 ms apart, the physics moved between."""
    from hil_sim.bno055 import EmulatedBno055
    from hil_sim.params import SimParams
    from hil_sim.plant.swimmer import FishPlant
    from hil_sim.servo_bus import ServoBus
    from hil_sim.sil import _shared_tables

    params = SimParams()
    bus = ServoBus([1, 2], params)
    for servo in bus.servos:
        servo.table.set("BAUD_RATE", 3)
    plant = FishPlant(bus.servos, tables=_shared_tables())
    plant.imu = EmulatedBno055(params)
    bus.physics = plant
    plant.warm_up()
    now = 0.0
    for data, now in ((bytes.fromhex(d), t) for d, t in chunks if t < SWIM_FROM_S):
        bus.advance(now)
        bus.feed(data, now)
        bus.poll(now + 0.01)
    cyclic = [bytes.fromhex(d) for d, t in chunks if t >= SWIM_FROM_S][:2]
    if len(cyclic) != 2:
        raise RuntimeError(f"recorded {len(cyclic)} cyclic packets after {SWIM_FROM_S} s, not 2")
    clock = [now]

    def run(cycles: int) -> str:
        digest = hashlib.sha256()
        t = clock[0]
        for _ in range(cycles):
            t += 0.01
            bus.advance(t)
            bus.feed(cyclic[0], t)
            bus.advance(t + 0.001)
            bus.feed(cyclic[1], t + 0.001)
            digest.update(bus.poll(t + 0.005))
        clock[0] = t
        return digest.hexdigest()[:16]

    return run


def instructions_per_cycle(path: Path, short: int = 200, long: int = 1200) -> float | None:
    """Callgrind's count of a replay of `long` cycles less one of `short`, per cycle; None without valgrind."""
    from hil_sim.firmware_bench import callgrind_total

    if shutil.which("valgrind") is None:
        return None
    totals = []
    # a first replay of one cycle, not counted: numba keys its cache on the CPU, which valgrind presents as another,
    # so the first run under valgrind after a change compiles the plant (a count of -18M a cycle came of that)
    for cycles in (1, short, long):
        out = path.with_suffix(f".{cycles}.cg")
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, __file__,
                        "--replay", str(path), str(cycles)], check=True, capture_output=True, timeout=900,
                       env=dict(os.environ, PYTHONHASHSEED="0"))  # its hash seed fixed: the same count every run
        totals.append(callgrind_total(out))
    return (totals[2] - totals[1]) / (long - short)


def main() -> int:
    if len(sys.argv) == 4 and sys.argv[1] == "--replay":
        print(replayer(json.loads(Path(sys.argv[2]).read_text()))(int(sys.argv[3])))
        return 0
    chunks = record()
    run = replayer(chunks)
    run(100)  # warm up
    per_cycle_us = []
    for _ in range(7):
        start = time.perf_counter()
        digest = run(500)
        per_cycle_us.append((time.perf_counter() - start) / 500 * 1e6)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "chunks.json"
        path.write_text(json.dumps(chunks))
        counted = instructions_per_cycle(path)
    print(f"servo emulator request path, a control cycle (sync read + goal write + physics): "
          f"{statistics.median(per_cycle_us):.1f} us (median of 7 x 500 cycles; last replies {digest})")
    if counted is not None:
        print(f"instructions a cycle (callgrind): {counted / 1000:.1f}k")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
