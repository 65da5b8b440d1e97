"""The control cycle measured on a real board: the firmware's cycle self-test (firmware_py.selftest_cycle, the fake
servos and IMU in memory) and the pystone benchmark the projections use (hil_sim/mp_pystone.py), run on the board
with mpremote, from a folder of this host mounted on it (nothing is written to the board's flash).

This is what settles a projection (hil_sim/firmware_bench.py): the board's own cycle and its own pystone rate, in
the same session. `crankfish bench firmware --device PORT` prints it."""

from __future__ import annotations

import re
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

import firmware_py
from firmware_py.modes import MODE_SYMMETRIC
from hil_sim.firmware_bench import BOARDS, PERIOD_US, PYSTONE, key_values, summarise
from protocol.toolchain import StageError, find_tool, stage_firmware

MARK = "crankfish-bench"  # the line the board prints before each part's output
DEVICE_CYCLES = 2000  # a cycle run: its times take 4 bytes each of the board's heap (10,000 would be 40 KB)
DEVICE_PYSTONE_LOOPS = 2000  # three runs of these: ~5 s on an RP2040 (1,200 pystones/s)


class BoardBenchError(RuntimeError):
    """mpremote failed, or the board's output is not the self-tests': one line saying which."""


def _script(runs: int, cycles: int, soak_cycles: int, loops: int) -> str:
    """What the board runs: a pystone run, then each cycle run followed by another pystone run (as the host's
    method brackets its cycle runs), each part after a MARK line."""
    return f"""import gc, sys
from firmware_py import selftest_cycle as _cycle
def _stones():
    sys.argv[:] = ["mp_pystone", "{loops}"]
    sys.modules.pop("mp_pystone", None)
    gc.collect()
    import mp_pystone
print("{MARK} pystone")
_stones()
for _k in range({runs}):
    print("{MARK} cycle")
    _cycle.main({cycles}, False, {soak_cycles if soak_cycles else 0} if _k == 0 else 0)
    gc.collect()
    print("{MARK} pystone")
    _stones()
print("{MARK} end")
"""


def _parts(out: str) -> list[tuple[str, str]]:
    """The board's output split at the MARK lines: [(part, its text)]."""
    parts: list[tuple[str, list[str]]] = []
    for line in out.splitlines():
        if line.startswith(MARK + " "):
            parts.append((line.split()[1], []))
        elif parts:
            parts[-1][1].append(line)
    return [(name, "\n".join(lines)) for name, lines in parts]


