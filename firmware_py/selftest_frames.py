"""Where the loop's call frames land: boot.start() on the fake HAL, then one object of a heap-allocated frame's
size (six GC blocks on the unix port) made; it must come from the frame room boot.start() held while the code
loaded (or a hole below it), not from the end of the heap past every hole.

    micropython -m firmware_py.selftest_frames
Prints `frame_in_room 1` (0 without the room) and the addresses.
"""

import sys


def main():
    import uctypes

    from firmware_py import boot
    from firmware_py.hal.fake import FakeHal

    at = []
    take = boot.frame_room

    def watched():
        room = take()
        at.append(uctypes.addressof(room))
        return room

    boot.frame_room = watched
    fish = boot.start({"servo_ids": [1, 2]}, FakeHal(None))
    probe = tuple(range(20))  # 16 + 20 words: a block run like a frame of ~20 slots
    print("probe", id(probe), "room", at[0], "room_bytes", boot.FRAME_ROOM)
    # in the room, or in a hole below it: either way the scan from the lowest free block ends before the code
    print("frame_in_room", 1 if id(probe) < at[0] + boot.FRAME_ROOM else 0)
    print("mode", fish.scheduler.mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
