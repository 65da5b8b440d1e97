"""Plant alone (swimmer + both servo models, 1 ms steps): real-time factor, median of 5 runs of 11 s.

    python benchmarks/bench_plant.py
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil_sim.plant import calibrate  # noqa: E402
from hil_sim.plant.swimmer import SwimmerParams, SwimmerTables  # noqa: E402


def main() -> int:
    t0 = time.perf_counter()
    tables = SwimmerTables(SwimmerParams())
    print(f"table build (once per process)      {time.perf_counter() - t0:8.3f} s")
    for record in (True, False):
        factors = []
        cpu_factors = []
        for _ in range(5):
            plant, bus = calibrate.make_plant(tables=tables)
            plant.record = record
            calibrate.command(bus, "symmetric", 1.0)
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(11000):
                plant.step(0.001)
            factors.append(11.0 / (time.perf_counter() - t0))
            cpu_factors.append(11.0 / (time.process_time() - c0))
        label = "with ground truth recorded" if record else "without recording"
        med = statistics.median(factors)
        print(f"real-time factor, {label:<26} {med:8.1f} x wall, {statistics.median(cpu_factors):.1f} x CPU time "
              f"({1000 / med:.1f} us per 1 ms step; wall runs {', '.join(f'{f:.1f}' for f in factors)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
