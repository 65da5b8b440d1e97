"""SIL campaigns: a matrix of cases run in parallel, locally and on a real Dask distributed cluster (a
LocalCluster: scheduler and worker processes), stored by case so a rerun skips finished cases and a killed
campaign resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import host_sdk
from hil_sim import campaign as cp

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "host_sdk.cli"]


@pytest.fixture
def small_campaign(tmp_path) -> Path:
    """12 cases: two 3-second scenarios x two seeds x three fault strengths (none, 10 % and all servo replies
    lost: that one must end in the failsafe, so the campaign has failed cases too)."""
    for name, step in (("swim-3s", {"command": "SWIM", "freq_hz": 1.0}),
                       ("turn-3s", {"command": "TURN", "freq_hz": 1.0, "theta2_rad": -1.0})):
        (tmp_path / f"{name}.json").write_text(json.dumps({
            "name": name, "doc": f"{name}: 3 s", "kind": "fault", "duration_s": 3.0, "freq_hz": 1.0,
            "steps": [{"at_s": 0.5, **step}], "expect": {"keeps_swimming": True}}))
    path = tmp_path / "small.json"
    path.write_text(json.dumps({"name": "small", "scenarios": ["swim-3s.json", "turn-3s.json"], "seeds": [0, 1],
                                "faults": [[], ["SIM_DXL_DROP=0.1"], ["SIM_DXL_DROP=1"]]}))
    return path


def comparable(summary: dict) -> dict:
    """What must not differ between two runs of the same cases: everything but wall-clock times."""
    out = {}
    for r in summary["results"]:
        metrics = {k: v for k, v in r["metrics"].items() if k not in cp.WALL_CLOCK}
        out[r["key"]] = {"inputs": r["inputs"], "passed": r["passed"], "error": r.get("error"), **metrics}
    return out


def differences(a: dict, b: dict) -> dict:
    """Case key -> {field: (in a, in b)} for every field that differs (a failing run names what differed)."""
    out = {}
    for key in sorted(set(a) | set(b)):
        ca, cb = a.get(key, {}), b.get(key, {})
        diff = {}
        for f in sorted(set(ca) | set(cb)):
            va, vb = ca.get(f), cb.get(f)
            if isinstance(va, dict) and isinstance(vb, dict):  # e.g. `expect`: name the entry that differs
                diff.update({f"{f}.{k}": (va.get(k), vb.get(k)) for k in sorted(set(va) | set(vb))
                             if va.get(k) != vb.get(k)})
            elif va != vb:
                diff[f] = (va, vb)
        if diff:
            out[key] = diff
    return out


def test_a_campaign_on_a_dask_cluster_gives_what_it_gives_locally(small_campaign, tmp_path):
    from distributed import LocalCluster

    local = cp.run_campaign(small_campaign, tmp_path / "local", host_sdk.Fish, workers=2)
    assert (local["cases"], local["ran"], local["passed"], local["failed"]) == (12, 12, 8, 4)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = cp.run_campaign(small_campaign, tmp_path / "dask", host_sdk.Fish,
                                 scheduler=cluster.scheduler_address)
    assert remote["ran"] == 12
    diff = differences(comparable(remote), comparable(local))
    assert not diff, diff
    failed = [r for r in local["results"] if not r["passed"]]
    assert all(r["inputs"]["faults"] == ["SIM_DXL_DROP=1"] for r in failed)  # the servos never answered
    out = tmp_path / "local"
    assert len((out / "results.csv").read_text().splitlines()) == 13 and (out / "pass_rate.png").stat().st_size
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= {"cases", "passed", "failed", "ran", "results"} and len(summary["results"]) == 12


def test_a_rerun_skips_finished_cases_and_a_killed_campaign_resumes(small_campaign, tmp_path):
    out = tmp_path / "out"
    system_tmp = tmp_path / "system-tmp"  # the killed run's temp directory: it must leave nothing there
    system_tmp.mkdir()
    proc = subprocess.Popen([*CLI, "sim", "campaign", str(small_campaign), "--out", str(out), "--workers", "1"],
                            cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(system_tmp)})
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list((out / "cases").glob("*.json"))) < 3:
            time.sleep(0.05)
        proc.kill()  # no chance to clean up
    finally:
        proc.communicate(timeout=30)
    before = len(cp.finished(out))
    assert 3 <= before < 12
    # the case it was killed in left its scratch under OUT (the machine's CPU locks are meant to stay)
    assert not [p.name for p in system_tmp.iterdir() if not p.name.startswith("crankfish-cpu-")]
    summary = cp.run_campaign(small_campaign, out, host_sdk.Fish, workers=2)
    assert summary["ran"] == 12 - before and len(summary["results"]) == 12 and summary["complete"]
    assert not (out / cp.SCRATCH).exists()  # and the rerun cleared it
    again = cp.run_campaign(small_campaign, out, host_sdk.Fish, workers=2)
    diff = differences(comparable(again), comparable(summary))
    assert again["ran"] == 0 and not diff, diff


def test_ctrl_c_stops_a_campaign_cleanly(small_campaign, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([*CLI, "sim", "campaign", str(small_campaign), "--out", str(out), "--workers", "2"],
                            cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not list((out / "cases").glob("*.json")):
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    summary = json.loads((out / "summary.json").read_text())
    if summary["complete"]:  # it finished before the signal came: nothing to stop
        assert proc.returncode == 1 and "cases failed" in stderr
    else:
        assert proc.returncode == 1 and "run the same command again to resume" in stderr, stderr
        assert "Traceback" not in stderr and len(summary["results"]) < 12
    assert all(json.loads(p.read_text())["key"] == p.stem for p in (out / "cases").glob("*.json"))  # whole files


def test_a_campaign_killed_outright_leaves_no_worker_behind(small_campaign, tmp_path):
    """SIGKILL to the campaign (no chance to clean up): its worker processes go too, instead of waiting on their
    task queue for good (adopted by init); so do the firmwares they started (PDEATHSIG on each)."""
    import psutil

    proc = subprocess.Popen([*CLI, "sim", "campaign", str(small_campaign), "--out", str(tmp_path / "out"),
                             "--workers", "2"], cwd=str(ROOT), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(workers) < 2:
            try:
                workers = [c for c in psutil.Process(proc.pid).children() if "sim" in " ".join(c.cmdline())]
            except psutil.Error:
                workers = []
            time.sleep(0.1)
        assert len(workers) >= 2, "the campaign did not start its two workers"
        descendants = [d for w in workers for d in w.children(recursive=True)]
        proc.kill()
        proc.wait(timeout=10)
        gone, alive = psutil.wait_procs(workers + descendants, timeout=10)
        assert not alive, [p.pid for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for p in workers:
            try:
                p.kill()
            except psutil.Error:
                pass


@pytest.mark.parametrize("content,text", [
    ({"scenarios": ["forward"], "colour": ["red"]}, "unknown key 'colour'"),
    ({"scenarios": ["backflip"]}, "backflip"),
    ({"scenarios": ["forward"], "faults": [["SIM_NOPE=1"]]}, "SIM_NOPE"),
    ({"scenarios": ["forward"], "seeds": [-1]}, "seeds"),
    ({"scenarios": ["forward"], "plant": ["missing.json"]}, "missing.json"),
    ({"scenarios": []}, "non-empty list"),
])
def test_a_bad_campaign_file_is_one_line(tmp_path, content, text):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    proc = subprocess.run([*CLI, "sim", "campaign", str(path), "--out", str(tmp_path / "o")], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and text in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_the_fault_matrix_is_one_campaign_file():
    matrix = sorted(p.stem for p in (ROOT / "hil_sim" / "scenarios" / "matrix").glob("*.json"))
    cases = cp.expand(cp.load(ROOT / "hil_sim" / "scenarios" / "campaigns" / "fault-matrix.json"))
    assert sorted(c["inputs"]["scenario"] for c in cases) == matrix and len({c["key"] for c in cases}) == len(matrix)
