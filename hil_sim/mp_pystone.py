"""A pystone-style benchmark (Dhrystone's record/procedure mix in Python), written for this project so that
the unix port and a board can be compared in the same run. Prints `pystones_per_s N`.

    micropython mp_pystone.py [LOOPS]      # three runs of LOOPS (default 20000), the best rate
"""

import sys
import time

LOOPS = 20000
IDENT1, IDENT2, IDENT3, IDENT4, IDENT5 = 1, 2, 3, 4, 5


class Record:
    def __init__(self, ptr_comp=None, discr=0, enum_comp=0, int_comp=0, string_comp=0):
        self.ptr_comp = ptr_comp
        self.discr = discr
        self.enum_comp = enum_comp
        self.int_comp = int_comp
        self.string_comp = string_comp

    def copy(self):
        return Record(self.ptr_comp, self.discr, self.enum_comp, self.int_comp, self.string_comp)


class State:
    def __init__(self):
        self.int_glob = 0
        self.bool_glob = False
        self.char1 = "\0"
        self.char2 = "\0"
        self.array1 = [0] * 51
        self.array2 = [[0] * 51 for _ in range(51)]
        self.ptr_glb = None
        self.ptr_glb_next = None


def func1(char_par1, char_par2):
    char_loc1 = char_par1
    char_loc2 = char_loc1
    if char_loc2 != char_par2:
        return IDENT1
    return IDENT2


def func2(str_par1, str_par2, g):
    int_loc = 1
    char_loc = "\0"
    while int_loc <= 1:
        if func1(str_par1[int_loc], str_par2[int_loc + 1]) == IDENT1:
            char_loc = "A"
            int_loc = int_loc + 1
    if "W" <= char_loc <= "Z":
        int_loc = 7
    if char_loc == "X":
        return True
    if str_par1 > str_par2:
        int_loc = int_loc + 7
        return True
    return False


def func3(enum_par_in):
    return enum_par_in == IDENT3


def proc8(array1_par, array2_par, int_par_i1, int_par_i2, g):
    int_loc = int_par_i1 + 5
    array1_par[int_loc] = int_par_i2
    array1_par[int_loc + 1] = array1_par[int_loc]
    array1_par[int_loc + 30] = int_loc
    for int_index in range(int_loc, int_loc + 2):
        array2_par[int_loc][int_index] = int_loc
    array2_par[int_loc][int_loc - 1] = array2_par[int_loc][int_loc - 1] + 1
    array2_par[int_loc + 20][int_loc] = array1_par[int_loc]
    g.int_glob = 5


def proc7(int_par_i1, int_par_i2):
    return int_par_i2 + int_par_i1 + 2


def proc6(enum_par_in):
    enum_par_out = enum_par_in
    if not func3(enum_par_in):
        enum_par_out = IDENT4
    if enum_par_in == IDENT1:
        enum_par_out = IDENT1
    elif enum_par_in == IDENT2:
        enum_par_out = IDENT1
    elif enum_par_in == IDENT5:
        enum_par_out = IDENT3
    return enum_par_out


def proc5(g):
    g.char1 = "A"
    g.bool_glob = False


def proc4(g):
    bool_loc = g.char1 == "A"
    g.bool_glob = bool_loc or g.bool_glob
    g.char2 = "B"


def proc3(ptr_par_out, g):
    if g.ptr_glb is not None:
        ptr_par_out = g.ptr_glb.ptr_comp
    else:
        g.int_glob = 100
    g.ptr_glb.int_comp = proc7(10, g.int_glob)
    return ptr_par_out


def proc2(int_par_io, g):
    int_loc = int_par_io + 10
    enum_loc = 0
    while True:
        if g.char1 == "A":
            int_loc = int_loc - 1
            int_par_io = int_loc - g.int_glob
            enum_loc = IDENT1
        if enum_loc == IDENT1:
            break
    return int_par_io


def proc1(ptr_par_in, g):
    next_record = ptr_par_in.ptr_comp = g.ptr_glb.copy()
    ptr_par_in.int_comp = 5
    next_record.int_comp = ptr_par_in.int_comp
    next_record.ptr_comp = ptr_par_in.ptr_comp
    next_record.ptr_comp = proc3(next_record.ptr_comp, g)
    if next_record.discr == IDENT1:
        next_record.int_comp = 6
        next_record.enum_comp = proc6(ptr_par_in.enum_comp)
        next_record.ptr_comp = g.ptr_glb.ptr_comp
        next_record.int_comp = proc7(next_record.int_comp, 10)
    else:
        ptr_par_in = next_record.copy()
    next_record.ptr_comp = None
    return ptr_par_in


def proc0(loops):
    g = State()
    g.ptr_glb_next = Record()
    g.ptr_glb = Record(g.ptr_glb_next, IDENT1, IDENT3, 40, "DHRYSTONE PROGRAM, SOME STRING")
    string1 = "DHRYSTONE PROGRAM, 1'ST STRING"
    g.array2[8][7] = 10
    for _ in range(loops):
        proc5(g)
        proc4(g)
        int_loc1 = 2
        int_loc2 = 3
        string2 = "DHRYSTONE PROGRAM, 2'ND STRING"
        enum_loc = IDENT2
        g.bool_glob = not func2(string1, string2, g)
        while int_loc1 < int_loc2:
            int_loc3 = 5 * int_loc1 - int_loc2
            int_loc3 = proc7(int_loc1, int_loc2)
            int_loc1 = int_loc1 + 1
        proc8(g.array1, g.array2, int_loc1, int_loc3, g)
        g.ptr_glb = proc1(g.ptr_glb, g)
        char_index = "A"
        while char_index <= g.char2:
            if enum_loc == func1(char_index, "C"):
                enum_loc = proc6(IDENT1)
            char_index = chr(ord(char_index) + 1)
        int_loc3 = int_loc2 * int_loc1
        int_loc2 = int_loc3 // int_loc1
        int_loc2 = 7 * (int_loc3 - int_loc2) - int_loc1
        int_loc1 = proc2(int_loc1, g)


def now_us():
    if hasattr(time, "ticks_us"):
        return time.ticks_us()
    return time.perf_counter_ns() // 1000


def main():
    loops = int(sys.argv[1]) if len(sys.argv) > 1 else LOOPS
    best = 0
    for _ in range(3):
        t0 = now_us()
        proc0(loops)
        dt = now_us() - t0
        rate = loops * 1000000 // max(1, dt)
        best = max(best, rate)
    print("pystones_per_s", best)


main()
