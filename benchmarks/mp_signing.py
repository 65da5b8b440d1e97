"""Sign and verify cost of fishlink frames under MicroPython (run by bench_signing.py): microseconds and bytes
allocated per frame, for the shortest host frame (COMMAND) and the fish's longest routine one (TELEMETRY)."""

import gc
import time

from firmware_py.fishlink import LinkEncoder
from firmware_py.gen import fishlink_msgs as fl
from firmware_py.signing import FrameMac

N = 2000
mac = FrameMac(bytes(range(32)))


class _Signer:
    def sign_into(self, b, n):
        b[n] = 1
        mac.sign(b, 0, n + fl.SIG_LEN)


for name, msg in (("command", fl.Command()), ("telemetry", fl.Telemetry())):
    enc = LinkEncoder(True)
    enc.signer = _Signer()
    frame = enc.encode(msg)
    buf = bytearray(frame)
    n = len(buf)
    for op in ("sign", "verify"):
        fn = mac.sign if op == "sign" else mac.check
        times = []
        for _ in range(5):
            t0 = time.ticks_us()
            for _ in range(N):
                fn(buf, 0, n)
            times.append(time.ticks_diff(time.ticks_us(), t0) / N)
        times.sort()
        gc.collect()
        a0 = gc.mem_alloc()
        fn(buf, 0, n)
        alloc = gc.mem_alloc() - a0
        print(op + "_" + name + "_us", times[2])
        print(op + "_" + name + "_bytes", alloc)
    print("frame_" + name + "_bytes", n)
assert mac.check(buf, 0, n)
