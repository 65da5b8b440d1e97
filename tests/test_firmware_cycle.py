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
        "assert framing.crc16_byte is not loops.crc16_byte, 'viper CRC step not in use'\n"
        "for c in cases:\n"
        "    b = bytearray(c)\n"
        "    h = len(b) // 2\n"  # continued from the first half's CRC: the same as in one go
        "    s = framing.crc16(b, 0, len(b) - 1, 0)\n"  # and the last byte as one step (fishlink's CRC_EXTRA)
        "    print(framing.crc16(b, 0, len(b), 0), loops.crc16(b, 0, len(b), 0),\n"
        "          framing.crc16(b, h, len(b), framing.crc16(b, 0, h, 0)), framing.crc16_byte(s, b[-1]),\n"
        "          loops.crc16_byte(s, b[-1]))\n"
    ))
    assert len(lines) == 50
    for c, line in zip(cases, lines, strict=True):
        a, b, continued, step, step_bytecode = map(int, line.split())
        assert a == b == continued == step == step_bytecode == loops.crc16(c, 0, len(c), 0)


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



def test_viper_writes_saturate_as_the_bytecode_writes_under_micropython(tmp_path):
    """put_u8, put_u16 and put_i16 (TELEMETRY written where it lies) in viper write what their bytecode twins write,
    saturated to the field's range, for values inside, at and beyond each range (up to +-2**31: a servo's 32-bit
    register), and leave the bytes around them alone."""
    rng = random.Random(11)
    edges = (0, 1, -1, 255, 256, 65535, 65536, 32767, 32768, -32768, -32769, 2**31 - 1, -2**31)
    values = [rng.choice((rng.choice(edges), rng.randrange(-70000, 70000), rng.randrange(-2**31, 2**31)))
              for _ in range(120)]
    lines = _micropython_lines(tmp_path, "writes.py", (
        "from firmware_py import loops, telemetry\n"
        f"values = {values!r}\n"
        "assert telemetry.put_i16 is not loops.put_i16, 'viper writes not in use'\n"
        "for v in values:\n"
        "    out = []\n"
        "    for put in (telemetry.put_u8, loops.put_u8, telemetry.put_u16, loops.put_u16, telemetry.put_i16,\n"
        "                loops.put_i16):\n"
        "        b = bytearray(b'\\xaa' * 5)\n"
        "        put(b, 1, v)\n"
        "        out.append(bytes(b).hex())\n"
        "    print(' '.join(out))\n"
    ))
    assert len(lines) == 120
    for v, line in zip(values, lines, strict=True):
        u8, u8_b, u16, u16_b, s16, s16_b = line.split()
        assert u8 == u8_b == "aa" + f"{min(max(v, 0), 255):02x}" + "aaaaaa"
        assert u16 == u16_b == "aa" + min(max(v, 0), 65535).to_bytes(2, "little").hex() + "aaaa"
        assert s16 == s16_b == "aa" + min(max(v, -32768), 32767).to_bytes(2, "little", signed=True).hex() + "aaaa"


