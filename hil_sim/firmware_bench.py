"""The firmware's budget on boards: its control cycle measured under the MicroPython unix port (CPU time per
cycle, median and p99 over 10,000 cycles of steady swimming, median of runs; bytes allocated per cycle; heap in
use at its peak) and projected onto boards by the pystone ratio measured in the same run.

Method and its error bars: a board's cycle = the host's cycle x (host pystones/s / the board's pystones/s), the
host's rate measured just before and just after each cycle run (a shared host's speed drifts).
The boards' rates are published MicroPython pystone figures (docs/micropython.md section 5: STM32H743 at
400 MHz about 6,500/s, ESP32 at 240 MHz about 1,600/s, RP2040 at 125 MHz about 1,200/s, in the units of
MicroPython's tests/perf_bench/misc_pystone.py); the host's is measured with mp_pystone.py, which does the same work
a loop (callgrind on the unix port: 42.6k instructions a loop, misc_pystone's 42.7k). Pystone is integer- and
call-heavy like the cycle, but the cycle also does float math and memory traffic, which scale differently on a
Cortex-M: treat a projection as +-30 %.

The two projections below (by time, by instruction count) differ by the rate at which this host runs the cycle's
instructions against pystone's: 0.65-0.71 in quiet hours (2026-12-20, -23), so the timed figure is ~1.4x the
counted one. cache_model() shows part of why: in callgrind's model of this host's caches the cycle misses L1 data
1.6 times per 1000 instructions, pystone 0.05 (its few objects stay in L1; the cycle walks some hundred objects,
maps and bytecode); both miss L1 instructions ~0.8 times and mispredict ~20 branches per 1000 (in callgrind's
simple predictor; a real one, which learns from history, may well predict pystone's short loop better than a
cycle's long path, which callgrind cannot show). An RP2040 (Cortex-M0+) or an ESP32 (Xtensa LX6) has neither
cost: its heap is in SRAM without a data cache, it predicts no branches, and the cycle and pystone run the same VM
code through the same flash cache. There the count is the closer estimate and the timed figure an upper bound. An
STM32H7 (Cortex-M7: 16 KiB data cache, a branch predictor) may sit between them.

The same ratio without the host's timing noise (with valgrind): the instructions the unix port executes for one
cycle and for one pystone, counted by callgrind (the same count on every run, whatever else the machine is
doing), give a board's cycle as (cycle instructions / pystone instructions) / the board's pystones per second.
That is the mean steady cycle and the cycle that ends with the scheduled collection; and, each of 1000 cycles
counted on its own (callgrind dumps its count at a marker call between cycles), the median, p99 and slowest cycle,
with what the slowest did: the p99 measured, not assumed to be a cycle that sends TELEMETRY (the heading sample's
was slower).
"""

from __future__ import annotations

import re
import statistics
from pathlib import Path

from hil_sim import firmware

PYSTONE = Path(__file__).with_name("mp_pystone.py")  # shipped with the package: works from an installed copy
BOARDS = {"stm32h7": ("STM32H743 @ 400 MHz", 6500.0), "esp32": ("ESP32 @ 240 MHz", 1600.0),
          "rp2040": ("RP2040 @ 125 MHz", 1200.0)}
PERIOD_US = 10_000  # the 100 Hz control period


def _output(args: list[str], timeout_s: float = 600) -> str:
    """What `micropython ARGS` printed, with firmware_py importable (the SIL's launcher, its heap)."""
    try:
        return firmware.run("micropython", args, timeout_s, check=True).stdout
    except firmware.FirmwareToolMissingError as exc:
        raise FileNotFoundError(str(exc)) from None


def _run(args: list[str]) -> dict[str, float]:
    """`micropython ARGS` (as _output): the `key value` lines."""
    return key_values(_output(args))


def key_values(out: str) -> dict[str, float]:
    """The `key value` lines of a self-test's output (selftest_cycle, mp_pystone) as numbers, and mem_info's largest
    free block (max_free_blocks) where it printed one."""
    values = {}
    free = re.search(r"max free sz: (\d+)", out)
    if free:
        values["max_free_blocks"] = float(free.group(1))
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 2:
            try:
                values[parts[0]] = float(parts[1])
            except ValueError:
                pass
    return values


SOAK_CYCLES = 360_000  # an hour of swimming at 100 Hz


