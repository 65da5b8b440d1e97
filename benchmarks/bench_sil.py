"""Whole-stack figures: lockstep real-time factor of `forward` with the firmware under MicroPython (boot
excluded and included) and where its wall time goes (firmware, servo requests, physics, IMU, pty I/O); the
firmware's instructions per lockstep control cycle (callgrind: the same count on every run, whatever the
machine is doing; needs valgrind); command latency in real-time mode (SDK call -> the emulated servo's goal
register changes), median and p99 over 20 commands.

    python benchmarks/bench_sil.py
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import host_sdk  # noqa: E402
from hil_sim import firmware_bench  # noqa: E402
from hil_sim.sil import LockstepSil, load_compiled  # noqa: E402

# where the simulator's wall time goes while it swims (each part timed around its calls, after boot); the
# firmware's part is the sim side waiting for its next request or handing the clock reply over (the woken
# firmware may run on that write's time slice)
PARTS = ("firmware", "servo requests", "servo + plant physics", "IMU", "pty and FIFO I/O")


def lockstep_rtf() -> tuple[float, float, dict[str, float]]:
    """(swimming RTF, RTF with the firmware's boot, {part: share of the swimming wall time})."""
    spent = dict.fromkeys(PARTS, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        with LockstepSil(tmp) as sil:
            sil.run_until(1.5)
            boot = time.monotonic() - t0
            sil.command("SWIM", token=1, freq_mhz=1000)
            clock = sil.clock_link

            def timed(obj: object, name: str, part: str) -> None:
                call = getattr(obj, name)

                def run(*args):
                    start = time.perf_counter()
                    try:
                        return call(*args)
                    finally:
                        spent[part] += time.perf_counter() - start
                setattr(obj, name, run)

            timed(clock, "wait_readable", "firmware")
            timed(clock, "write", "firmware")
            timed(clock, "read", "pty and FIFO I/O")
            timed(sil.bus, "feed", "servo requests")
            timed(sil.bus, "advance", "servo + plant physics")
            timed(sil.imu, "feed", "IMU")
            timed(sil.imu, "advance", "IMU")
            for link in sil.links.values():
                for name in ("read", "write", "write_some", "settle"):
                    timed(link, name, "pty and FIFO I/O")
            t1 = time.monotonic()
            sil.run_until(12.5)
            swim = time.monotonic() - t1
    return 11.0 / swim, 12.5 / (boot + swim), {part: v / swim for part, v in spent.items()}


def firmware_instructions_per_cycle(cycles: int = 200, commands: int = 0) -> float | None:
    """User-space instructions the firmware process executes per control cycle while swimming (callgrind,
    instrumented only over `cycles` cycles after 3 s of sim time); with `commands`, a host first changes the beat
    that often, 0.1 s apart, as an operator does (what a command leaves in the heap stays there until the next
    scheduled collection: the cycle's cost must not depend on it); None without valgrind."""
    if shutil.which("valgrind") is None or shutil.which("callgrind_control") is None:
        return None
    import hil_sim.sil as sil_module

    plain = sil_module.firmware_command

    def under_callgrind(*args, **kwargs):
        cmd, env = plain(*args, **kwargs)
        return ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}/cg.%p",
                *cmd], env

    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as out:
        sil_module.firmware_command = under_callgrind
        try:
            with LockstepSil(tmp) as sil:
                sil.run_until(1.5, timeout_s=600)
                for k in range(commands):
                    sil.command("SWIM", token=100 + k, freq_mhz=900 + 10 * (k % 5))
                    sil.run_until(1.5 + 0.1 * (k + 1), timeout_s=600)
                sil.command("SWIM", token=1, freq_mhz=1000)
                sil.run_until(max(3.0, 1.6 + 0.1 * commands), timeout_s=600)
                pid = str(sil.proc.pid)
                subprocess.run(["callgrind_control", "-i", "on", pid], capture_output=True, timeout=60)
                sil.run_until(max(3.0, 1.6 + 0.1 * commands) + cycles / 100, timeout_s=600)
                subprocess.run(["callgrind_control", "-i", "off", pid], capture_output=True, timeout=60)
                subprocess.run(["callgrind_control", "-d", pid], capture_output=True, timeout=60)
        finally:
            sil_module.firmware_command = plain
        total = sum(firmware_bench.callgrind_total(path) for path in Path(out).iterdir())
    return total / cycles


def command_latency() -> list[float]:
    lat = []
    with host_sdk.connect("sim://?realtime=1") as fish:
        servo = fish.sim.bus.servos[0]
        fish.swim(0.5)
        fish.wait(1.0)
        for k in range(20):
            freq = 0.6 + 0.05 * (k % 2)
            goal = round(60 * freq / 0.229)
            seen: list[float] = []

            def watch(goal: int = goal, seen: list[float] = seen) -> None:
                end = time.monotonic() + 2
                while time.monotonic() < end and not seen:
                    if servo.table.get("GOAL_VELOCITY") == goal:
                        seen.append(time.monotonic())
                    time.sleep(0.0002)

            watcher = threading.Thread(target=watch)
            watcher.start()
            t0 = time.monotonic()
            fish.swim(freq)
            watcher.join()
            if seen:
                lat.append((seen[0] - t0) * 1e3)
            fish.wait(0.2)
    return lat


def main() -> int:
    load_compiled()  # numba's compiled plant and the tables, once a process, as `sim run` loads them before its clock
    runs = [lockstep_rtf() for _ in range(3)]
    swim = statistics.median(r[0] for r in runs)
    print(f"lockstep forward, firmware on MicroPython: {swim:.1f}x real time swimming (runs "
          f"{', '.join(f'{r[0]:.1f}' for r in runs)}), {statistics.median(r[1] for r in runs):.1f}x with boot "
          f"(target 30x, aim 50x); {1e4 / swim:.0f} us of wall time per 10 ms control cycle")
    shares = {part: statistics.median(r[2][part] for r in runs) for part in PARTS}
    shares["the rest (lockstep bookkeeping)"] = max(0.0, 1.0 - sum(shares.values()))
    print("  where it goes (median share of the swimming wall time, and us per cycle):")
    for part, share in shares.items():
        print(f"    {part:<32} {100 * share:5.1f} %  {share * 1e4 / swim:6.0f} us")
    instructions = firmware_instructions_per_cycle()
    if instructions is None:
        print("firmware instructions per lockstep cycle: valgrind not installed")
    else:
        after = firmware_instructions_per_cycle(commands=21)
        print(f"firmware instructions per lockstep control cycle while swimming (callgrind, user space): "
              f"{instructions / 1e3:.1f}k; after a host's 21 commands: {after / 1e3:.1f}k")
    lat = command_latency()
    lat.sort()
    print(f"real-time command latency (SDK call -> servo goal register): median "
          f"{statistics.median(lat):.1f} ms, p99 {lat[min(len(lat) - 1, int(0.99 * len(lat)))]:.1f} ms over "
          f"{len(lat)} commands (target: one control period + 5 ms = 15 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
