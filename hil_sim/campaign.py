"""SIL campaigns: a matrix of cases (scenarios x seeds x SIM faults x firmware params x plant files) run in
parallel, on local worker processes or on a Dask distributed cluster (`dask scheduler` / `dask worker`, the
firmware and plant shipped as the installed package). Each case's result is a file under OUT/cases/ named by a
hash of the case (its inputs and the scenario's own content), so a rerun skips finished cases and a killed
campaign resumes where it stopped.

Campaign file (JSON; every key a list, the cases are their product; paths relative to the file):
    {"scenarios": ["forward", "../matrix/link-loss.json"], "seeds": [0, 1],
     "faults": [[], ["SIM_DXL_DROP=0.05"]], "firmware_params": [{}, {"HDG_KP": 3.0}], "plant": [null, "p.json"]}

    summary = run_campaign("c.json", "out/", client=host_sdk.Fish, workers=2)      # or scheduler="tcp://h:8786"

Output in OUT: cases/<key>.json (one per case), results.csv (a row per case), summary.json ({cases, passed,
failed, ran, results}), and plots (pass rate per fault and strength, metric distributions). Local workers run
each case in a scratch directory under OUT/.scratch/ (its ptys and logs): a campaign killed outright leaves its
scratch there, not in the system's temp directory, and the next run of it clears it.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from hil_sim import scenario
from hil_sim.params import SimParams
from hil_sim.sil import load_plant

KEYS = ("scenarios", "seeds", "faults", "firmware_params", "plant")
WALL_CLOCK = ("wall_time_s", "realtime_factor", "load_s")  # what differs between two runs of the same case
SCRATCH = ".scratch"  # under OUT: the local workers' per-case directories


class CampaignError(ValueError):
    """A campaign file that cannot be run, said in one line."""


def load(path: str | Path) -> dict:
    """The campaign file, checked: lists under the known keys (defaults: seeds [0], faults [[]],
    firmware_params [{}], plant [null]); CampaignError naming the problem."""
    path = Path(path)
    try:
        spec = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CampaignError(f"{path}: {exc}") from None
    if not isinstance(spec, dict):
        raise CampaignError(f"{path}: a campaign is a JSON object with the keys {', '.join(KEYS)}")
    unknown = set(spec) - set(KEYS) - {"doc", "name"}
    if unknown:
        raise CampaignError(f"{path}: unknown key {sorted(unknown)[0]!r} (known: {', '.join(KEYS)})")
    out = {"name": spec.get("name", path.stem), "doc": spec.get("doc", ""), "base": str(path.parent.resolve())}
    defaults = {"seeds": [0], "faults": [[]], "firmware_params": [{}], "plant": [None]}
    for key in KEYS:
        value = spec.get(key, defaults.get(key))
        if not isinstance(value, list) or not value:
            raise CampaignError(f"{path}: {key} must be a non-empty list")
        out[key] = value
    for seed in out["seeds"]:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
            raise CampaignError(f"{path}: seeds: {seed!r} is not a seed (0 .. 2**31 - 1)")
    for faults in out["faults"]:
        if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
            raise CampaignError(f"{path}: faults: each entry is a list of NAME=VALUE, got {faults!r}")
        try:
            SimParams().update(faults)
        except ValueError as exc:
            raise CampaignError(f"{path}: faults: {exc}") from None
    for params in out["firmware_params"]:
        if not isinstance(params, dict):
            raise CampaignError(f"{path}: firmware_params: each entry is an object, got {params!r}")
    for plant in out["plant"]:
        if plant is not None:
            try:
                load_plant(Path(out["base"]) / plant)
            except ValueError as exc:
                raise CampaignError(f"{path}: plant: {exc}") from None
    for ref in out["scenarios"]:
        try:
            scenario.load(_scenario_ref(ref, out["base"]))
        except scenario.ScenarioError as exc:
            raise CampaignError(f"{path}: scenarios: {exc}") from None
    return out


def _scenario_ref(ref: str, base: str) -> str:
    """A scenario name as is; a path (ends in .json) relative to the campaign file."""
    return str(Path(base) / ref) if str(ref).endswith(".json") else str(ref)


def expand(campaign: dict) -> list[dict]:
    """The cases: every combination, each with its inputs (the scenario itself included, so an edited scenario
    file is a new case) and its key (a hash of them)."""
    cases = []
    for ref, seed, faults, params, plant in itertools.product(*(campaign[k] for k in KEYS)):
        spec = scenario.load(_scenario_ref(ref, campaign["base"]))
        plant_values = load_plant(Path(campaign["base"]) / plant) if plant is not None else {}
        inputs = {"scenario": spec["name"], "seed": seed, "faults": list(faults), "firmware_params": dict(params),
                  "plant": plant}
        blob = json.dumps({"inputs": inputs, "spec": spec, "plant_values": plant_values}, sort_keys=True)
        cases.append({"key": hashlib.sha256(blob.encode()).hexdigest()[:16], "inputs": inputs, "spec": spec,
                      "plant_values": plant_values})
    return cases


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item"):  # numpy scalars
        return _json_safe(value.item())
    return value


def run_case(case: dict, client: Callable[..., Any], runtime: str = "micropython", scratch: str | None = None) -> dict:
    """One case through the whole stack in lockstep: its inputs, pass mark, the scenario's JSON (metrics
    without the timeline) and wall time. Runs on whichever worker picked it (a local process, a Dask worker),
    in a temporary directory under `scratch` (None: the system's temp directory)."""
    spec = json.loads(json.dumps(case["spec"]))
    params = case["inputs"]["firmware_params"]
    if params:
        spec["firmware_params"] = {**spec.get("firmware_params", {}), **params}
    wall0 = time.monotonic()
    try:
        with tempfile.TemporaryDirectory(prefix="crankfish-campaign-", dir=scratch) as tmp:
            result = scenario.run(spec, Path(tmp) / spec["name"], runtime=runtime,
                                  faults=tuple(case["inputs"]["faults"]), seed=case["inputs"]["seed"], client=client,
                                  plant=case["plant_values"] or None)
    except Exception as exc:  # noqa: BLE001 - a case that cannot run is a failed case with its reason
        return {"key": case["key"], "inputs": case["inputs"], "passed": False,
                "error": f"{type(exc).__name__}: {exc}", "metrics": {}, "wall_s": round(time.monotonic() - wall0, 3)}
    metrics = {k: v for k, v in result.metrics.items() if k != "timeline"}
    passed = bool(metrics.get("passed", True)) and all(
        abs(value / fig.value - 1) <= fig.tolerance for fig, value in result.comparison() if fig.tolerance)
    return {"key": case["key"], "inputs": case["inputs"], "passed": passed, "metrics": _json_safe(metrics),
            "wall_s": round(time.monotonic() - wall0, 3)}


def _store(out: Path, row: dict) -> None:
    """A case's result, written whole or not at all (a kill mid-write leaves no half file)."""
    path = out / "cases" / f"{row['key']}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(row, indent=1) + "\n")
    os.replace(tmp, path)


def finished(out: Path) -> dict[str, dict]:
    """The results already in OUT/cases/, by key."""
    done = {}
    for path in sorted((out / "cases").glob("*.json")):
        try:
            row = json.loads(path.read_text())
        except ValueError:
            continue  # not ours, or damaged: the case runs again
        done[row.get("key", path.stem)] = row
    return done


def run_campaign(campaign_path: str | Path, out: str | Path, client: Callable[..., Any], workers: int | None = None,
                 scheduler: str | None = None, runtime: str = "micropython",
                 progress: Callable[[dict], None] | None = None, stop: Callable[[], bool] | None = None) -> dict:
    """Run every case not yet in OUT (locally with `workers` processes, or on the Dask cluster at `scheduler`),
    then write results.csv, summary.json and the plots. `progress(row)` after each case; `stop()` true ends it
    early (the cases done so far are kept: rerun to resume). Returns the summary."""
    campaign = load(campaign_path)
    out = Path(out)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    cases = expand(campaign)
    done = finished(out)
    todo = [c for c in cases if c["key"] not in done]
    scratch = out / SCRATCH
    shutil.rmtree(scratch, ignore_errors=True)  # what a killed run of this campaign left
    scratch.mkdir()
    ran = 0
    try:
        for row in _execute(todo, client, workers, scheduler, runtime, stop or (lambda: False), str(scratch)):
            _store(out, row)
            done[row["key"]] = row
            ran += 1
            if progress:
                progress(row)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    results = [done[c["key"]] for c in cases if c["key"] in done]
    summary = {"name": campaign["name"], "cases": len(cases), "passed": sum(r["passed"] for r in results),
               "failed": sum(not r["passed"] for r in results), "ran": ran, "complete": len(results) == len(cases),
               "results": results}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    write_csv(out / "results.csv", results)
    if results:
        plot(results, out)
    return summary


def _execute(todo: list[dict], client, workers: int | None, scheduler: str | None, runtime: str,
             stop: Callable[[], bool], scratch: str) -> Iterable[dict]:
    """The cases' results as they finish. Dask workers may be other machines: they use their own temp
    directory, not `scratch`."""
    if not todo:
        return
    if scheduler is not None:
        from distributed import Client, as_completed

        with Client(scheduler, timeout="30s") as dask:
            futures = dask.map(run_case, todo, client=client, runtime=runtime, key=[f"case-{c['key']}" for c in todo])
            try:
                for future in as_completed(futures):
                    yield future.result()
                    if stop():
                        break
            finally:
                dask.cancel(futures)
        return
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        for case in todo:
            yield run_case(case, client, runtime, scratch)
            if stop():
                return
        return
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init)
    pending = set()
    try:
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < workers and not stop():
                pending.add(pool.submit(run_case, queue.pop(0), client, runtime, scratch))
            if not pending:
                return
            finished_now, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for future in finished_now:
                try:
                    row = future.result()
                except Exception:
                    if stop():  # stopped meanwhile (Ctrl-C reaches the firmware processes too): not a result
                        continue
                    raise
                yield row
            if stop():
                queue.clear()
    finally:
        for future in pending:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def worker_init() -> None:
    """Each local worker process (campaigns, the fault matrix, a fit's trial runs): Ctrl-C is left to the parent,
    which stops cleanly; and, on Linux, the worker gets SIGKILL when the parent's thread that started it ends. A
    campaign or fit killed outright left its workers blocked on their task queue for good, adopted by init.
    (The pool must then be used from the thread that made it, as every caller here does.)"""
    import signal

    from hil_sim.server import parent_death_signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent = parent_death_signal()
    if die_with_parent is not None:
        die_with_parent()
        if os.getppid() == 1:  # the parent ended before the line above
            os._exit(1)


