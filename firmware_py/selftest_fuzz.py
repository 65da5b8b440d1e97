"""Feed a fish on the fakes (firmware_py.hal.fake) frames of every message type with random field bytes and a
valid CRC, unsigned or signed, through its host link at up to RX_BUDGET bytes a cycle, and check after every
cycle that nothing a frame did escaped or broke a bound:

- no handler raised (LinkServer.handler_errors stays 0) and no exception left the cycle;
- the mode is one of the five; a swimming mode's frequency is within (0, FREQ_MAX], TURN's theta2 within
  THETA2_MAX, a heading target within [-pi, pi); every parameter within its bounds;
- the cycle's time (the fish's own cycle_us) is reported as median, p99 and max.

    micropython -m firmware_py.selftest_fuzz FRAMES SEED [plain|keyed]

Prints `key value` lines: frames, cycles, acted (commands and parameter writes accepted), refused (frames the
link refused: bad signatures, replays), acks, violations, handler_errors, us_median, us_p99, us_max. A keyed run
signs its frames with the fish's key, at a timestamp that mostly moves on (some frames replay an older one, some
carry a random one, some a bad signature): what is admitted is acted on, what is not is refused.
"""

import random
import sys

from firmware_py.framing import crc16, crc16_byte
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.hal.fake import FakeHal
from firmware_py.link_server import RX_BUDGET
from firmware_py.selftest_cycle import next_period, percentile
from firmware_py.signing import FrameMac, write_ts

POOL_BYTES = 8192  # random field bytes; each frame takes a window at a random offset
KEY = bytes(range(7, 39))
HOST_LINK_ID = 3
MODE_COUNT = 5


class FloodLink:
    """The host link's port: one batch of frames a cycle (given by load()), what the fish sends counted."""

    def __init__(self):
        self.buf = bytearray(RX_BUDGET)
        self.n = 0
        self.pos = 0
        self.sent = 0
        self.acks = 0

    def load(self, n):
        self.n = n
        self.pos = 0

    def recv_into(self, out):
        k = self.n - self.pos
        if k > len(out):
            k = len(out)
        if k <= 0:
            return 0
        out[0:k] = memoryview(self.buf)[self.pos:self.pos + k]
        self.pos += k
        return k

    def send(self, data):
        self.sent += 1
        if data[5] == fl.CommandAck.MSG_ID:
            self.acks += 1

    def any(self):
        return self.n - self.pos

    def wait(self, timeout_us):
        return self.pos < self.n


class Fuzzer:
    def __init__(self, seed, keyed):
        random.seed(seed)
        self.keyed = keyed
        self.pool = bytearray(POOL_BYTES)
        for i in range(POOL_BYTES):
            self.pool[i] = random.getrandbits(8)
        self.mac = FrameMac(KEY) if keyed else None
        self.ts_hi = 1
        self.ts_lo = 0
        self.frames = 0

    def _bias(self, b, o, mid):
        """Steer some frames towards the paths that act: a known command or action, a real parameter index."""
        r = random.getrandbits(4)
        if mid == fl.Command.MSG_ID and r < 12:
            b[o + 2] = 1 + r % 7  # IDLE .. REBOOT
        elif mid == fl.ParamSet.MSG_ID and r < 8:
            b[o + 2] = r * 3  # index (u16 after the token): a real one, or beyond the table
            b[o + 3] = 0 if r < 7 else 0xFF  # 0xFFFF: by name, the name's bytes random
        elif mid == fl.ParamStore.MSG_ID and r < 8:
            b[o + 2] = 1 + r % 3
        elif mid == fl.KeySet.MSG_ID and r < 8:
            b[o + 2] = 1 + r % 2

    def frame_into(self, b, o):
        """One frame at b[o:]: its length."""
        mid = random.getrandbits(4) % (fl.MAX_MSG_ID + 1)
        n = fl.PAYLOAD_LEN[mid]
        at = random.getrandbits(13) % (POOL_BYTES - n)
        b[o] = fl.SYNC0
        b[o + 1] = fl.SYNC1
        b[o + 2] = n
        b[o + 3] = fl.FRAME_FLAG_SIGNED if self.keyed else 0
        b[o + 4] = self.frames & 0xFF
        b[o + 5] = mid
        b[o + 6:o + 6 + n] = memoryview(self.pool)[at:at + n]
        self._bias(b, o + 6, mid)
        crc = crc16_byte(crc16(b, o + 2, o + 6 + n, 0), fl.CRC_EXTRA[mid])
        b[o + 6 + n] = crc & 0xFF
        b[o + 7 + n] = crc >> 8
        size = fl.OVERHEAD + n
        if self.keyed:
            r = random.getrandbits(4)
            hi, lo = self.ts_hi, self.ts_lo
            if r == 0:
                lo = lo - 5000 if lo >= 5000 else 0  # a replay of an older timestamp
            elif r == 1:
                hi = random.getrandbits(24) % (hi + 1)  # anywhere before now (far ahead: issue 36 8(a), open)
            else:
                self.ts_lo += 1
                if self.ts_lo > 0xFFFFFF:
                    self.ts_lo = 0
                    self.ts_hi += 1
            b[o + size] = HOST_LINK_ID
            write_ts(b, o + size + 1, hi, lo)
            self.mac.sign(b, o, size + fl.SIG_LEN)
            if r == 2:
                b[o + size + fl.SIG_LEN - 1] ^= 0x5A  # a bad signature
            size += fl.SIG_LEN
        self.frames += 1
        return size


