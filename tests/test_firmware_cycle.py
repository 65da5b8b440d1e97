"""The control cycle under the MicroPython unix port with in-memory servo/IMU fakes: allocation per cycle
and heap growth (timing is a benchmark: benchmarks/bench_firmware.py)."""

from __future__ import annotations

import random

from firmware_py import framing

from .helpers import run_micropython


def test_no_heap_growth_over_10000_cycles_and_bounded_allocation():
    proc = run_micropython("-m", "firmware_py.selftest_cycle", "10000", heapsize="512K", timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    values = dict(line.split(maxsplit=1) for line in proc.stdout.splitlines() if " " in line)
    assert int(values["cycles"]) == 10000
    assert int(values["heap_growth_bytes"]) <= 1024  # nothing accumulates
    assert int(values["alloc_bytes_per_cycle"]) <= 64  # the budget; the cycle itself is integer arithmetic
    # under heap_lock only the cycles with a heading sample allocate (floats of the control law, once per tail
    # beat: the fakes beat every ~100 cycles); before the fixed-point cycle, every cycle did
    assert 0 < int(values["alloc_cycles"]) <= int(values["alloc_window_cycles"]) // 50
    assert values["mode"].startswith("1 faults 0")  # still swimming symmetric, no fault


def test_viper_crc_equals_the_bytecode_crc_under_micropython(tmp_path):
    rng = random.Random(3)
    cases = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60))) for _ in range(50)]
    script = tmp_path / "crc.py"
    script.write_text(
        "from firmware_py import framing\n"
        f"cases = {cases!r}\n"
        "assert framing.crc16 is not framing.crc16_bytecode, 'viper CRC not in use'\n"
        "for c in cases:\n"
        "    b = bytearray(c)\n"
        "    print(framing.crc16(b, 0, len(b)), framing.crc16_bytecode(b, 0, len(b)))\n"
    )
    proc = run_micropython(str(script))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")[:-1]
    assert len(lines) == 50
    for c, line in zip(cases, lines, strict=True):
        a, b = map(int, line.split())
        assert a == b == framing.crc16_bytecode(c, 0, len(c))
