"""Wrap-safe time for the firmware: an uptime in milliseconds built from the clock's per-cycle tick differences,
and ages that saturate instead of wrapping.

The HAL's tick counter is 30 bits of microseconds (it wraps every 1073.7 s, as time.ticks_us does on a board):
only differences of nearby ticks are meaningful (ticks_diff, less than half the circle apart). So no timer here
ever compares two tick values far apart: each cycle adds its small step to an uptime and to every age, and an
age stops at AGE_MAX_MS rather than wrapping, so a fault that lasts twenty minutes is still twenty minutes old.
The uptime is kept as two 16-bit halves (`hi`, `lo`): the u32 time fields of the wire protocol are built from
them without ever making an integer of 2**30 or more, which a 32-bit board would box on the heap.
"""

AGE_MAX_MS = 1 << 29  # 6.2 days: an age saturates here (a small int on every board)

# age_add(age_ms, step_ms): age + step, saturating at AGE_MAX_MS; six a cycle, so in viper where the runtime has the
# emitter (a fifth of a bytecode call), else the bytecode version
try:
    from firmware_py.viper import age_add  # noqa: F401
except (ImportError, SyntaxError, NameError):
    from firmware_py.loops import age_add  # noqa: F401


class Uptime:
    """Milliseconds since boot. `update()` once a cycle: reads the clock, returns the tick, sets `step_ms`."""

    def __init__(self, clock, start_ms=0):
        self.clock = clock
        self.last_ticks = clock.ticks_us()  # the clock's tick at the last update (this cycle's)
        self._us = 0  # microseconds not yet counted into the milliseconds
        self.hi = (start_ms >> 16) & 0xFFFF
        self.lo = start_ms & 0xFFFF
        self.step_ms = 0
        self.stamp_hi = 0
        self.stamp_lo = 0

    def update(self):
        clock = self.clock
        now = clock.ticks_us()
        d = clock.ticks_diff(now, self.last_ticks)
        self.last_ticks = now
        if d < 0:  # the clock cannot go back; a tick from before the last one is ignored
            d = 0
        us = self._us + d
        ms = us // 1000
        self._us = us - ms * 1000
        self.step_ms = ms
        lo = self.lo + ms
        while lo >= 65536:
            lo -= 65536
            self.hi = (self.hi + 1) & 0xFFFF
        self.lo = lo
        return now

    def ms(self):
        """The whole uptime as one int (allocates beyond 2**30 on a 32-bit board: not for the hot path)."""
        return (self.hi << 16) | self.lo

    def stamp(self, ago_ms):
        """(hi, lo) of the uptime ago_ms milliseconds before now (0 <= ago_ms < 65536); sets `stamp_hi` and
        `stamp_lo` instead of returning a tuple, so nothing is allocated."""
        lo = self.lo - ago_ms
        hi = self.hi
        if lo < 0:
            lo += 65536
            hi = (hi - 1) & 0xFFFF
        self.stamp_hi = hi
        self.stamp_lo = lo
