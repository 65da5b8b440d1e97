"""Memory of a long simulated fish: the SIL with the bounds `crankfish sim serve` uses (60 s of ground truth,
10,000 frames), swimming for an hour of sim time in lockstep (the same plant, emulators and bookkeeping as in
real time, only faster). Prints this process's resident memory and what the SIL holds every tenth of the run:
flat once the ring is full.

    python benchmarks/bench_memory.py [--sim-s 3600]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil_sim.sil import LockstepSil  # noqa: E402
from host_sdk.cli.sim_cmds import SERVE_HISTORY_S, SERVE_MAX_MESSAGES  # noqa: E402


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-s", type=float, default=3600.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, LockstepSil(tmp, history_s=SERVE_HISTORY_S,
                                                           max_messages=SERVE_MAX_MESSAGES) as sil:
        sil.run_until(1.0)
        sil.command("SWIM", token=1, freq_mhz=1000)
        wall0 = time.monotonic()
        print(f"{'sim s':>7} {'wall s':>7} {'RSS MiB':>8} {'truth rows':>11} {'frames held':>12} {'frames seen':>12}")
        for k in range(1, 11):
            t = args.sim_s * k / 10
            sil.run_until(t, timeout_s=3600)
            rows = len(sil.plant.history) // len(sil.plant.COLUMNS)
            print(f"{t:7.0f} {time.monotonic() - wall0:7.1f} {rss_mib():8.1f} {rows:11d} {len(sil.received):12d} "
                  f"{sil.received_count:12d}", flush=True)
        last = sil.messages("TELEMETRY")[-1]
        print(f"end: mode {last.mode}, faults {last.fault_flags}, frames lost {sil.stream.lost_frames}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