def test_viper_telemetry_angles_and_speeds_are_the_units_conversions_under_micropython(tmp_path):
    """put_pulses_mrad and put_speeds_mradps (TELEMETRY's angles and speeds from the servos' registers, in machine
    words) write what their twins write, which are firmware_py.units' conversions (pulses_to_mrad(wrap_pulses()),
    velocity_lsb_to_mradps saturated to an i16), for registers anywhere in 32 bits, in the sources and in the SIL's
    .mpy build (constants folded); the payload's other bytes untouched."""
    from hil_sim import firmware

    rng = random.Random(13)
    edges = (0, 1, -1, 2047, 2048, -2048, -2049, 4095, 4096, 1366, 1367, -1367, 2**31 - 1, -2**31)
    cases = [tuple(rng.choice((rng.choice(edges), rng.randrange(-5000, 5000), rng.randrange(-2**31, 2**31)))
                   for _ in range(4)) for _ in range(150)]
    script = (
        "from firmware_py import loops, telemetry\n"
        "from firmware_py.units import MRADPS_PER_LSB_NUM\n"
        f"cases = {cases!r}\n"
        "assert telemetry.put_pulses_mrad is not loops.put_pulses_mrad, 'viper angles not in use'\n"
        "for p1, p2, v1, v2 in cases:\n"
        "    out = []\n"
        "    for angle, speeds in ((telemetry.put_pulses_mrad, telemetry.put_speeds_mradps),\n"
        "                          (loops.put_pulses_mrad, loops.put_speeds_mradps)):\n"
        "        b = bytearray(b'\\xaa' * 58)\n"
        "        angle(b, 11, p1, 0)\n"
        "        angle(b, 13, p2, 2048)\n"
        "        speeds(b, v1, v2, MRADPS_PER_LSB_NUM)\n"
        "        out.append(bytes(b).hex())\n"
        "    print(' '.join(out))\n"
    )
    sources = _micropython_lines(tmp_path, "angles.py", script)
    proc = firmware.run("micropython", ["-c", script])
    assert proc.returncode == 0, proc.stderr
    built = proc.stdout.split("\n")[:-1]
    from firmware_py.gen import fishlink_msgs as fl
    from firmware_py.units import pulses_to_mrad, to_i16, velocity_lsb_to_mradps, wrap_pulses

    assert (fl.TELEMETRY_THETA1_MRAD_AT, fl.TELEMETRY_THETA2_MRAD_AT, fl.TELEMETRY_OMEGA1_MRADPS_AT) == (11, 13, 15)
    for (p1, p2, v1, v2), line, line_built in zip(cases, sources, built, strict=True):
        viper, twin = line.split()
        assert line_built == line and viper == twin
        got = fl.Telemetry()
        got.unpack_from(bytes.fromhex(viper), 0)
        assert (got.theta1_mrad, got.theta2_mrad, got.omega1_mradps, got.omega2_mradps) == (
            pulses_to_mrad(wrap_pulses(p1)), pulses_to_mrad(wrap_pulses(p2 - 2048)),
            to_i16(velocity_lsb_to_mradps(v1)), to_i16(velocity_lsb_to_mradps(v2)))
        raw = bytes.fromhex(viper)
        assert raw[:11] == b"\xaa" * 11 and raw[19:] == b"\xaa" * 39


def test_viper_age_add_saturates_where_timebase_says_under_micropython(tmp_path):
    """timebase.age_add is viper's under MicroPython; it and its bytecode twin add and saturate at AGE_MAX_MS (the
    figure the viper version has as a literal)."""
    from firmware_py.timebase import AGE_MAX_MS

    cases = [(0, 0), (5, 10), (AGE_MAX_MS - 11, 10), (AGE_MAX_MS - 10, 10), (AGE_MAX_MS - 1, 1), (AGE_MAX_MS, 10),
             (AGE_MAX_MS - 3, 65535)]
    lines = _micropython_lines(tmp_path, "ages.py", (
        "from firmware_py import loops, timebase, viper\n"
        "assert timebase.age_add is viper.age_add, 'viper age_add not in use'\n"
        f"for a, s in {cases!r}:\n"
        "    print(timebase.age_add(a, s), loops.age_add(a, s))\n"
    ))
    assert [tuple(map(int, line.split())) for line in lines] == [(min(a + s, AGE_MAX_MS),) * 2 for a, s in cases]


def test_viper_ticks_arithmetic_is_the_30_bit_circles_under_micropython(tmp_path):
    """The lockstep and fake clocks' ticks_diff / ticks_add are viper's under MicroPython; they and their bytecode
    twins give a board's time.ticks_diff / ticks_add on the 30-bit circle, across its wrap and at half a circle."""
    circle, half = 1 << 30, 1 << 29
    edges = [0, 1, half - 1, half, half + 1, circle - 1, circle - 2, 12345]
    cases = [(a, b) for a in edges for b in edges]
    lines = _micropython_lines(tmp_path, "ticks.py", (
        "from firmware_py import loops, viper\n"
        "from firmware_py.hal import fake, unix\n"
        "assert unix.ticks_diff is viper.ticks30_diff and fake.FakeClock.ticks_diff is viper.ticks30_diff\n"
        f"for a, b in {cases!r}:\n"
        "    print(unix.ticks_diff(a, b), loops.ticks30_diff(a, b), unix.ticks_add(a, b), loops.ticks30_add(a, b))\n"
    ))
    want = [(((a - b + half) % circle) - half, (a + b) % circle) for a, b in cases]
    got = [tuple(map(int, line.split())) for line in lines]
    assert [(d, s) for d, _, s, _ in got] == want and [(d, s) for _, d, _, s in got] == want

