"""Firmware control cycle under the MicroPython unix port: CPU time per cycle (median, p99 over 10,000
cycles, median of 3 runs), bytes allocated per cycle, heap peak, and what this means on an STM32H7, an ESP32 and
an RP2040 by the pystone ratio measured in the same run, and the same projection from callgrind's instruction
counts of a cycle and of a pystone, which the machine's load does not move, with callgrind's cache and branch
model of both, which says why the two projections differ (method and error bars: hil_sim/firmware_bench.py).

    python benchmarks/bench_firmware.py          # the same as `crankfish bench firmware`
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil_sim import firmware_bench  # noqa: E402


def main() -> int:
    figures = firmware_bench.measure()
    counts = firmware_bench.measure_instructions()  # None without valgrind
    if counts is not None:
        firmware_bench.project_instructions(counts, figures)
        figures["cache_model"] = firmware_bench.cache_model()
    for line in firmware_bench.table(figures):
        print(line)
    if counts is None:
        print("by instruction count: valgrind is not installed (the projection from timings above stands alone)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
