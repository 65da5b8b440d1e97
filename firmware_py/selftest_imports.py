"""What the firmware's code costs in heap, module by module: each of boot.MODULES (and the unix HAL) imported in
the order preload() uses, a collection after each, the bytes then in use; then the interned names (qstrs) and
one Firmware object made on the fake HAL. On the unix port bytecode, names and module objects all live in the
GC heap (a board with frozen modules keeps the bytecode in flash), so this is where a smaller heap must come
from (`crankfish bench firmware --imports`).

    micropython -X heapsize=512K -m firmware_py.selftest_imports
Prints `import <module> <bytes>` lines, qstr_info's line before and after the imports, imports_bytes,
firmware_object_bytes and total_bytes. The package itself (which interns the firmware's string constants as it
loads) is loaded before this module runs: hil_sim.firmware_bench measures it from before.
"""

import gc

try:
    import micropython
except ImportError:  # CPython: no heap figures to give
    micropython = None


def _qstr_info():
    """Print the interned names' line (`qstr pool: ... n_qstr=N ... n_total_bytes=B`), parsed by the host."""
    if micropython is not None:
        micropython.qstr_info()


def main():
    mem_alloc = getattr(gc, "mem_alloc", None)
    if mem_alloc is None:
        print("heap figures need MicroPython (gc.mem_alloc)")
        return 1
    gc.collect()
    _qstr_info()  # before
    start = mem_alloc()
    from firmware_py import boot

    names = boot.MODULES + (boot.HAL_MODULES["unix"], "firmware_py.hal")
    gc.collect()
    before = mem_alloc()
    print("import firmware_py.boot", before - start)
    for name in names:
        __import__(name)
        gc.collect()
        now = mem_alloc()
        print("import " + name, now - before)
        before = now
    _qstr_info()  # after
    total = before - start
    print("imports_bytes", total)
    from firmware_py.hal.fake import FakeHal  # a stand-in board for the object; its own code is not counted

    hal = FakeHal(None)
    from firmware_py.app import Firmware

    gc.collect()
    a = mem_alloc()
    fish = Firmware(hal, {"servo_ids": [1, 2]})
    gc.collect()
    print("firmware_object_bytes", mem_alloc() - a)
    print("total_bytes", total + mem_alloc() - a)
    del fish
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
