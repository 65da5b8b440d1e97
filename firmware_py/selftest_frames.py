"""Where the loop's call frames land: boot.start() on the fake HAL, then one object of a heap-allocated frame's
size (six GC blocks on the unix port) made; it must come from the frame room below the firmware's code (lower
in the heap than params.TABLE, made while the code loaded), not from the end of the heap past every hole.

    micropython -m firmware_py.selftest_frames
Prints `frame_below_code 1` (0 without the room) and the two addresses.
"""

import sys


def main():
    from firmware_py import boot
    from firmware_py.hal.fake import FakeHal

    fish = boot.start({"servo_ids": [1, 2]}, FakeHal(None))
    from firmware_py import params

    probe = tuple(range(20))  # 16 + 20 words: a block run like a frame of ~20 slots
    print("probe", id(probe), "table", id(params.TABLE))
    print("frame_below_code", 1 if id(probe) < id(params.TABLE) else 0)
    print("mode", fish.scheduler.mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
