"""The package ships what it needs (specs, vectors, generated tables), the firmware stays MicroPython
code, and the CPython code passes ruff."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile

import pytest

from .helpers import ROOT, tool

FIRMWARE_FILES = sorted((ROOT / "firmware_py").rglob("*.py"))


def _tracked_files() -> list[str]:
    """The files a clean clone has: a developer tree's stale ``build/`` must not fill gaps in the wheel."""
    proc = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    if proc.returncode == 0 and proc.stdout.strip():
        return [line for line in proc.stdout.splitlines() if (ROOT / line).is_file()]
    skip = {"build", ".venv", ".git", "__pycache__"}
    return [
        str(p.relative_to(ROOT))
        for p in ROOT.rglob("*")
        if p.is_file() and not skip.intersection(p.relative_to(ROOT).parts)
    ]


def test_wheel_contains_specs_vectors_and_generated_tables(tmp_path):
    source = tmp_path / "src"
    tracked = _tracked_files()
    for rel in tracked:
        (source / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, source / rel)
    out = tmp_path / "wheel"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(out), str(source)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    wheel = next(out.glob("crankfish-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    packaged_roots = ("firmware_py/", "host_sdk/", "protocol/", "hil_sim/")
    missing = [rel for rel in tracked if rel.endswith(".py") and rel.startswith(packaged_roots) and rel not in names]
    assert not missing, f"tracked modules left out of the wheel: {missing}"
    for needed in [
        "protocol/dynamixel2.json",
        "protocol/fishlink.json",
        "protocol/README.md",
        "protocol/vectors/dxl_emanual.json",
        "protocol/vectors/fishlink.json",
        "firmware_py/gen/dxl_consts.py",
        "firmware_py/gen/fishlink_msgs.py",
        "firmware_py/selftest_vectors.py",
        "host_sdk/cli/__main__.py",
        "hil_sim/__init__.py",
        "hil_sim/plant/params.json",
        "firmware_py/hal/unix.py",
        "firmware_py/boards/stm32h7_example.json",
    ]:
        assert needed in names, needed
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "crankfish = host_sdk.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


def _mpy_cross() -> str:
    return tool("mpy-cross", "mpy-cross")


@pytest.mark.parametrize("path", FIRMWARE_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_firmware_compiles_with_mpy_cross(path, tmp_path):
    # viper and native code is machine code: it needs a target architecture (x64 here; armv7m for STM32, armv6m
    # for RP2040)
    text = path.read_text()
    arch = ["-march=x64"] if "@micropython.viper" in text or "@micropython.native" in text else []
    proc = subprocess.run(
        [_mpy_cross(), *arch, "-o", str(tmp_path / "out.mpy"), str(path)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr


_FORBIDDEN = [
    (re.compile(r"^\s*(import|from)\s+(time|machine)\b"), "time/machine outside hal/"),
    (
        re.compile(r"^\s*(from\s+(typing|dataclasses|__future__|enum)\s+import|import\s+(typing|dataclasses|enum)\b)"),
        "a module MicroPython lacks",
    ),
    (re.compile(r"^\s*match\s+\S.*:\s*$"), "match statement"),
    (re.compile(r"\{\*\*"), "dict unpacking"),
    (re.compile(r"def \w+\([^)]*(,\s*/\s*[,)])"), "positional-only parameters"),
]


@pytest.mark.parametrize("path", FIRMWARE_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_firmware_follows_the_micropython_rules(path):
    in_hal = "hal" in path.relative_to(ROOT).parts
    for number, line in enumerate(path.read_text().splitlines(), 1):
        for pattern, what in _FORBIDDEN:
            if what.startswith("time/machine") and in_hal:
                continue
            assert not pattern.search(line), f"{path.name}:{number}: {what}: {line.strip()}"


def test_ruff_is_clean():
    proc = subprocess.run(
        [tool("ruff", "ruff"), "check", str(ROOT)], capture_output=True, text=True, timeout=120, cwd=str(ROOT)
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_micropython_codec_benchmark_still_runs():
    """benchmarks/mp_bench.py is not part of the suite's figures, but it must not rot (fishlink 2.0 once broke
    it unnoticed): it runs under the unix port and prints its four figures."""
    from .helpers import run_micropython

    proc = run_micropython(str(ROOT / "benchmarks" / "mp_bench.py"), timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    keys = [line.split()[0] for line in proc.stdout.strip().splitlines()]
    assert keys == ["us_sync_write_encode_2_servos", "us_sync_read_reply_decode_2_statuses",
                    "us_fishlink_telemetry_encode", "us_fishlink_command_decode"]


@pytest.mark.wall_clock  # it runs a CPU-bound process beside itself
@pytest.mark.timeout(400)  # six runs under callgrind, the window of 1000 single cycles: 60-110 s, its own bound
def test_bench_firmware_projects_the_boards_from_instruction_counts_too(tmp_path):
    """`crankfish bench firmware --instructions`: callgrind's counts of a cycle, of a collection and of a pystone
    on the unix port, and each board's cycle from their ratio (no timing in it: the same figures on a busy
    machine). Without valgrind the flag is refused with one line."""
    import json
    import shutil
    import subprocess
    import sys

    from hil_sim import firmware_bench

    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "bench", "firmware", "--runs", "1", "--cycles", "3000",
                           "--soak-cycles", "0", "--board", "rp2040", "--instructions", "--json", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=str(ROOT))
    if shutil.which("valgrind") is None:
        assert proc.returncode != 0 and "valgrind is not installed" in proc.stderr
        assert firmware_bench.measure_instructions() is None
        return
    assert proc.returncode == 0, proc.stderr
    figures = json.loads(out.read_text())
    counts = figures["instructions"]
    # a cycle is some hundred thousand instructions of the unix port, a pystone some ten thousand
    assert 50_000 < counts["cycle_instructions"] < 5_000_000 and 5_000 < counts["pystone_instructions"] < 500_000
    assert counts["gc_collect_instructions"] > 10_000
    # 1000 cycles counted one by one: the p99 is the 10th slowest of those without the scheduled collection, the
    # slowest 1 % each did slow work (sent or filled a frame, took a heading sample, read the IMU's calibration),
    # and the mean lies between the median and the slowest
    assert counts["window_cycles"] == 1000
    slow = counts["slow_cycles"]
    assert len(slow) >= 9 and all(c["instructions"] >= counts["cycle_p99_instructions"] for c in slow)
    assert all(c["frames"] or c["filled"] or c["samples"] or c["imu_requests"] > 1 for c in slow)
    assert (counts["cycle_median_instructions"] < counts["cycle_instructions"] < counts["cycle_p99_instructions"]
            <= counts["cycle_max_instructions"] < 10 * counts["cycle_instructions"])
    assert counts["gc_cycle_instructions"] > counts["cycle_max_instructions"]
    board = figures["boards"]["rp2040"]
    assert board["cycle_p99_ms_by_instructions"] == pytest.approx(
        counts["cycle_p99_instructions"] / counts["pystone_instructions"] / 1.2)
    assert board["period_share_by_instructions"] == pytest.approx(board["cycle_p99_ms_by_instructions"] / 10)
    expected = counts["cycle_instructions"] / counts["pystone_instructions"] / 1200.0 * 1000
    assert board["cycle_ms_by_instructions"] == pytest.approx(expected)
    assert board["gc_cycle_ms_by_instructions"] == pytest.approx(
        (counts["cycle_instructions"] + counts["gc_collect_instructions"]) / counts["pystone_instructions"] / 1.2)
    assert "by instruction count" in proc.stdout and "RP2040" in proc.stdout.split("by instruction count")[1]
    # the cache and branch model counts the same work: its cycle and its pystone are the counts above (within 2 %;
    # other run lengths), and each rate is a count per 1000 of those instructions
    model = figures["cache_model"]
    assert model["cycle"]["instructions"] == pytest.approx(counts["cycle_instructions"], rel=0.02)
    assert model["pystone"]["instructions"] == pytest.approx(counts["pystone_instructions"], rel=0.02)
    for part in ("cycle", "pystone"):
        assert all(0 <= model[part][k] < 1000 for k in ("i1_misses", "d1_misses", "ll_misses", "mispredicts"))
    ratio = firmware_bench.host_rate_ratio(figures)
    timed_ms = board["cycle_median_ms"]  # the median cycle projected by time: the ratio is the two projections'
    assert ratio == pytest.approx(counts["cycle_median_instructions"] / counts["pystone_instructions"] / 1.2
                                  / timed_ms)
    assert f"this host ran the cycle at {ratio:.2f} of pystone's instructions" in proc.stdout
    # the machine's load does not move a count: the same run beside a CPU-bound process counts within 0.5 % of
    # it alone (what varies from run to run is the program's own: addresses differ, ~0.1 %), where timings move
    # by tens of per cent
    quiet = firmware_bench._instructions([str(firmware_bench.PYSTONE), "200"])
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        loaded = firmware_bench._instructions([str(firmware_bench.PYSTONE), "200"])
    finally:
        busy.kill()
        busy.wait(timeout=10)
    assert abs(loaded - quiet) <= 0.005 * quiet


def test_bench_firmware_reports_the_board_budget_as_json(tmp_path):
    """`crankfish bench firmware --json`: the cycle, allocation and heap figures, and each board's projected
    p99 and its share of the 100 Hz period (the pystone ratio of the same run)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "bench", "firmware", "--runs", "1", "--cycles", "3000",
                           "--soak-cycles", "2000", "--board", "rp2040", "--board", "stm32h7", "--imports",
                           "--json", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr
    figures = json.loads(out.read_text())
    assert {"cycle_median_us", "cycle_p99_us", "alloc_bytes_per_cycle", "heap_peak_kib", "boards"} <= set(figures)
    assert set(figures["boards"]) == {"rp2040", "stm32h7"}
    assert 0 < figures["cycle_median_us"] <= figures["cycle_p99_us"] and figures["heap_peak_kib"] > 10
    # the host's pystone rate before and after the one cycle run; the cycle in pystones is the run's figure at their
    # mean (one run: no median to take)
    before, after = figures["host_pystones_runs"]
    rate = (before + after) / 2
    assert figures["host_pystones_per_s"] == pytest.approx(rate)
    for key, timed in (("cycle_p99_pystones", "cycle_p99_us"), ("cycle_median_pystones", "cycle_median_us"),
                       ("gc_cycle_pystones", "gc_cycle_median_us"),
                       ("cycle_p99_without_gc_pystones", "cycle_p99_without_gc_us")):
        assert figures[key] == pytest.approx(figures[timed] * rate / 1e6)
    for board in figures["boards"].values():
        per_ms = 1000 / board["pystones_per_s"]
        assert board["cycle_p99_ms"] == pytest.approx(figures["cycle_p99_pystones"] * per_ms)
        assert board["cycle_median_ms"] == pytest.approx(figures["cycle_median_pystones"] * per_ms)
        assert board["period_share"] == pytest.approx(board["cycle_p99_ms"] / 10.0)
        assert board["gc_cycle_ms"] == pytest.approx(figures["gc_cycle_pystones"] * per_ms)
        assert board["cycle_p99_without_gc_ms"] == pytest.approx(figures["cycle_p99_without_gc_pystones"] * per_ms)
    # the cycles that end with the scheduled collection, apart from the others (3000 cycles: three of them)
    from firmware_py.app import GC_EVERY

    assert figures["gc_every_cycles"] == GC_EVERY
    assert 0 < figures["gc_cycle_median_us"] <= figures["cycle_max_us"]
    assert 0 < figures["cycle_p99_without_gc_us"] <= figures["cycle_max_us"]
    assert "RP2040" in proc.stdout and "of 10 ms" in proc.stdout and "gc cycle ms" in proc.stdout
    # fragmentation after the soak: a free block, smaller than the heap, larger than nothing
    assert figures["soak_cycles"] == 2000 and 0 < figures["largest_free_block_kib"] < 512
    assert 10 < figures["soak_heap_in_use_kib"] < figures["heap_peak_kib"] + 64
    # the code's heap, module by module (the 128 KiB heap target is decided here)
    imports = figures["imports"]
    from firmware_py import boot

    # the package (its texts interned), boot, the modules in preload order, the HAL
    assert [name for name, _ in imports["imports"]][:2] == ["firmware_py", "firmware_py.boot"]
    assert [name for name, _ in imports["imports"]][2:-2] == list(boot.MODULES)
    assert all(size >= 0 for _, size in imports["imports"]) and sum(s for _, s in imports["imports"]) > 50_000
    assert imports["total_kib"] == pytest.approx(imports["imports_kib"] + imports["firmware_object_kib"], abs=0.01)
    assert 500 < imports["qstr_count"] < 5000 and imports["qstr_kib"] > 5
    assert "firmware_py.gen.fishlink_msgs" in proc.stdout and "interned names" in proc.stdout


def test_every_document_the_code_cites_is_in_the_repository():
    """A clone has only itself: what the code cites (the design, the DYNAMIXEL, MicroPython and plant-model
    references) lives in docs/, and every docs/*.md named in the tree exists."""
    import re
    import subprocess

    files = subprocess.run(["git", "ls-files"], capture_output=True, text=True, cwd=str(ROOT),
                           check=True).stdout.split()
    outside = re.compile(r"\.\./" + "shared" + r"|(?<!docs/)\bDESIGN\.md|(?<![\w/])reference/\w+\.md")
    cited = set()
    for name in files:
        if not name.endswith((".py", ".md", ".json", ".toml")) or name.startswith("docs/"):
            continue
        text = (ROOT / name).read_text(errors="replace")
        assert not outside.search(text), f"{name} cites a file outside the repository"
        cited |= set(re.findall(r"docs/\w+\.md", text))
    assert cited and all((ROOT / c).is_file() for c in cited), sorted(cited)
