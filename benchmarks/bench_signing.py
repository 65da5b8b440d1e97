"""fishlink signing under the MicroPython unix port: sign and verify microseconds (median of 5 x 2000) and
bytes allocated per frame, and the firmware control cycle median with signing on against off, in the same run
(3 runs of 10,000 cycles each, alternating).

    python benchmarks/bench_signing.py
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_firmware import ROOT, run  # noqa: E402


def main() -> int:
    cost = run([str(ROOT / "benchmarks" / "mp_signing.py")])
    for name in ("command", "telemetry"):
        print(f"{name} frame ({cost[f'frame_{name}_bytes']:.0f} B signed): sign {cost[f'sign_{name}_us']:.1f} us, "
              f"verify {cost[f'verify_{name}_us']:.1f} us, {cost[f'sign_{name}_bytes']:.0f} B allocated each")
    plain, keyed = [], []
    for _ in range(3):
        plain.append(run(["-m", "firmware_py.selftest_cycle", "10000"]))
        keyed.append(run(["-m", "firmware_py.selftest_cycle", "10000", "keyed"]))
    assert all(k["keyed"] == 1 for k in keyed) and all(p["keyed"] == 0 for p in plain)
    p = statistics.median(r["us_median"] for r in plain)
    k = statistics.median(r["us_median"] for r in keyed)
    pa = statistics.median(r["alloc_bytes_per_cycle"] for r in plain)
    ka = statistics.median(r["alloc_bytes_per_cycle"] for r in keyed)
    print(f"control cycle median: unsigned {p:.0f} us, signed {k:.0f} us (x{k / p:.2f}); "
          f"allocated per cycle (median): {pa:.0f} B / {ka:.0f} B")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
