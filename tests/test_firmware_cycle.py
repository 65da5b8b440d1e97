"""The control cycle under the MicroPython unix port with in-memory servo/IMU fakes: allocation per cycle
and heap growth (timing is a benchmark: benchmarks/bench_firmware.py)."""

from __future__ import annotations

import random

from firmware_py import framing, loops

from .helpers import run_micropython


def test_no_heap_growth_over_10000_cycles_and_bounded_allocation():
    proc = run_micropython("-m", "firmware_py.selftest_cycle", "10000", heapsize="512K", timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    values = dict(line.split(maxsplit=1) for line in proc.stdout.splitlines() if " " in line)
    assert int(values["cycles"]) == 10000
    assert int(values["heap_growth_bytes"]) <= 1024  # nothing accumulates
    # the budget is 64 B; the cycle is integer arithmetic, the heading sample's path too (before, each
    # sample, once per tail beat, made ~800 B of floats; before the fixed-point cycle, every cycle allocated)
    assert int(values["alloc_bytes_per_cycle"]) == 0
    assert int(values["alloc_cycles"]) == 0  # not one of alloc_window_cycles cycles allocates under heap_lock
    assert values["mode"].startswith("1 faults 0")  # still swimming symmetric, no fault


def _micropython_lines(tmp_path, name: str, source: str) -> list[str]:
    """Run `source` as tmp_path/name under MicroPython (the checkout's firmware_py): the lines it printed."""
    script = tmp_path / name
    script.write_text(source)
    proc = run_micropython(str(script))
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split("\n")[:-1]


def test_viper_crc_equals_the_bytecode_crc_under_micropython(tmp_path):
    rng = random.Random(3)
    cases = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60))) for _ in range(50)]
    lines = _micropython_lines(tmp_path, "crc.py", (
        "from firmware_py import framing, loops\n"
        f"cases = {cases!r}\n"
        "assert framing.crc16 is not loops.crc16, 'viper CRC not in use'\n"
        "for c in cases:\n"
        "    b = bytearray(c)\n"
        "    h = len(b) // 2\n"  # continued from the first half's CRC: the same as in one go
        "    print(framing.crc16(b, 0, len(b), 0), loops.crc16(b, 0, len(b), 0),\n"
        "          framing.crc16(b, h, len(b), framing.crc16(b, 0, h, 0)))\n"
    ))
    assert len(lines) == 50
    for c, line in zip(cases, lines, strict=True):
        a, b, continued = map(int, line.split())
        assert a == b == continued == loops.crc16(c, 0, len(c), 0)


def test_viper_copy_and_unstuff_equal_the_bytecode_loops_under_micropython(tmp_path):
    """The receivers' viper byte loops (compaction, header copy, DYNAMIXEL unstuffing) give what the bytecode
    fallbacks give, on packets full of FF FF FD runs."""
    rng = random.Random(5)
    cases = [bytes(rng.choice((0xFF, 0xFD, 0x00, rng.randrange(256))) for _ in range(rng.randrange(3, 80)))
             for _ in range(60)]
    lines = _micropython_lines(tmp_path, "loops.py", (
        "from firmware_py import dxl2, framing, loops\n"
        f"cases = {cases!r}\n"
        "assert dxl2.unstuff_copy is not loops.unstuff_copy, 'viper unstuff not in use'\n"
        "assert framing.copy_bytes is not loops.copy_bytes, 'viper copy not in use'\n"
        "for c in cases:\n"
        "    src = bytearray(c)\n"
        "    a = bytearray(100)\n"
        "    b = bytearray(100)\n"
        "    na = dxl2.unstuff_copy(src, 1, len(src), a, 3)\n"
        "    nb = loops.unstuff_copy(src, 1, len(src), b, 3)\n"
        "    ca = bytearray(src)\n"
        "    cb = bytearray(src)\n"
        "    framing.copy_bytes(ca, 2, len(ca), ca, 0)\n"
        "    loops.copy_bytes(cb, 2, len(cb), cb, 0)\n"
        "    print(na == nb and a == b and ca == cb, na)\n"
    ))
    assert len(lines) == 60 and all(line.startswith("True") for line in lines), lines
    assert any(int(line.split()[1]) < len(c) - 1 for line, c in zip(lines, cases, strict=True))  # some were stuffed