def measure(runs: int = 3, cycles: int = 10_000, soak_cycles: int = SOAK_CYCLES) -> dict:
    """The figures of `crankfish bench firmware --json`: cycle_median_us, cycle_p99_us, cycle_max_us,
    alloc_bytes_per_cycle, heap_peak_kib, host_pystones_per_s (the median of the pystone runs, host_pystones_runs),
    gc_every_cycles, gc_cycle_median_us (the cycles that end with the scheduled collection), cycle_p99_without_gc_us
    (the other cycles' p99), cycle_median_pystones / cycle_p99_pystones / cycle_p99_without_gc_pystones /
    gc_cycle_pystones (the cycle in pystones: each run's figure times the host's pystone rate measured just before
    and just after it, the median over runs), boards {name: {label, pystones_per_s, cycle_median_ms, cycle_p99_ms,
    period_share, cycle_p99_without_gc_ms, gc_cycle_ms}} (the pystone figures over the board's rate; period_share:
    p99 over the 100 Hz period, 1.0 = all of it), and after soak_cycles more cycles (an hour) soak_heap_in_use_kib
    and largest_free_block_kib (fragmentation).

    A pystone run before the first cycle run and after each: a shared machine's speed moves by 2x within minutes
    (this machine, 2026-12-20: 350k, then 190k pystones/s), and a rate taken apart from the cycle it divides would
    carry that into every board's figure."""
    stones = [_run([str(PYSTONE)])["pystones_per_s"]]
    results = []
    for _ in range(runs):
        results.append(_run(["-m", "firmware_py.selftest_cycle", str(cycles)]))
        stones.append(_run([str(PYSTONE)])["pystones_per_s"])
    soak = _run(["-m", "firmware_py.selftest_cycle", "1000", "plain", str(soak_cycles)]) if soak_cycles else {}
    out = summarise(results, stones, soak)
    out.update(host_pystones_per_s=statistics.median(stones), host_pystones_runs=stones, boards={})
    for name, (label, rate) in BOARDS.items():
        p99_ms = out["cycle_p99_pystones"] / rate * 1000
        out["boards"][name] = {"label": label, "pystones_per_s": rate,
                               "cycle_median_ms": out["cycle_median_pystones"] / rate * 1000,
                               "cycle_p99_ms": p99_ms, "period_share": p99_ms * 1000 / PERIOD_US,
                               "cycle_p99_without_gc_ms": out["cycle_p99_without_gc_pystones"] / rate * 1000,
                               "gc_cycle_ms": out["gc_cycle_pystones"] / rate * 1000}
    return out


def summarise(results: list[dict[str, float]], stones: list[float], soak: dict[str, float]) -> dict:
    """The figures of cycle runs (selftest_cycle's `key value` lines, each run between two pystone runs in `stones`)
    on whatever ran them, the host or a board (hil_sim.board_bench): medians over runs, the cycle in pystones at the
    mean of the two rates around its run, and the fragmentation figures of a soak run's output (empty: none)."""
    rates = [(stones[k] + stones[k + 1]) / 2 for k in range(len(results))]  # the speed around each cycle run

    def median(key: str) -> float:
        return statistics.median(r[key] for r in results)

    def in_pystones(key: str) -> float:
        return statistics.median(r[key] * rate / 1e6 for r, rate in zip(results, rates, strict=True))

    out = {"cycle_median_us": median("us_median"), "cycle_p99_us": median("us_p99"),
           "runs_median_us": [r["us_median"] for r in results], "cycle_max_us": median("us_max"),
           "gc_every_cycles": results[0]["gc_every_cycles"], "gc_cycle_median_us": median("us_gc_cycle_median"),
           "cycle_p99_without_gc_us": median("us_p99_without_gc"),
           "alloc_bytes_per_cycle": median("alloc_bytes_per_cycle"),
           "alloc_cycles_share": statistics.median(r["alloc_cycles"] / r["alloc_window_cycles"] for r in results),
           "heap_peak_kib": max(r["heap_peak_bytes"] for r in results) / 1024,
           "heap_growth_bytes": results[0]["heap_growth_bytes"], "cycle_median_pystones": in_pystones("us_median"),
           "cycle_p99_pystones": in_pystones("us_p99"), "gc_cycle_pystones": in_pystones("us_gc_cycle_median"),
           "cycle_p99_without_gc_pystones": in_pystones("us_p99_without_gc")}
    if soak:
        out["soak_cycles"] = soak["soak_cycles"]
        out["soak_heap_in_use_kib"] = soak["soak_heap_in_use_bytes"] / 1024
        out["largest_free_block_kib"] = soak.get("max_free_blocks", 0) * soak["gc_block_bytes"] / 1024
    return out