def _steady_functions(cycles: int = 600, min_rate: float = 0.005) -> dict[tuple[str, str], float]:
    """{(module path, qualified name): calls per cycle} of the firmware's functions a swimming cycle on the fakes
    calls at least `min_rate` times a cycle, on CPython, with the heading law run at each sample as HEADING mode
    runs it (the fakes' servos turn together: HEADING's motor 2 would not follow them). A tail beat's 1 Hz is in
    (0.01 a cycle): what a board's slowest 1 % of cycles (its p99) runs counts as much as telemetry's 10 Hz."""
    import sys
    from collections import Counter
    from pathlib import Path

    from firmware_py.selftest_cycle import next_period, swimming_fish

    fish, hal = swimming_fish()
    package = Path(framing.__file__).resolve().parent
    calls: Counter[tuple[str, str]] = Counter()
    sch = fish.scheduler

    def profile(frame, event, arg):
        if event == "call":
            path = Path(frame.f_code.co_filename)
            if path.is_relative_to(package):
                calls[(path.relative_to(package).with_suffix("").as_posix(), frame.f_code.co_qualname)] += 1

    sys.setprofile(profile)
    try:
        for _ in range(cycles):
            samples = sch.sampler.count
            next_period(hal.clock)
            fish.link.host_silent_ms = 0
            fish.step(0.01)
            if sch.sampler.count != samples:
                sch.controller.on_sample(500, fish.sample_psi_mrad, sch.sampler.time_us, fish.clock)
    finally:
        sys.setprofile(None)
    assert sch.mode == 1 and not fish.failsafe.flags()
    assert calls[("control", "HeadingController.on_sample")] >= 5  # the heading law ran at the samples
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
    # (test_viper_* above); the lockstep clock's round trip is the SIL's, a few times a cycle
    steady = {key: rate for key, rate in steady.items()
              if not key[0].startswith(("selftest", "loops"))}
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


def _with_master_figures(script: str) -> str:
    """script with FIGURES = dxl_master's (LATE_MS, FOLLOW_REPLIES, REBASE_LATE, STATE_LEN) set first: the build
    folds a module's int constants into its code, so MicroPython cannot import them."""
    from firmware_py import dxl_master as m

    return f"FIGURES = {(m.LATE_MS, m.FOLLOW_REPLIES, m.REBASE_LATE, m.STATE_LEN)!r}\n" + script