def test_viper_reads_equal_the_bytecode_reads_under_micropython(tmp_path):
    """u16, i16 and i32 (a status's present values) in viper give what their bytecode twins give, on random bytes
    and on each sign's edges."""
    rng = random.Random(9)
    cases = [bytes(rng.choice((0x00, 0x7F, 0x80, 0xFF, rng.randrange(256))) for _ in range(6)) for _ in range(80)]
    lines = _micropython_lines(tmp_path, "reads.py", (
        "from firmware_py import dxl2, loops\n"
        f"cases = {cases!r}\n"
        "assert dxl2.i32 is not loops.i32 and dxl2.u16 is not loops.u16, 'viper reads not in use'\n"
        "for c in cases:\n"
        "    b = bytearray(c)\n"
        "    print(dxl2.u16(b, 1), loops.u16(b, 1), dxl2.i16(b, 2), loops.i16(b, 2), dxl2.i32(b, 1), loops.i32(b, 1))\n"
    ))
    assert len(lines) == 80
    for c, line in zip(cases, lines, strict=True):
        u, u_b, s16, s16_b, s32, s32_b = map(int, line.split())
        assert (u, s16, s32) == (u_b, s16_b, s32_b) == (int.from_bytes(c[1:3], "little"),
                                                         int.from_bytes(c[2:4], "little", signed=True),
                                                         int.from_bytes(c[1:5], "little", signed=True))


def _steady_functions(cycles: int = 300, min_rate: float = 0.1) -> dict[tuple[str, str], float]:
    """{(module path, qualified name): calls per cycle} of the firmware's functions a swimming cycle on the fakes
    calls at least `min_rate` times a cycle (telemetry's 10 Hz included, a tail beat's 1 Hz not), on CPython."""
    import sys
    from collections import Counter
    from pathlib import Path

    from firmware_py.selftest_cycle import next_period, swimming_fish

    fish, hal = swimming_fish()
    package = Path(framing.__file__).resolve().parent
    calls: Counter[tuple[str, str]] = Counter()

    def profile(frame, event, arg):
        if event == "call":
            path = Path(frame.f_code.co_filename)
            if path.is_relative_to(package):
                calls[(path.relative_to(package).with_suffix("").as_posix(), frame.f_code.co_qualname)] += 1

    sys.setprofile(profile)
    try:
        for _ in range(cycles):
            next_period(hal.clock)
            fish.link.host_silent_ms = 0
            fish.step(0.01)
    finally:
        sys.setprofile(None)
    assert fish.scheduler.mode == 1 and not fish.failsafe.flags()
    return {key: n / cycles for key, n in calls.items() if n / cycles >= min_rate}


# Functions of the steady cycle allowed a heap frame: none now (each split of a wide function into ones of 11
# words or less, or each local dropped, was measured: lockstep instructions a cycle and the heading scenario's
# least heap, `crankfish sim run heading --heap-kib N`). Add one only with its figures.
HEAP_FRAMES_ACCEPTED: set[tuple[str, str]] = set()


def test_the_steady_cycle_calls_no_function_whose_frame_is_on_the_heap():
    """MicroPython allocates a call's frame on the GC heap when its locals, value stack and exception handlers
    exceed 11 words (hil_sim.mpy_frames): a first-fit scan from the lowest free block, so its cost grows with what
    the heap holds (with a low-heap reserve for such frames and a host sending commands, a lockstep cycle went from
    406.3k to 441.5k instructions; without any, 418.0k either way). Every function a swimming cycle calls, as
    compiled for the SIL (mpy-cross, the firmware's build), fits in 11, but for HEAP_FRAMES_ACCEPTED (which must
    still be called, and still need the heap)."""
    from pathlib import Path

    from hil_sim import mpy_frames
    from hil_sim.firmware import compiled_root

    package = Path(framing.__file__).resolve().parent
    steady = _steady_functions()
    # the fakes too: they are the benchmark's instrument (a heap frame in FakeServos.send cost ~12k instructions a
    # call, charged to the firmware's cycle); `loops` holds the fallbacks of the viper loops MicroPython runs
    # (test_viper_* above); gen/fast_pack is native code (its frame is on the C stack); the lockstep clock's round
    # trip is the SIL's, a few times a cycle
    steady = {key: rate for key, rate in steady.items()
              if not key[0].startswith(("selftest", "gen/fast_pack", "loops"))}
    steady[("hal/unix", "LockstepClock._sync")] = 3.0
    assert len(steady) > 40, steady  # the profile saw the cycle
    assert HEAP_FRAMES_ACCEPTED <= set(steady), HEAP_FRAMES_ACCEPTED - set(steady)  # the list does not rot
    heap, fits = [], []
    for (module, name), rate in sorted(steady.items()):
        found = mpy_frames.frames(compiled_root() / "firmware_py" / f"{module}.mpy", package / f"{module}.py")
        assert name in found, (module, name, sorted(found))
        code = found[name]
        if code.on_heap and (module, name) not in HEAP_FRAMES_ACCEPTED:
            heap.append(f"{module}.{name}: {code.n_state} + 3 x {code.n_exc_stack} words, {rate:.2f} a cycle")
        if not code.on_heap and (module, name) in HEAP_FRAMES_ACCEPTED:
            fits.append(f"{module}.{name} fits in {code.frame_words} words now: take it off HEAP_FRAMES_ACCEPTED")
    assert not heap, "\n".join(heap)
    assert not fits, "\n".join(fits)