def callgrind_total(path: Path) -> int:
    """The instruction count a callgrind output file records: its `totals:` line (in a part dumped with
    callgrind_control -d, `summary:` reads 0)."""
    for line in reversed(path.read_text().splitlines()):
        if line.startswith("totals:"):
            return int(line.split()[1])
    raise ValueError(f"callgrind: no instruction count in {path}")


def _instructions(args: list[str]) -> int:
    """User-space instructions of `micropython ARGS` (as _output), counted by callgrind."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cg.out"
        # the `micropython` command is a CPython launcher of the unix port, counted too: its hash seed fixed, its
        # start-up is the same count every run (random seeds moved totals by millions, a collection's figure by
        # +-400k instructions)
        firmware.run("micropython", args, 900, check=True, extra_env={"PYTHONHASHSEED": "0"},
                     prefix=("valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"))
        return callgrind_total(out)


def measure_instructions(cycles: tuple[int, int] = (1000, 2000), collections: int = 10,
                         loops: tuple[int, int] = (500, 1500), window: int = 1000) -> dict | None:
    """Instruction counts (callgrind) on the unix port: cycle_instructions (the mean steady cycle on the fakes, the
    scheduled collection's share taken out), gc_collect_instructions (one gc.collect() of the swimming fish's heap)
    and pystone_instructions (one pystone loop), each the difference of two runs of different lengths, so that
    start-up cancels; and the distribution of `window` single cycles (cycle_distribution). None without valgrind."""
    import shutil

    from firmware_py.app import GC_EVERY

    if shutil.which("valgrind") is None:
        return None
    short, long = cycles
    if long % GC_EVERY or short % GC_EVERY or long <= short:
        raise ValueError(f"cycles: two run lengths, multiples of {GC_EVERY} cycles (one scheduled collection each)")
    # every run with the same arguments but for their digits: one more argument is another object on the heap,
    # which moves the rest (the cycle's heap frames then scan other holes: "2000 run" and "2000 run 0" were
    # 2.8M instructions apart)
    width = len(str(collections))
    jobs = [["-m", "firmware_py.selftest_cycle", str(n), "run", "0" * width] for n in cycles]
    jobs.append(["-m", "firmware_py.selftest_cycle", str(long), "run", str(collections)])
    jobs += [[str(PYSTONE), str(n)] for n in loops]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as pool:  # counts, not times: two at once change none of them
        distribution = pool.submit(cycle_distribution, window)  # the longest first
        counted = list(pool.map(_instructions, jobs))
        distributed = distribution.result()
    runs, collected, stones = counted[:2], counted[2], counted[3:]
    collect = (collected - runs[1]) / collections
    cycle = (runs[1] - runs[0]) / (long - short) - collect / GC_EVERY
    return {"cycle_instructions": cycle, "gc_collect_instructions": collect,
            "pystone_instructions": (stones[1] - stones[0]) / (3 * (loops[1] - loops[0])),  # 3 runs of LOOPS
            **distributed}


def _events(args: list[str]) -> dict[str, int]:
    """callgrind's totals of `micropython ARGS` with its cache and branch simulation (events Ir, Dr, Dw, I1mr,
    D1mr, D1mw, ILmr, DLmr, DLmw, Bc, Bcm, Bi, Bim: instructions, data reads and writes, their L1 and last-level
    misses, conditional and indirect branches and their mispredictions)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cg.out"
        firmware.run("micropython", args, 900, check=True, extra_env={"PYTHONHASHSEED": "0"},
                     prefix=("valgrind", "--tool=callgrind", "--cache-sim=yes", "--branch-sim=yes",
                             f"--callgrind-out-file={out}"))
        names: list[str] = []
        for line in out.read_text().splitlines():
            if line.startswith("events:"):
                names = line.split()[1:]
            elif line.startswith("totals:"):
                return dict(zip(names, map(int, line.split()[1:]), strict=True))
    raise ValueError(f"callgrind: no event totals for {args}")