_STATE_TAKE_SCRIPT = """
import random
from array import array
from firmware_py import dxl2, loops
from firmware_py.dxl_master import STATE_ITEMS

LATE_MS, FOLLOW_REPLIES, REBASE_LATE, STATE_LEN = FIGURES  # dxl_master's (the build folds its int constants)
print(dxl2.dxl_state_take is not loops.dxl_state_take)


class Model:
    # the freshness rule as ServoMaster._taken states it, from dxl_master's named figures
    def __init__(self):
        self.off = [-1, -1]
        self.drift = [0, 0]
        self.run = [0, 0]

    def take(self, k, req_ms, tick):
        d = (req_ms - tick) & 0x7FFF
        if self.off[k] < 0:
            self.off[k], self.drift[k], self.run[k] = d, 0, 0
            return 1
        diff = (d - self.off[k]) & 0x7FFF
        if diff >= 16384:
            diff -= 32768
        if diff > LATE_MS:
            self.run[k] += 1
            if self.run[k] < REBASE_LATE:
                return 0
            self.off[k], self.drift[k], self.run[k] = d, 0, 0
            return 2
        self.run[k] = 0
        dr = self.drift[k]
        if diff > 0:
            dr = dr + 1 if dr > 0 else 1
        elif diff < 0:
            dr = dr - 1 if dr < 0 else -1
        else:
            dr = 0
        if dr >= FOLLOW_REPLIES or dr <= -FOLLOW_REPLIES:
            self.off[k] = (self.off[k] + (1 if dr > 0 else -1)) & 0x7FFF
            dr = 0
        self.drift[k] = dr
        return 1


def item(b, o, size, signed):
    v = 0
    for j in range(size):
        v |= b[o + j] << (8 * j)
    if signed and v >= 1 << (8 * size - 1):
        v -= 1 << (8 * size)
    return v


SIGNED = (True, True, True, False, False, False, False, False, False)  # load, velocity, position: signed
IDS = (3, 9)
random.seed(3)
ok = 0
kinds = [0, 0, 0, 0]  # late, taken, rebased, not ours or answered already
for trial in range(60):
    model = Model()
    st = array("i", bytes(4 * 28))
    st[16] = -1
    st[17] = -1
    st[23], st[24] = IDS
    base = [random.getrandbits(15), random.getrandbits(15)]
    req = random.getrandbits(15)
    good = True
    for step in range(80):
        req = (req + 10) & 0x7FFF
        st[22] = req
        if random.getrandbits(2):
            st[25] = 0  # a new read (else the servo answered already if it was taken)
        k = random.getrandbits(1)
        if random.getrandbits(5) == 0:
            base[k] = (base[k] + random.choice((-20, 20, 5000))) & 0x7FFF  # the servo's clock jumped
        tick = (req - base[k] - random.choice((0, 0, 0, 0, 1, 1, -1, -1, 2, 3, 30))) & 0x7FFF
        o = 5 + random.getrandbits(2)
        params = bytearray(random.getrandbits(8) for _ in range(o + STATE_LEN))
        params[o - 5] = IDS[k] if random.getrandbits(4) else 7  # the status's ID (7: a stranger)
        params[o + 10] = random.choice((1, 1, 1, 1, 0))
        params[o + 16] = tick & 0xFF
        params[o + 17] = tick >> 8
        before = list(st)
        said = dxl2.dxl_state_take(params, o, st)
        if params[o - 5] == 7 or before[25] & (1 << k):
            want = -1
            good = good and said == -1 and list(st) == before
            kinds[3] += 1
            continue
        want = model.take(k, req, tick) if params[o + 10] else 1
        kinds[want] += 1
        good = good and said == 4 * k + want
        good = good and [st[16 + j] for j in (0, 1)] == model.off
        good = good and [st[18 + j] for j in (0, 1)] == [v & 0xFFFF for v in model.drift]
        good = good and [st[20 + j] for j in (0, 1)] == model.run
        good = good and st[25] == before[25] | ((1 << k) if want else 0)
        good = good and st[26 + k] == (1 if want else before[26 + k]) and st[27 - k] == before[27 - k]
        at = o
        for f in range(8):
            size = STATE_ITEMS[f][1]
            value = item(params, at, size, SIGNED[f]) if want else before[2 * f + k]
            good = good and st[2 * f + k] == value and st[2 * f + 1 - k] == before[2 * f + 1 - k]
            at += size
    ok += good
print(ok, kinds[0], kinds[1], kinds[2], kinds[3])
"""


def test_the_state_take_follows_the_freshness_rule_and_the_items_layout():
    """dxl_state_take (viper, or its bytecode twin) against a model of the freshness rule made from dxl_master's
    LATE_MS, FOLLOW_REPLIES and REBASE_LATE, on 60 random runs of 80 replies (prompt, early, late, clocks that
    jump, strangers, a servo that answered already): the same verdicts, the same baseline, drift and late run; the
    fields taken are STATE_ITEMS decoded by their sizes (load, velocity, position signed) and the servo is marked
    answered and fresh; nothing is stored for a reply judged late, nothing at all for a stranger or a second
    answer, and the other servo's fields are untouched. Under the SIL's build and on CPython."""
    from hil_sim import firmware

    from .helpers import run_cpython

    script = _with_master_figures(_STATE_TAKE_SCRIPT)
    for proc, viper in ((firmware.run("micropython", ["-c", script]), "True"), (run_cpython("-c", script), "False")):
        assert proc.returncode == 0, proc.stderr
        uses_viper, agree, late, taken, rebased, skipped = proc.stdout.split()
        assert uses_viper == viper
        assert agree == "60", proc.stdout
        assert int(late) > 100 and int(taken) > 1500 and int(rebased) > 5 and int(skipped) > 300, proc.stdout


