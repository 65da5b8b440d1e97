"""Campaign throughput: cases per minute on 1 and on 2 local worker processes, same cases, same run (and on a
Dask LocalCluster of 2 workers), with the ratio.

    python benchmarks/bench_campaign.py [CASES_PER_FAULT]
The cases: two 3-second scenarios x seeds x three fault strengths (tests/test_campaign.py's campaign).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import host_sdk  # noqa: E402
from hil_sim import campaign as cp  # noqa: E402


def write_campaign(folder: Path, seeds: int) -> Path:
    for name, step in (("swim-3s", {"command": "SWIM", "freq_hz": 1.0}),
                       ("turn-3s", {"command": "TURN", "freq_hz": 1.0, "theta2_rad": -1.0})):
        (folder / f"{name}.json").write_text(json.dumps({
            "name": name, "kind": "fault", "duration_s": 3.0, "freq_hz": 1.0, "steps": [{"at_s": 0.5, **step}],
            "expect": {"keeps_swimming": True}}))
    path = folder / "bench.json"
    path.write_text(json.dumps({"scenarios": ["swim-3s.json", "turn-3s.json"], "seeds": list(range(seeds)),
                                "faults": [[], ["SIM_DXL_DROP=0.1"], ["SIM_DXL_DROP=1"]]}))
    return path


def main() -> int:
    seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 4
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = write_campaign(Path(tmp), seeds)
        for label, kwargs in (("1 worker", {"workers": 1}), ("2 workers", {"workers": 2})):
            t0 = time.monotonic()
            summary = cp.run_campaign(path, Path(tmp) / label, host_sdk.Fish, **kwargs)
            rates[label] = summary["ran"] / (time.monotonic() - t0) * 60
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            t0 = time.monotonic()
            summary = cp.run_campaign(path, Path(tmp) / "dask", host_sdk.Fish, scheduler=cluster.scheduler_address)
            rates["dask LocalCluster, 2 workers"] = summary["ran"] / (time.monotonic() - t0) * 60
    for label, rate in rates.items():
        print(f"{label:<30} {rate:8.1f} cases/min")
    print(f"{'2 workers / 1 worker':<30} {rates['2 workers'] / rates['1 worker']:8.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
