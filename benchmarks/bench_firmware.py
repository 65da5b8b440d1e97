"""Firmware control cycle under the MicroPython unix port: CPU time per cycle (median, p99 over 10,000
cycles, median of 3 runs), bytes allocated per cycle, heap growth, and the budget this means on a
STM32H7 and an RP2040 from a pystone-style ratio measured in the same run.

    python benchmarks/bench_firmware.py

Board pystone rates (the real pystone): H743 at 400 MHz ~6,500/s, RP2040 at 125 MHz ~1,200/s
(reference/micropython.md §5, from published timings). The ratio unix/board is applied to the cycle time.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BOARDS = {"STM32H743 @ 400 MHz": 6500, "RP2040 @ 125 MHz": 1200}


def micropython() -> str:
    exe = Path(sys.executable).parent / "micropython"
    return str(exe) if exe.exists() else "micropython"


def run(args: list[str]) -> dict[str, float]:
    env = dict(os.environ, MICROPYPATH=str(ROOT))
    out = subprocess.run([micropython(), "-X", "heapsize=512K", *args], capture_output=True, text=True, env=env,
                         timeout=600, check=True).stdout
    values = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 2:
            try:
                values[parts[0]] = float(parts[1])
            except ValueError:
                pass
    return values


def main() -> int:
    cycles = [run(["-m", "firmware_py.selftest_cycle", "10000"]) for _ in range(3)]
    stones = run([str(ROOT / "benchmarks" / "mp_pystone.py")])["pystones_per_s"]
    median = statistics.median(c["us_median"] for c in cycles)
    p99 = statistics.median(c["us_p99"] for c in cycles)
    print(f"control cycle on the unix port: median {median:.0f} us, p99 {p99:.0f} us (runs: "
          f"{', '.join(str(int(c['us_median'])) for c in cycles)}); target median <= 100 us")
    first = cycles[0]
    print(f"allocated per cycle: {first['alloc_bytes_per_cycle']:.0f} B (max {first['alloc_bytes_per_cycle_max']:.0f}"
          f" B); heap growth over 10,000 cycles: {cycles[0]['heap_growth_bytes']:.0f} B; heap in use "
          f"{cycles[0]['heap_in_use_bytes'] / 1024:.0f} KiB")
    print(f"pystone-style rate on this machine, same run: {stones:.0f}/s")
    for board, rate in BOARDS.items():
        ratio = stones / rate
        print(f"  {board}: x{ratio:.0f} slower -> median {median * ratio / 1000:.1f} ms, "
              f"p99 {p99 * ratio / 1000:.1f} ms per cycle ({100 * median * ratio / 10000:.0f} % of a 100 Hz period)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
