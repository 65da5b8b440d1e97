"""The fault matrix (ArduPilot's autotest is the model): every case a scenario file with an `expect` block
(hil_sim/scenarios/matrix/), run through the whole stack in lockstep, judged, tabulated. Cases run in parallel
worker processes (each starts its own firmware); results come back in case order.

    rows = run_matrix(matrix_paths(), host_sdk.Fish, workers=2)
    [{"name", "passed", "expected", "observed", "seconds", "wall_s"}, ...]

`client` makes the host's side of each run from its link (host_sdk.Fish: the cases drive the fish with the
SDK's calls); it must pickle (a class or a module-level function), as the cases run in worker processes.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from hil_sim import scenario
from hil_sim.campaign import worker_init


def run_case(path: str | Path, client: Callable[..., Any], runtime: str = "micropython", seed: int = 0) -> dict:
    """One case: its verdict and what was seen (seconds: from the fault to the expected mode, if any)."""
    spec = scenario.load(path)
    with tempfile.TemporaryDirectory(prefix="crankfish-case-") as tmp:
        result = scenario.run(spec, Path(tmp) / spec["name"], runtime=runtime, seed=seed, client=client)
    m = result.metrics
    verdict = m.get("expect", {})
    return {"name": spec["name"], "doc": spec.get("doc", ""), "passed": bool(m.get("passed", False)),
            "expected": verdict.get("expected", "(no expect block)"), "observed": verdict.get("observed", ""),
            "seconds": verdict.get("seconds_to_mode"), "wall_s": round(m["wall_time_s"], 2),
            "sim_s": m["sim_time_s"]}


def run_matrix(paths: Sequence[str | Path], client: Callable[..., Any], workers: int | None = None,
               runtime: str = "micropython", seed: int = 0,
               progress: Callable[[dict], None] | None = None) -> list[dict]:
    """Every case, `workers` at a time (default: the machine's cores); rows in the order of `paths`."""
    workers = workers or os.cpu_count() or 1
    paths = [str(p) for p in paths]
    if workers == 1:
        rows = []
        for p in paths:
            rows.append(run_case(p, client, runtime, seed))
            if progress:
                progress(rows[-1])
        return rows
    rows: dict[str, dict] = {}
    with ProcessPoolExecutor(max_workers=workers, initializer=worker_init) as pool:
        futures = {pool.submit(run_case, p, client, runtime, seed): p for p in paths}
        for future in as_completed(futures):
            row = future.result()
            rows[futures[future]] = row
            if progress:
                progress(row)
    return [rows[p] for p in paths]


def table(rows: Sequence[dict]) -> list[str]:
    """The matrix as text lines: fault -> expected -> observed -> seconds -> pass."""
    width = max([len(r["name"]) for r in rows] + [5])
    lines = [f"{'fault':<{width}}  {'expected':<34}  {'observed':<52}  {'s':>5}  pass"]
    for r in rows:
        seconds = f"{r['seconds']:.2f}" if isinstance(r.get("seconds"), float) and r["seconds"] == r["seconds"] else "-"
        lines.append(f"{r['name']:<{width}}  {r['expected']:<34}  {r['observed']:<52}  {seconds:>5}  "
                     f"{'yes' if r['passed'] else 'NO'}")
    passed = sum(1 for r in rows if r["passed"])
    lines.append(f"{passed} of {len(rows)} cases passed")
    return lines
