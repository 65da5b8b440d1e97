"""Host-link throughput of valid commands against garbage: the firmware under the MicroPython unix port in
lockstep SIL, SIM_LINK_GARBAGE_BPS random bytes a second into its link, a host sending one PARAM_GET every
50 ms (and its heartbeat). Prints, per garbage rate, the share of requests answered, the answer latency
(sim time, median and worst) and the bytes the fish counted as discarded; deterministic (lockstep, seeded).

    python benchmarks/bench_link.py [--rates 0,25,50,100,150,200] [--requests 40]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil_sim.sil import LockstepSil  # noqa: E402


def measure(rate_kbps: float, requests: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp, LockstepSil(tmp) as sil:
        sil.run_until(1.0)
        sil.params.update([f"SIM_LINK_GARBAGE_BPS={rate_kbps * 1000}"])
        sent = {}
        for k in range(requests):
            at = 1.5 + 0.05 * k
            sent[k + 1] = at
            sil.send(sil.host_frame("PARAM_GET", token=k + 1, index=-1, name="HDG_KP"), at)
        sil.run_until(1.5 + 0.05 * requests + 1.0)
        sil.params.update(["SIM_LINK_GARBAGE_BPS=0"])  # then let a telemetry frame report the final count
        sil.run_until(1.5 + 0.05 * requests + 1.3)
        answers = {}
        for t, m in sil.timed("PARAM_VALUE"):
            if m.token in sent and m.token not in answers:
                answers[m.token] = t - sent[m.token]
        last = sil.messages("TELEMETRY")[-1]
        return {"rate_kbps": rate_kbps, "answered": len(answers) / requests,
                "latency_ms": [1000 * v for v in answers.values()], "discarded": last.link_discarded,
                "injected": sil.link_counters["garbage"], "dropped": sil.link_counters["dropped"],
                "mode": last.mode, "faults": last.fault_flags}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="0,25,50,100,150,200", help="garbage rates in kB/s")
    parser.add_argument("--requests", type=int, default=40)
    args = parser.parse_args()
    print(f"{'garbage kB/s':>12} {'answered':>9} {'latency ms (median / max)':>26} {'injected B':>11} "
          f"{'dropped at pty':>15} {'injected-dropped mod 2^16':>26} {'fish counted discarded':>23}")
    for rate in (float(r) for r in args.rates.split(",")):
        r = measure(rate, args.requests)
        lat = r["latency_ms"]
        latency = f"{statistics.median(lat):.1f} / {max(lat):.1f}" if lat else "-"
        arrived = (r["injected"] - r["dropped"]) & 0xFFFF
        print(f"{rate:12.0f} {100 * r['answered']:8.0f}% {latency:>26} {r['injected']:11d} {r['dropped']:15d} "
              f"{arrived:26d} {r['discarded']:23d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