def test_mpy_frames_reads_a_function_frame(tmp_path):
    """The prelude reader on a module mpy-cross compiles here: the sizes grow with the locals, a try block
    counts its handler, and each raw code is found by its lines."""
    import subprocess

    from hil_sim import mpy_frames
    from protocol.toolchain import HOST_MARCH, find_tool

    source = tmp_path / "m.py"
    source.write_text(
        "def small(a):\n"
        "    return a + 1\n\n\n"
        "class K:\n"
        "    def wide(self, a, b, c, d, e, f, g, h, i, j):\n"
        "        return a + b + c + d + e + f + g + h + i + j\n\n"
        "    def guarded(self, a):\n"
        "        try:\n"
        "            return a()\n"
        "        except OSError:\n"
        "            return None\n"
    )
    mpy_cross = find_tool("mpy-cross")
    assert mpy_cross is not None  # a test dependency (pyproject)
    subprocess.run([mpy_cross, f"-march={HOST_MARCH}", "-o", str(tmp_path / "m.mpy"), str(source)], check=True,
                   timeout=60)
    found = mpy_frames.frames(tmp_path / "m.mpy", source)
    assert set(found) == {"small", "K.wide", "K.guarded"}
    assert not found["small"].on_heap and found["small"].n_state <= 4
    assert found["K.wide"].on_heap and found["K.wide"].n_state >= 12
    assert found["K.guarded"].n_exc_stack == 1


_FAST_POLL_SCRIPT = """
import random
from firmware_py import dxl2, framing, loops
from firmware_py.dxl2_full import FullEncoder

print(dxl2.dxl_frame_at is not loops.dxl_frame_at)


class General(dxl2.Dxl2Receiver):
    poll = framing.FrameReceiver.poll  # the general way only


random.seed(11)
enc = FullEncoder(200)
agree = 0
frames = 0
for trial in range(150):
    stream = bytearray()
    for part in range(random.getrandbits(3) + 1):
        kind = random.getrandbits(3)
        params = bytes(random.choice((0xFF, 0xFD, 0, random.getrandbits(8))) for _ in range(random.getrandbits(5)))
        n = enc.status(random.choice((1, 2, 7)), random.getrandbits(8) & 0x81, params, len(params))
        packet = bytearray(enc.buf[:n])
        if kind == 3:
            packet[4] = 253  # no such ID
        elif kind == 0:
            packet[random.getrandbits(8) % n] ^= 1 << random.getrandbits(3)  # a flipped bit
        elif kind == 1:
            packet = packet[:random.getrandbits(8) % n]  # cut short
        elif kind == 2:
            packet = bytes(random.choice((0xFF, 0xFD, 0, 5)) for _ in range(random.getrandbits(4)))  # garbage
        stream += packet
    a = dxl2.Dxl2Receiver(64, 16)
    b = General(64, 16)
    got = []
    k = 0
    while k <= len(stream):
        step = 1 + random.getrandbits(4)
        chunk = stream[k:k + step]
        for rx in (a, b):
            rx.feed(chunk)
        k += step
        idle = k > len(stream)
        while True:
            na = a.poll_packet(idle)
            nb = b.poll_packet(idle)
            same = na == nb and a.packet[:na] == b.packet[:nb] and a.id == b.id and a.error == b.error
            got.append(same)
            if not na or not same:
                break
            frames += 1
    agree += all(got) and (a.frames, a.crc_errors, a.garbage_bytes) == (b.frames, b.crc_errors, b.garbage_bytes)
print(agree, frames)
"""


def test_the_receivers_fast_path_takes_what_the_general_path_takes():
    """Dxl2Receiver.poll takes a whole valid packet at the read position in one call (viper dxl_frame_at, or its
    bytecode twin) and leaves everything else to FrameReceiver.poll: on 150 streams of statuses, flipped bits,
    cut packets and garbage fed in random chunks, both give the same packets and the same counters, under the
    SIL's build (viper) and on CPython (the bytecode twin)."""
    from hil_sim import firmware

    from .helpers import run_cpython

    for proc in (firmware.run("micropython", ["-c", _FAST_POLL_SCRIPT]), run_cpython("-c", _FAST_POLL_SCRIPT)):
        assert proc.returncode == 0, proc.stderr
        uses_viper, agree, frames = proc.stdout.split()
        assert agree == "150" and int(frames) > 200, proc.stdout
    assert uses_viper == "False"  # the last run: CPython, the bytecode twin
    assert firmware.run("micropython", ["-c", _FAST_POLL_SCRIPT]).stdout.split()[0] == "True"
