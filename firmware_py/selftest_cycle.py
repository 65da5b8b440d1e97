"""Measure the control cycle under MicroPython (or CPython): CPU time per cycle, bytes allocated per cycle,
heap growth over many cycles. The ports are in-memory fakes that answer like the servos and the IMU, so
only the firmware's own work is timed.

    micropython -X heapsize=512K -m firmware_py.selftest_cycle [CYCLES [plain|keyed [SOAK_CYCLES]]]
    micropython -X heapsize=512K -m firmware_py.selftest_cycle CYCLES run [COLLECTIONS]
    micropython -X heapsize=512K -m firmware_py.selftest_cycle CYCLES marked
    micropython -X heapsize=512K -m firmware_py.selftest_cycle CYCLES flood FRAMES
`flood`: a keyed fish whose link brings FRAMES bad-signature COMMANDs every cycle (40: 4,000 frames/s; 68, 2,040
bytes, fill the link server's read budget: a 921,600 baud line at full rate), and every 10th cycle the key
holder's STOP after them: prints the cycle's figures as below, and flood_frames, flood_refused, stops_sent,
stops_acked.
`run` only runs CYCLES cycles after the warm-up, as the loop does, then COLLECTIONS more gc.collect() calls: what an
instruction counter (callgrind) is wrapped around; two counts apart give the instructions of one cycle, or of one
collection. `marked` calls gc.isenabled() after each cycle, a C function the cycle never calls, where callgrind
(--dump-before=gc_isenabled) dumps its count: one count per cycle. It then prints `cycle K FRAMES FILLED SAMPLES IMU
GC` for each: the frames sent, whether it filled a frame's fields (sent by the next cycle), heading samples taken,
IMU requests and the scheduled collection (1 or 0) in that cycle, what makes it long.
Prints `key value` lines: cycles, us_median, us_p99, us_max, gc_cycles and us_gc_cycle_median (the cycles that
end with the scheduled gc.collect(), one in gc_every_cycles), us_p99_without_gc (the other cycles),
alloc_bytes_per_cycle (the mean over ALLOC_CYCLES cycles without collection), alloc_cycles (how many of those
cycles allocate at all: under heap_lock), heap_growth_bytes.
"""

import gc
import sys

try:
    import micropython
except ImportError:  # CPython
    micropython = None

from firmware_py.gen import fishlink_msgs as fl
from firmware_py.hal.fake import FakeHal

ALLOC_CYCLES = 200  # two tail beats of the fakes (a heading sample each, ~100 cycles apart)
PERIOD_US = 10000  # the control period the fake clock moves on by between two cycles