def map_parallel(fn: Callable[[Any], Any], items: list, workers: int | None = None,
                 scheduler: str | None = None) -> list:
    """fn over items on the campaign engine's workers (local processes, or the Dask cluster at `scheduler`),
    results in the order of items (a model fit's trial runs go this way)."""
    if not items:
        return []
    if scheduler is not None:
        from distributed import Client

        with Client(scheduler, timeout="30s") as dask:
            return dask.gather(dask.map(fn, items, pure=False))
    workers = min(workers or os.cpu_count() or 1, len(items))
    if workers == 1:
        return [fn(item) for item in items]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers, initializer=worker_init) as pool:
        return list(pool.map(fn, items))


def _fault_label(faults: list[str]) -> str:
    return ",".join(faults) if faults else "none"


COLUMNS = ("key", "scenario", "seed", "faults", "firmware_params", "plant", "passed", "wall_s")


def write_csv(path: Path, results: list[dict]) -> None:
    """A row per case: its inputs, pass mark, wall time and every numeric metric."""
    metric_names = sorted({k for r in results for k, v in r["metrics"].items()
                           if isinstance(v, (int, float)) and not isinstance(v, bool)} - set(WALL_CLOCK))
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([*COLUMNS, *metric_names])
        for r in results:
            i = r["inputs"]
            writer.writerow([r["key"], i["scenario"], i["seed"], _fault_label(i["faults"]),
                             json.dumps(i["firmware_params"], sort_keys=True), i["plant"] or "", int(r["passed"]),
                             r["wall_s"], *[r["metrics"].get(m, "") for m in metric_names]])