def cache_model(cycles: tuple[int, int] = (300, 600), loops: tuple[int, int] = (300, 600)) -> dict | None:
    """Why the timed projection and the counted one differ: for a steady cycle and for a pystone loop, callgrind's
    model of this host's caches and branch predictor (its L1 sizes), per 1000 instructions: `i1_misses`,
    `d1_misses` (reads and writes), `ll_misses` (last level) and `mispredicts` (conditional and indirect), each the
    difference of two runs of different lengths (start-up cancels). A miss in L1 costs a superscalar host ~10
    cycles of stall; an RP2040 or an ESP32, its heap in SRAM without a data cache, has none to miss. None without
    valgrind."""
    import shutil
    from concurrent.futures import ThreadPoolExecutor

    if shutil.which("valgrind") is None:
        return None
    jobs = [["-m", "firmware_py.selftest_cycle", str(n), "run", "0"] for n in cycles] \
        + [[str(PYSTONE), str(n)] for n in loops]
    with ThreadPoolExecutor(2) as pool:
        c0, c1, p0, p1 = pool.map(_events, jobs)

    def rates(a: dict[str, int], b: dict[str, int]) -> dict[str, float]:
        d = {k: b[k] - a[k] for k in a}
        per_k = 1000 / d["Ir"]
        return {"instructions": d["Ir"], "i1_misses": d["I1mr"] * per_k, "d1_misses": (d["D1mr"] + d["D1mw"]) * per_k,
                "ll_misses": (d["ILmr"] + d["DLmr"] + d["DLmw"]) * per_k, "mispredicts": (d["Bcm"] + d["Bim"]) * per_k}

    cycle, stone = rates(c0, c1), rates(p0, p1)
    cycle["instructions"] /= cycles[1] - cycles[0]
    stone["instructions"] /= 3 * (loops[1] - loops[0])  # mp_pystone: 3 runs of LOOPS
    return {"cycle": cycle, "pystone": stone}


def cache_lines(model: dict, figures: dict | None = None) -> list[str]:
    """The cache model as lines of text; with the timed and counted figures of the same run, the rate (instructions
    a microsecond) at which this host ran the median cycle against the rate at which it ran pystone
    (host_rate_ratio)."""
    c, p = model["cycle"], model["pystone"]
    lines = ["callgrind's cache and branch model of this host, per 1000 instructions (cycle / pystone): L1 instruction "
             f"misses {c['i1_misses']:.2f} / {p['i1_misses']:.2f}, L1 data misses {c['d1_misses']:.2f} / "
             f"{p['d1_misses']:.2f}, last-level misses {c['ll_misses']:.3f} / {p['ll_misses']:.3f}, mispredicted "
             f"branches {c['mispredicts']:.1f} / {p['mispredicts']:.1f}"]
    counts = (figures or {}).get("instructions")
    if counts and figures.get("cycle_median_pystones"):
        ratio = host_rate_ratio(figures)
        lines.append(f"this host ran the cycle at {ratio:.2f} of pystone's instructions per microsecond: a median "
                     f"cycle projected by time is {1 / ratio:.2f}x the one projected by count")
    return lines


def host_rate_ratio(figures: dict) -> float:
    """The host's instructions a microsecond in the median cycle over those in pystone: the median cycle in pystones
    by count over the same in pystones by time (each run's cycle at the pystone rate measured around it)."""
    counts = figures["instructions"]
    return counts["cycle_median_instructions"] / counts["pystone_instructions"] / figures["cycle_median_pystones"]