def violations(fish):
    """What a frame may never leave behind: the number of broken bounds."""
    from firmware_py.modes import MODE_ASYMMETRIC, MODE_HEADING, SWIMMING
    from firmware_py.params import TABLE
    from firmware_py.units import rad_to_q8, to_milli

    bad = 0
    s = fish.scheduler
    p = fish.params
    if not 0 <= s.mode < MODE_COUNT:
        bad += 1
    if s.mode in SWIMMING and not 0 < s.freq_mhz <= to_milli(p.get("FREQ_MAX")):
        bad += 1
    if s.mode == MODE_ASYMMETRIC and abs(s.theta2_target_q8) > rad_to_q8(p.get("THETA2_MAX")) + 1:
        bad += 1
    if s.mode == MODE_HEADING and not -3142 <= s.heading_target_mrad < 3142:
        bad += 1
    for k in range(len(TABLE)):
        v = p.values[k]
        if not TABLE[k][3] <= v <= TABLE[k][4]:
            bad += 1
    return bad


def run(frames, seed, keyed):
    from array import array

    from firmware_py.app import Firmware

    hal = FakeHal(KEY if keyed else None)
    link = FloodLink()
    hal.ports["link"] = link
    fish = Firmware(hal, {"servo_ids": [1, 2]})
    fish.boot()
    fz = Fuzzer(seed, keyed)
    cycles = frames // 40 + 1
    times = array("i", [0] * cycles)
    cycle = 0
    bad = 0
    acted_before = fish.outbox.acks_sent
    while fz.frames < frames and cycle < cycles:
        n = 0
        while n + fl.OVERHEAD + 60 + fl.SIG_LEN <= RX_BUDGET and fz.frames < frames:
            n += fz.frame_into(link.buf, n)
        link.load(n)
        next_period(hal.clock)
        fish.step(0.01)
        times[cycle] = fish.cycle_us
        cycle += 1
        bad += violations(fish)
        fish.commands.reboot = False  # (step() is the cycle alone: a REBOOT the loop would act on is let go)
        if fish.auth.state != (fl.AUTH_KEYED if keyed else fl.AUTH_NONE):  # a KEY_SET took: back to the run's key
            fish.auth.mac = FrameMac(KEY) if keyed else None
            fish.auth.state = fl.AUTH_KEYED if keyed else fl.AUTH_NONE
            fish.outbox.enc.signer = fish.auth if keyed else None
            hal.key_file.key = KEY if keyed else None
    times = times[:cycle]
    print("frames", fz.frames)
    print("cycles", cycle)
    print("acks", fish.outbox.acks_sent - acted_before)
    print("refused", fish.auth.rejected)
    print("violations", bad)
    print("handler_errors", fish.link.handler_errors)
    print("us_median", percentile(times, 0.5))
    print("us_p99", percentile(times, 0.99))
    print("us_max", percentile(times, 1.0))


def main(argv):
    frames = int(argv[1]) if len(argv) > 1 else 10000
    seed = int(argv[2]) if len(argv) > 2 else 1
    keyed = len(argv) > 3 and argv[3] == "keyed"
    run(frames, seed, keyed)


main(sys.argv)