def table(summary: dict) -> list[str]:
    """The campaign as text: pass rate per scenario and fault, then the totals."""
    groups: dict[tuple[str, str], list[bool]] = {}
    for r in summary["results"]:
        groups.setdefault((r["inputs"]["scenario"], _fault_label(r["inputs"]["faults"])), []).append(r["passed"])
    width = max([len(s) for s, _ in groups] + [8])
    fwidth = max([len(f) for _, f in groups] + [6])
    lines = [f"{'scenario':<{width}}  {'faults':<{fwidth}}  {'cases':>5}  {'passed':>6}"]
    for (name, faults), marks in sorted(groups.items()):
        lines.append(f"{name:<{width}}  {faults:<{fwidth}}  {len(marks):>5}  {sum(marks):>6}")
    lines.append(f"{summary['passed']} of {summary['cases']} cases passed ({summary['ran']} run this time)")
    return lines


def plot(results: list[dict], out: Path) -> list[Path]:
    """pass_rate.png (per fault and strength) and metrics.png (the distribution of each figure over the
    cases)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    rates: dict[str, list[bool]] = {}
    for r in results:
        rates.setdefault(_fault_label(r["inputs"]["faults"]), []).append(r["passed"])
    labels = sorted(rates)
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(labels) + 2), 4))
    ax.bar(range(len(labels)), [sum(rates[k]) / len(rates[k]) for k in labels])
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("pass rate")
    ax.set_title("pass rate per fault and strength")
    fig.tight_layout()
    paths.append(out / "pass_rate.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    names = sorted({k for r in results for k, v in r["metrics"].items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in WALL_CLOCK
                    and k not in ("seed", "sim_time_s", "lost_frames")})[:12]
    if names:
        cols = 3
        rows = math.ceil(len(names) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(10, 2.6 * rows), squeeze=False)
        for ax, name in zip(axes.flat, names, strict=False):
            ax.hist([r["metrics"][name] for r in results if isinstance(r["metrics"].get(name), (int, float))],
                    bins=15)
            ax.set_title(name, fontsize=8)
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
        fig.tight_layout()
        paths.append(out / "metrics.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)
    return paths