_CLEAN_TAKE_SCRIPT = """
import random
from firmware_py import dxl2, loops
from firmware_py.dxl_master import ServoMaster
from firmware_py.dxl2_full import FullEncoder
from firmware_py.framing import crc16

STATE_LEN = FIGURES[3]
print(dxl2.dxl_status_at is not loops.dxl_status_at)


class Port:
    def send(self, data):
        pass


class Clock:
    def ticks_us(self):
        return 0


class Counted(ServoMaster):
    clean = 0

    def _take_clean(self):
        got = ServoMaster._take_clean(self)
        self.clean += got
        return got


class General(ServoMaster):
    def _take_clean(self):
        return 0  # the general way only


def view(m):
    rx = m.rx
    return (list(m._st), m.late, m.rebased, m.stale, m.errors, rx.frames, rx.crc_errors, rx.garbage_bytes,
            rx.r, rx.w)


random.seed(5)
enc = FullEncoder(200)
agree = 0
taken = 0
clean = 0
for trial in range(120):
    a = Counted(Port(), Clock())
    b = General(Port(), Clock())
    base = random.getrandbits(15)
    req = random.getrandbits(15)
    same = True
    for cycle in range(10):
        req = (req + 10) & 0x7FFF
        for m in (a, b):
            m._st[22] = req
            m._st[25] = 0  # a new read
        stream = bytearray()
        for part in range(random.getrandbits(2) + 1):
            kind = random.getrandbits(3)
            tick = (req - base - random.choice((0, 0, 0, 1, -1, 3, 40))) & 0x7FFF
            state = bytearray(random.getrandbits(8) for _ in range(STATE_LEN))
            if random.getrandbits(2) == 0:
                state[3:6] = b"\\xff\\xff\\xfd"  # stuffed: not clean, the general way unstuffs it
            state[10] = random.choice((1, 1, 1, 0))
            state[16] = tick & 0xFF
            state[17] = tick >> 8
            nparams = random.getrandbits(4) if kind == 4 else STATE_LEN
            error = random.choice((0x80, 0x01, 0x81)) if kind == 5 else 0
            n = enc.status(random.choice((1, 2, 1, 2, 7)), error, state, nparams)
            packet = bytearray(enc.buf[:n])
            if kind == 6 and n == 29:  # a stuffed FF FF FD FD in 18 bytes: 17 parameters, not a state
                packet[12:16] = b"\\xff\\xff\\xfd\\xfd"
                crc = crc16(packet, 0, 27, 0)
                packet[27] = crc & 0xFF
                packet[28] = crc >> 8
            if kind == 0:
                packet[random.getrandbits(8) % n] ^= 1 << random.getrandbits(3)  # a flipped bit
            elif kind == 1:
                packet = packet[:random.getrandbits(8) % n]  # cut short
            elif kind == 2:
                packet = bytes(random.choice((0xFF, 0xFD, 0, 0x55)) for _ in range(random.getrandbits(4)))
            stream += packet
        k = 0
        while k <= len(stream):
            step = 1 + random.getrandbits(6)
            chunk = stream[k:k + step]
            k += step
            idle = k > len(stream)
            got = []
            for m in (a, b):
                m.rx.feed(chunk)
                got.append(m._take_statuses(STATE_LEN, idle))
            same = same and got[0] == got[1] and view(a) == view(b)
            taken += got[0]
    agree += same
    clean += a.clean
print(agree, taken, clean)
"""


def test_the_masters_clean_path_takes_what_the_general_path_takes():
    """ServoMaster takes a clean state status where it lies (dxl_status_at, dxl_state_take) and leaves the rest to
    the receiver's general way: on 120 runs of 10 cycles of statuses from both servos and a stranger, with flipped
    bits, cut packets, garbage, wrong lengths, error and alert bytes, stuffed parameters (and a stuffed pair
    counted in a state's length), late and rebooted replies, fed in random chunks, both give the same state,
    verdicts, counters and read position after every chunk. Under the SIL's build (viper) and on CPython."""
    from hil_sim import firmware

    from .helpers import run_cpython

    script = _with_master_figures(_CLEAN_TAKE_SCRIPT)
    for proc, viper in ((firmware.run("micropython", ["-c", script]), "True"), (run_cpython("-c", script), "False")):
        assert proc.returncode == 0, proc.stderr
        uses_viper, agree, taken, clean = proc.stdout.split()
        assert uses_viper == viper
        assert agree == "120", proc.stdout
        assert int(taken) > 500 and 0.2 * int(taken) < int(clean) < int(taken), proc.stdout  # both ways were used