def cycle_distribution(window: int = 1000) -> dict:
    """Each of `window` steady cycles counted on its own (selftest_cycle's `marked` run: callgrind dumps its count
    at a marker call after each cycle), so the p99 is measured, not assumed: cycle_median_instructions,
    cycle_p99_instructions and cycle_max_instructions over the cycles without the scheduled collection (the p99
    is the value below which 99 % of them lie, as the timed p99), gc_cycle_instructions (a cycle that ends with
    it), and slow_cycles: what the slowest 1 % did, [{"instructions", "frames", "filled", "samples",
    "imu_requests"}] (frames sent, a frame's fields filled, heading samples taken, IMU requests: 2 when it also read
    the calibration), slowest first. A 1000-cycle window is 10 s of swimming: 100 TELEMETRY frames, 10 heartbeats,
    10 calibration reads, the fakes' 10 tail beats."""
    import tempfile

    if window < 100:
        raise ValueError("window: at least 100 cycles (the p99 is the slowest 1 %)")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cg.out"
        proc = firmware.run("micropython", ["-m", "firmware_py.selftest_cycle", str(window), "marked"], 900,
                            check=True, extra_env={"PYTHONHASHSEED": "0"},
                            prefix=("valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                                    "--dump-before=gc_isenabled"))
        dumps = sorted(Path(tmp).glob("cg.out.*"), key=lambda p: int(p.suffix[1:]))
        # dump k holds what ran since dump k - 1: the first, the start and the warm-up; then one cycle each
        counts = [callgrind_total(p) for p in dumps[1:]]
    done = [line.split()[1:] for line in proc.stdout.splitlines() if line.startswith("cycle ")]
    if len(counts) != window or len(done) != window:
        raise ValueError(f"callgrind: {len(counts)} cycle counts for {window} cycles (a micropython without its "
                         "symbols has no gc_isenabled to dump at)")
    cycles = [(n, *map(int, fields[1:])) for n, fields in zip(counts, done, strict=True)]
    steady = sorted((c for c in cycles if not c[5]), reverse=True)
    collected = [c[0] for c in cycles if c[5]]
    quantile = sorted(c[0] for c in steady)
    p99 = quantile[min(len(quantile) - 1, int(0.99 * len(quantile)))]
    slow = [c for c in steady if c[0] >= p99]
    return {"cycle_median_instructions": statistics.median(quantile), "cycle_p99_instructions": p99,
            "cycle_max_instructions": quantile[-1], "window_cycles": window,
            "gc_cycle_instructions": statistics.median(collected) if collected else None,
            "slow_cycles": [{"instructions": n, "frames": f, "filled": filled, "samples": s, "imu_requests": i}
                            for n, f, filled, s, i, _ in slow]}


def project_instructions(counts: dict, figures: dict) -> None:
    """Each board's mean, p99 and collection cycle in ms from the instruction counts (in `figures`)."""
    figures["instructions"] = counts
    per_stone = counts["pystone_instructions"]
    for name, (_, rate) in BOARDS.items():
        if name in figures["boards"]:
            board = figures["boards"][name]
            board["cycle_ms_by_instructions"] = counts["cycle_instructions"] / per_stone / rate * 1000
            board["cycle_p99_ms_by_instructions"] = counts["cycle_p99_instructions"] / per_stone / rate * 1000
            board["period_share_by_instructions"] = board["cycle_p99_ms_by_instructions"] * 1000 / PERIOD_US
            board["gc_cycle_ms_by_instructions"] = (counts["cycle_instructions"] + counts["gc_collect_instructions"]) \
                / per_stone / rate * 1000


def measure_imports() -> dict:
    """The heap the firmware's code takes on the unix port (firmware_py.selftest_imports): `imports` [(module,
    bytes)] in preload order, imports_kib, qstr_count and qstr_kib (the names interned at run time), and
    firmware_object_kib (one Firmware, its parts and buffers); total_kib = imports + object. The package's own
    import comes first (it interns the firmware's string constants), measured from before it loads."""
    out = _output(["-c", _IMPORTS_SCRIPT], timeout_s=120)
    imports, values, qstr = [], {}, []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "import":
            imports.append((parts[1], int(parts[2])))
        elif len(parts) == 2 and parts[1].isdigit():
            values[parts[0]] = int(parts[1])
        elif line.startswith("qstr pool:"):
            qstr.append({k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)})
    if len(qstr) != 3 or "imports_bytes" not in values or not imports or imports[0][0] != "firmware_py":
        raise ValueError("selftest_imports: unexpected output: " + out[-300:])
    package = imports[0][1]
    return {"imports": imports, "imports_kib": (package + values["imports_bytes"]) / 1024,
            "qstr_count": qstr[-1]["n_qstr"] - qstr[0]["n_qstr"],
            "qstr_kib": (qstr[-1]["n_total_bytes"] - qstr[0]["n_total_bytes"]) / 1024,
            "firmware_object_kib": values["firmware_object_bytes"] / 1024,
            "total_kib": (package + values["total_bytes"]) / 1024}


# the package's import measured from before it (selftest_imports is a module of it), then selftest_imports
_IMPORTS_SCRIPT = """import gc, micropython
gc.collect()
micropython.qstr_info()
a = gc.mem_alloc()
import firmware_py
gc.collect()
print("import firmware_py", gc.mem_alloc() - a)
from firmware_py import selftest_imports
selftest_imports.main()
"""


def imports_table(figures: dict) -> list[str]:
    lines = [f"heap of the firmware's code on the unix port (64-bit objects): imports {figures['imports_kib']:.1f} KiB "
             f"(of which {figures['qstr_count']} interned names, {figures['qstr_kib']:.1f} KiB), one Firmware object "
             f"{figures['firmware_object_kib']:.1f} KiB, total {figures['total_kib']:.1f} KiB",
             f"{'module':<34} {'KiB':>6}   (with any growth of the name pool it set off: the pool doubles)"]
    for name, size in sorted(figures["imports"], key=lambda row: -row[1]):
        lines.append(f"{name:<34} {size / 1024:>6.1f}")
    return lines


def table(figures: dict, boards: list[str] | None = None) -> list[str]:
    lines = [f"control cycle on the unix port: median {figures['cycle_median_us']:.0f} us, p99 "
             f"{figures['cycle_p99_us']:.0f} us (runs: {', '.join(f'{v:.0f}' for v in figures['runs_median_us'])})",
             f"the cycles that end with the scheduled gc.collect() (1 in {figures['gc_every_cycles']:.0f}): median "
             f"{figures['gc_cycle_median_us']:.0f} us; the others' p99 {figures['cycle_p99_without_gc_us']:.0f} us; "
             f"the slowest cycle {figures['cycle_max_us']:.0f} us",
             f"allocated per cycle: {figures['alloc_bytes_per_cycle']:.0f} B; heap peak in use "
             f"{figures['heap_peak_kib']:.0f} KiB; pystones on this machine, before and after each cycle run: "
             f"{', '.join(f'{v / 1000:.0f}k' for v in figures['host_pystones_runs'])}/s",
             *([f"after {figures['soak_cycles'] / 360_000:.2f} h of swimming: heap in use "
                f"{figures['soak_heap_in_use_kib']:.0f} KiB, largest free block "
                f"{figures['largest_free_block_kib']:.0f} KiB (of a 512 KiB heap)"]
               if "soak_cycles" in figures else []),
             f"{'board':<22} {'pystone/s':>9} {'median ms':>10} {'p99 ms':>8} {'of 10 ms':>9} {'p99 w/o gc ms':>14} "
             f"{'gc cycle ms':>12}"]
    for name, b in figures["boards"].items():
        if boards and name not in boards:
            continue
        lines.append(f"{b['label']:<22} {b['pystones_per_s']:>9.0f} {b['cycle_median_ms']:>10.2f} "
                     f"{b['cycle_p99_ms']:>8.2f} {100 * b['period_share']:>8.0f}% "
                     f"{b['cycle_p99_without_gc_ms']:>14.2f} {b['gc_cycle_ms']:>12.2f}")
    counts = figures.get("instructions")
    if counts:
        slow = counts["slow_cycles"]
        k = {key: value / 1000 for key, value in counts.items() if key.endswith("_instructions") and value}
        lines.append(f"by instruction count (callgrind, no timing noise): a cycle {k['cycle_instructions']:.1f}k "
                     f"instructions (mean); of {counts['window_cycles']} cycles counted one by one, median "
                     f"{k['cycle_median_instructions']:.1f}k, p99 {k['cycle_p99_instructions']:.1f}k, max "
                     f"{k['cycle_max_instructions']:.1f}k; the scheduled gc.collect() "
                     f"+{k['gc_collect_instructions']:.1f}k; a pystone {k['pystone_instructions']:.2f}k")
        kinds: dict[str, list[int]] = {}
        for c in slow:
            what = ", ".join([f"{c['frames']} frame{'s' if c['frames'] != 1 else ''} sent"] * bool(c["frames"])
                             + ["a frame filled"] * bool(c["filled"]) + ["a heading sample"] * bool(c["samples"])
                             + ["the IMU calibration read"] * (c["imu_requests"] > 1)) or "no slow job"
            kinds.setdefault(what, []).append(c["instructions"])
        lines.append(f"the slowest 1 % ({len(slow)} cycles): " + "; ".join(
            f"{len(v)} x {min(v) / 1000:.0f}-{max(v) / 1000:.0f}k ({what})" for what, v in kinds.items()))
        lines.append(f"{'board':<22} {'cycle ms':>9} {'of 10 ms':>9} {'p99 ms':>9} {'of 10 ms':>9} "
                     f"{'gc cycle ms':>12}")
        for name, b in figures["boards"].items():
            if (boards and name not in boards) or "cycle_ms_by_instructions" not in b:
                continue
            lines.append(f"{b['label']:<22} {b['cycle_ms_by_instructions']:>9.2f} "
                         f"{10 * b['cycle_ms_by_instructions']:>8.0f}% "
                         f"{b['cycle_p99_ms_by_instructions']:>9.2f} "
                         f"{100 * b['period_share_by_instructions']:>8.0f}% "
                         f"{b['gc_cycle_ms_by_instructions']:>12.2f}")
    if figures.get("cache_model"):
        lines.extend(cache_lines(figures["cache_model"], figures))
    return lines