def measure_on_device(port: str, runs: int = 1, cycles: int = DEVICE_CYCLES, soak_cycles: int = 0,
                      resume: bool = False, compile_mpy: bool = False, march: str | None = None,
                      pystone_loops: int = DEVICE_PYSTONE_LOOPS, board: str | None = None,
                      timeout_s: float = 1800) -> dict:
    """The cycle self-test and pystone on the board at `port` (mpremote: `resume` for the unix port, which a soft
    reset would end; `compile_mpy`/`march`: .mpy files for the board's arch, else sources it compiles itself).
    Returns figures in `measure()`'s names, measured rather than projected: cycle_median_us, cycle_p99_us,
    cycle_max_us, cycle_p99_without_gc_us, gc_cycle_median_us, alloc_bytes_per_cycle, heap_peak_kib,
    device_pystones_runs and device_pystones_per_s, cycle_p99_pystones (the p99 cycle in this board's pystones:
    the figure a projection assumes the same on every board), and boards {name: {label, pystones_per_s,
    cycle_median_ms, cycle_p99_ms, period_share, assumed_pystones_per_s}} for this one board (`board`, one of
    BOARDS, names it and says what rate its projection assumes; else "device")."""
    mpremote = find_tool("mpremote")
    if mpremote is None:
        raise BoardBenchError("mpremote is not installed (pip install mpremote)")
    with tempfile.TemporaryDirectory(prefix="crankfish-bench-") as tmp:
        root = Path(tmp)
        try:  # the whole package, self-tests included (a flash leaves them out)
            stage_firmware(Path(firmware_py.__file__).resolve().parent, root, compile_mpy, march, skip=("__pycache__",))
        except StageError as exc:
            raise BoardBenchError(str(exc)) from None
        shutil.copy2(PYSTONE, root / "mp_pystone.py")
        connect = ["connect", port] + (["resume"] if resume else [])
        cmd = [mpremote, *connect, "mount", str(root), "exec", _script(runs, cycles, soak_cycles, pystone_loops)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise BoardBenchError(f"mpremote on {port}: no end within {timeout_s:.0f} s") from None
    parts = _parts(proc.stdout)
    if proc.returncode or not parts or parts[-1][0] != "end":
        text = (proc.stderr.strip() or proc.stdout.strip() or "no output").splitlines()
        raise BoardBenchError(f"mpremote on {port}: {text[-1] if text else 'failed'}")
    stones = [key_values(text).get("pystones_per_s") for name, text in parts if name == "pystone"]
    cycle_texts = [text for name, text in parts if name == "cycle"]
    results = [key_values(text) for text in cycle_texts]
    if len(results) != runs or len(stones) != runs + 1 or None in stones or any("us_p99" not in r for r in results):
        raise BoardBenchError(f"the board at {port} printed {len(results)} cycle runs and {len(stones)} pystone runs "
                              f"(of {runs} and {runs + 1})")
    for text in cycle_texts:  # the fish swam the whole run, no fault (a fault's cycles are not a swimming fish's)
        end = re.search(r"^mode (\d+) faults (\d+)", text, re.M)
        if end is None or end.group(1) != str(MODE_SYMMETRIC) or end.group(2) != "0":
            raise BoardBenchError(f"the fish on the board at {port} did not swim without a fault: "
                                  f"{end.group(0) if end else 'no end line'}")
    return figures_from_device(results, stones, port, board)


def figures_from_device(results: list[dict[str, float]], stones: list[float], port: str,
                        board: str | None = None) -> dict:
    """measure_on_device's figures from the parsed runs (each cycle run between two pystone runs; the first carries
    the soak's figures where it had one): the host's summary (firmware_bench.summarise) and this board's entry."""
    out = summarise(results, stones, results[0] if "soak_heap_in_use_bytes" in results[0] else {})
    out.update(device=port, device_pystones_runs=stones, device_pystones_per_s=statistics.median(stones))
    label, assumed = BOARDS[board] if board else (f"the board at {port}", None)
    out["boards"] = {board or "device": {
        "label": label, "pystones_per_s": out["device_pystones_per_s"], "assumed_pystones_per_s": assumed,
        "cycle_median_ms": out["cycle_median_us"] / 1000, "cycle_p99_ms": out["cycle_p99_us"] / 1000,
        "period_share": out["cycle_p99_us"] / PERIOD_US}}
    return out


def device_table(figures: dict) -> list[str]:
    """The measured figures as lines of text."""
    (_, b), = figures["boards"].items()
    lines = [f"on {b['label']} ({figures['device']}): control cycle median {figures['cycle_median_us']:.0f} us, p99 "
             f"{figures['cycle_p99_us']:.0f} us ({100 * b['period_share']:.1f} % of a 100 Hz period); without the "
             f"scheduled gc.collect() p99 {figures['cycle_p99_without_gc_us']:.0f} us, a cycle with it "
             f"{figures['gc_cycle_median_us']:.0f} us; slowest {figures['cycle_max_us']:.0f} us",
             f"allocated per cycle: {figures['alloc_bytes_per_cycle']:.0f} B; heap peak in use "
             f"{figures['heap_peak_kib']:.0f} KiB; pystones on the board, before and after each cycle run: "
             f"{', '.join(f'{v:.0f}' for v in figures['device_pystones_runs'])}/s",
             f"a p99 cycle takes as long as {figures['cycle_p99_pystones']:.2f} pystones on this board (a projection "
             "assumes the same number on every board: compare `crankfish bench firmware --instructions` on a host)"
             + (f"; the projections assume {b['assumed_pystones_per_s']:.0f} pystones/s for {b['label']}"
                if b["assumed_pystones_per_s"] else "")]
    if "soak_cycles" in figures:
        lines.append(f"after {figures['soak_cycles'] / 360_000:.2f} h of swimming: heap in use "
                     f"{figures['soak_heap_in_use_kib']:.0f} KiB, largest free block "
                     f"{figures['largest_free_block_kib']:.0f} KiB")
    return lines