_FAKE_SERVOS_SCRIPT = """
from firmware_py import dxl2
from firmware_py.dxl_master import ServoMaster
from firmware_py.hal import fake

clock = fake.FakeClock(1000)
servos = fake.FakeServos(clock)
servos.pos1 = (1 << 24) - 41 * 150  # the position's top byte changes half way
master = ServoMaster(servos, clock)
rx = dxl2.Dxl2Receiver(96)
good = 0
for cycle in range(300):
    clock.t += 10000 + 37 * (cycle % 5)
    servos.send(master._req_state)  # the master's own sync read of the state
    rx.fill(servos)
    seen = []
    while rx.poll_packet(True):
        seen.append((rx.id, rx.params_len, rx.param_i32(6), rx.param_u16(16)))
    tick = (servos._us // 1000) & 0x7FFF
    good += seen == [(1, 18, servos.pos1, tick), (2, 18, servos.pos1 + 2048, tick)]
    rx.reset()
print(good, rx.crc_errors, rx.garbage_bytes)
"""


def test_the_fake_servos_answer_a_valid_state_read_each_cycle():
    """The fakes' state reply, patched in place each read (viper under MicroPython, bytecode on CPython): two
    statuses with good CRCs, motor 1's position (across a change of its top byte) and motor 2's 2048 on, and the
    servos' own ms tick, 300 reads."""
    from hil_sim import firmware

    from .helpers import run_cpython

    for proc in (firmware.run("micropython", ["-c", _FAKE_SERVOS_SCRIPT]), run_cpython("-c", _FAKE_SERVOS_SCRIPT)):
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.split() == ["300", "0", "0"], proc.stdout


_GOALS_SCRIPT = """
import random
from firmware_py import dxl2, loops
from firmware_py.dxl_master import ServoMaster

print(dxl2.dxl_goals_patch is not loops.dxl_goals_patch)


class Port:
    def send(self, data):
        self.sent = bytes(data)

    def recv_into(self, out):
        return 0


class Clock:
    def ticks_us(self):
        return 0


random.seed(8)
port = Port()
master = ServoMaster(port, Clock(), (3, 9))
enc = dxl2.InstructionEncoder(128)
ok = 0
stuffed = 0
for trial in range(400):
    master.mode[1] = random.choice((1, 3))  # velocity or position mode: motor 2's goal item
    g1 = random.choice((-0xFD0001, 0xFDFFFF, -1, 0, random.getrandbits(10) - 512))
    g2 = random.choice((0xFFFD, 0xFDFFFF00 - (1 << 32), 2048, random.getrandbits(12)))
    master.write_goals(g1, g2)
    address2 = 116 if master.mode[1] == 3 else 104
    n = enc.bulk_write(bytearray((3, 9)), [104, address2], [4, 4], [g1, g2], 2)
    ok += port.sent == bytes(enc.buf[:n])
    stuffed += n > 28
print(ok, stuffed)
"""


def test_the_masters_goal_write_is_the_encoders_bulk_write():
    """ServoMaster.write_goals patches its BULK_WRITE template (dxl_goals_patch: viper, or its bytecode twin) and
    has the encoder make the packet when the goals need stuffing: on 400 random goal pairs, many with FF FF FD in
    their bytes, in velocity and position mode, it sends exactly InstructionEncoder.bulk_write's packet."""
    from hil_sim import firmware

    from .helpers import run_cpython

    for proc, viper in ((firmware.run("micropython", ["-c", _GOALS_SCRIPT]), "True"),
                        (run_cpython("-c", _GOALS_SCRIPT), "False")):
        assert proc.returncode == 0, proc.stderr
        uses_viper, ok, stuffed = proc.stdout.split()
        assert uses_viper == viper and ok == "400" and int(stuffed) > 40, proc.stdout


_PERCENTILE_SCRIPT = """
from array import array
from firmware_py.selftest_cycle import percentile
fast = array("i", [5, 7, 9, 11, 1000, 3, -1])
slow = array("i", [6000 + k for k in range(100)] + [27000, 35001])
print(percentile(fast, 0.5), percentile(fast, 0.99), percentile(fast, 1.0), percentile(slow, 0.5),
      percentile(slow, 0.99), percentile(slow, 1.0))
"""


def test_the_cycle_quantiles_hold_for_a_slow_boards_long_cycles():
    """The self-test's quantiles count into at most 20,000 bins: 1 us each below 20 ms, 2 us up to 40 ms (an RP2040's
    collection cycle is tens of ms); a negative time is left out. (Before, any cycle of 20 ms or more made every
    quantile the slowest cycle: a board's median read as its collection.)"""
    from .helpers import run_cpython

    for proc in (run_micropython("-c", _PERCENTILE_SCRIPT), run_cpython("-c", _PERCENTILE_SCRIPT)):
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.split() == ["9", "1000", "1000", "6050", "27000", "35000"]