def percentile(values, q):
    """q-quantile of the non-negative integers in values (negative ones are left out) by counting (no sorted copy:
    the heap is small), in at most 20,000 bins: 1 us each up to 20 ms, coarser beyond (a slow board's longest cycle
    takes tens of ms), where the quantile is its bin's lower edge."""
    top = 0
    for v in values:
        if v > top:
            top = v
    from array import array

    width = top // 20000 + 1
    counts = array("H", bytearray(2 * (top // width + 1)))
    n = 0
    for v in values:
        if v >= 0:
            counts[v // width] += 1
            n += 1
    need = int(q * n)
    if need >= n:
        need = n - 1
    seen = 0
    for b in range(len(counts)):
        seen += counts[b]
        if seen > need:
            return b * width
    return top


def swimming_fish(keyed=False):
    """A fish on the fakes, swimming, warmed up: (fish, hal)."""
    from firmware_py.app import Firmware
    from firmware_py.modes import MODE_SYMMETRIC

    hal = FakeHal(bytes(range(32)) if keyed else None)  # keyed: the fish signs every frame it sends
    fish = Firmware(hal, {"servo_ids": [1, 2]})
    fish.boot()
    fish.scheduler.command(MODE_SYMMETRIC, 1.0, 0.0, 0.0)
    for _ in range(200):  # warm up: first calls fill caches
        next_period(hal.clock)
        fish.link.host_silent_ms = 0  # a host that is there (the fake link is silent)
        fish.step(0.01)
    return fish, hal


def next_period(clock):
    """Sleep to the next 100 Hz period on the fake clock, as the loop does: each cycle sees 10 ms go by."""
    clock.sleep_until(clock.ticks_add(clock.ticks_us(), PERIOD_US))


def run_only(cycles, collections=0):
    fish, hal = swimming_fish()
    link = fish.link
    for _ in range(cycles):
        next_period(hal.clock)
        link.host_silent_ms = 0
        fish.step(0.01)
    for _ in range(collections):
        gc.collect()
    print("ran", cycles, "collected", collections, "mode", fish.scheduler.mode, "faults", fish.failsafe.flags())
    return 0


def run_marked(cycles):
    """CYCLES cycles, each followed by the marker call gc.isenabled(); then what each cycle did (as the module's
    docstring says), printed after all of them. Each count holds the loop's own steps too (the sleep to the next
    period, the record of the last cycle): ~0.8k instructions, the same in every cycle."""
    from array import array

    from firmware_py.app import GC_EVERY

    fish, hal = swimming_fish()
    link = fish.link
    marker = gc.isenabled
    frames = array("H", bytearray(2 * cycles))
    samples = array("H", bytearray(2 * cycles))
    imu_requests = array("H", bytearray(2 * cycles))
    filled = bytearray(cycles)
    imu = hal.ports["imu"]
    telemetry = fish.telemetry
    sampler = fish.scheduler.sampler
    outbox = fish.outbox
    marker()  # the start and the warm-up end here
    for k in range(cycles):
        f0 = outbox.frames_sent
        s0 = sampler.count
        i0 = imu.sent
        next_period(hal.clock)
        link.host_silent_ms = 0
        fish.step(0.01)
        marker()
        frames[k] = outbox.frames_sent - f0
        samples[k] = sampler.count - s0
        imu_requests[k] = imu.sent - i0
        # (a fill job leaves a frame waiting, TELEMETRY's status taken, or a sample's first half written)
        filled[k] = telemetry._filled is not None or telemetry._status_taken or telemetry._sample_stage == 2
    first = fish.cycle - cycles
    for k in range(cycles):
        gc_done = 1 if (first + k + 1) % GC_EVERY == 0 else 0
        print("cycle", k, frames[k], filled[k], samples[k], imu_requests[k], gc_done)
    print("mode", fish.scheduler.mode, "faults", fish.failsafe.flags())
    return 0


def main(cycles, keyed=False, soak_cycles=0):
    mem_alloc = getattr(gc, "mem_alloc", None)
    if mem_alloc is None:  # CPython: timing only

        def mem_alloc():
            return 0

    fish, hal = swimming_fish(keyed)
    clock = hal.clock
    link = fish.link
    from array import array

    from firmware_py.app import GC_EVERY

    times = array("i", bytearray(4 * cycles))  # made before measuring, so it does not count as heap growth
    gc_at = array("i", bytearray(4 * (cycles // GC_EVERY + 1)))  # the cycles that ended with the collection
    n_gc = 0
    gc.collect()
    heap_start = mem_alloc()
    heap_peak = heap_start
    for k in range(cycles):
        next_period(clock)
        link.host_silent_ms = 0
        a0 = mem_alloc()
        t0 = clock.cpu_us()  # the wall clock (the fake's ticks are board time, which only sleeping moves)
        fish.step(0.01)  # ends with gc.collect(), as in the loop
        times[k] = clock.ticks_diff(clock.cpu_us(), t0)
        if fish.cycle % GC_EVERY == 0 and n_gc < len(gc_at):
            gc_at[n_gc] = k
            n_gc += 1
        if a0 > heap_peak:  # in use just before the cycle: the most the heap held
            heap_peak = a0
        del a0
    gc.collect()
    heap_end = mem_alloc()
    # allocation: ALLOC_CYCLES cycles with no collection at all, the bytes they left on the heap
    fish.gc_each_cycle = False
    gc.collect()
    gc.disable()
    a1 = mem_alloc()
    for _ in range(ALLOC_CYCLES):
        next_period(clock)
        link.host_silent_ms = 0
        fish.step(0.01)
    alloc_total = mem_alloc() - a1
    gc.enable()
    gc.collect()
    # which cycles allocate at all: each under heap_lock (MicroPython), an allocation aborts that cycle
    alloc_cycles = -1
    lock = getattr(micropython, "heap_lock", None) if micropython is not None else None
    if lock is not None:
        alloc_cycles = 0
        for _ in range(ALLOC_CYCLES):
            next_period(clock)
            link.host_silent_ms = 0
            gc.collect()
            lock()
            try:
                fish.step(0.01)
            except MemoryError:
                alloc_cycles += 1
            micropython.heap_unlock()
    fish.gc_each_cycle = True
    print("cycles", cycles)
    print("us_median", percentile(times, 0.5))
    print("us_p99", percentile(times, 0.99))
    print("us_max", percentile(times, 1.0))
    print("gc_every_cycles", GC_EVERY)
    print("gc_cycles", n_gc)
    if n_gc:
        print("us_gc_cycle_median", percentile([times[gc_at[j]] for j in range(n_gc)], 0.5))
        for j in range(n_gc):
            times[gc_at[j]] = -1
        print("us_p99_without_gc", percentile(times, 0.99))
    print("alloc_bytes_per_cycle", (alloc_total + ALLOC_CYCLES - 1) // ALLOC_CYCLES)
    print("alloc_cycles", alloc_cycles)
    print("alloc_window_cycles", ALLOC_CYCLES)
    print("heap_growth_bytes", heap_end - heap_start)
    print("heap_in_use_bytes", heap_end)
    print("heap_peak_bytes", heap_peak)
    print("keyed", 1 if fish.auth.mac is not None else 0)
    if soak_cycles:
        # fragmentation: soak_cycles more cycles (360,000: an hour of swimming at 100 Hz), then the heap's largest
        # free block, from mem_info's "max free sz" (in GC blocks of 4 words)
        for _ in range(soak_cycles):
            next_period(clock)
            link.host_silent_ms = 0
            fish.step(0.01)
        gc.collect()
        print("soak_cycles", soak_cycles)
        print("soak_heap_in_use_bytes", mem_alloc())
        print("gc_block_bytes", 32 if sys.maxsize > 2**32 else 16)
        if micropython is not None:
            micropython.mem_info()  # prints "... max free sz: N" (blocks)
    print("mode", fish.scheduler.mode, "faults", fish.failsafe.flags(), "link_bytes", hal.ports["link"].sent)
    return 0


class _Signer:
    """A host's signing for the flood: link id 1, a timestamp that counts up, `key`'s MAC."""

    def __init__(self, key):
        from firmware_py.signing import FrameMac

        self.mac = FrameMac(key)
        self.ts = 1 << 20

    def sign_into(self, b, n):
        from firmware_py.signing import TS_HALF_MASK, write_ts

        self.ts += 1
        b[n] = 1
        write_ts(b, n + 1, (self.ts >> 24) + 400000, self.ts & TS_HALF_MASK)  # ahead of the fish's clock
        self.mac.sign(b, 0, n + fl.SIG_LEN)


def flood(cycles, frames):
    """Cycle time of a keyed fish under a bad-signature flood, and whether the key holder's STOPs get through."""
    from firmware_py.fishlink import LinkEncoder

    fish, hal = swimming_fish(True)
    clock = hal.clock
    forged = LinkEncoder(from_fish=False)
    forged.signer = _Signer(bytes(range(100, 132)))  # another key: every signature bad
    holder = LinkEncoder(from_fish=False)
    holder.signer = _Signer(bytes(range(32)))  # the fish's key (FakeHal's)
    cmd = fl.Command()
    cmd.command = fl.CMD_SWIM
    cmd.freq_mhz = 1000
    bad = bytearray()
    for k in range(frames):
        cmd.token = k
        bad += forged.encode(cmd)
    stop = fl.Command()
    stop.command = fl.CMD_STOP
    times = array_of(cycles)
    stops = 0
    acked = 0
    port = hal.ports["link"]
    refused = 0
    for k in range(cycles):
        next_period(clock)
        fish.link.host_silent_ms = 0
        data = bad
        if k % 10 == 9:
            stop.token = 60000 + stops
            stops += 1
            data = bad + holder.encode(stop)
        data = bytes(port.cur[port.pos:port.n]) + data  # what the last cycle left unread stays, as in a UART
        port._load(data, len(data))
        r0 = fish.auth.rejected
        t0 = clock.cpu_us()
        fish.step(0.01)
        times[k] = clock.ticks_diff(clock.cpu_us(), t0)
        refused += (fish.auth.rejected - r0) & 0xFFFF
        if fish.scheduler.mode == 0:  # a STOP acted (IDLE), perhaps a cycle late; swim again for the next one
            acked += 1
            fish.scheduler.command(1, 1.0, 0.0, 0.0)
    print("cycles", cycles)
    print("us_median", percentile(times, 0.5))
    print("us_p99", percentile(times, 0.99))
    print("us_max", percentile(times, 1.0))
    print("flood_frames", frames * cycles)
    print("flood_refused", refused)
    print("stops_sent", stops)
    print("stops_acked", acked)
    return 0


def array_of(n):
    from array import array

    return array("i", bytearray(4 * n))


if __name__ == "__main__":
    if len(sys.argv) > 3 and sys.argv[2] == "flood":
        sys.exit(flood(int(sys.argv[1]), int(sys.argv[3])))
    if len(sys.argv) > 2 and sys.argv[2] == "marked":
        sys.exit(run_marked(int(sys.argv[1])))
    if len(sys.argv) > 2 and sys.argv[2] == "run":
        sys.exit(run_only(int(sys.argv[1]), int(sys.argv[3]) if len(sys.argv) > 3 else 0))
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 10000, len(sys.argv) > 2 and sys.argv[2] == "keyed",
                  int(sys.argv[3]) if len(sys.argv) > 3 else 0))
