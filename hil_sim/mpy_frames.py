"""How big each function's frame is in a MicroPython .mpy file, mapped to the function in its source.

MicroPython's VM keeps a call's locals and value stack (n_state words) and its exception handlers (3 words each)
on the C stack when they fit in 11 words (py/objfun.c, VM_MAX_STATE_ON_STACK), else it allocates them on the
GC heap for the call and frees them after, found by a first-fit scan from the lowest free block, so its cost
grows with what the heap holds (the boot once kept a reserve low in the heap for such frames). This reads the
prelude of every bytecode function in a .mpy (format 6, as tools/mpy-tool.py in MicroPython's repository does)
and finds its function in the source by the lines its line table covers, so that a test can hold every function
of the steady cycle to 11 words.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

STACK_FRAME_WORDS = 11  # py/objfun.c: VM_MAX_STATE_ON_STACK = 11 * sizeof(mp_uint_t)
EXC_STACK_WORDS = 3  # py/bc.h: mp_exc_stack_t {handler, val_sp, prev_exc}
MPY_VERSION = 6
_CODE_BYTECODE, _CODE_NATIVE_PY, _CODE_NATIVE_VIPER = 0, 1, 2  # kind_len & 3 (MP_CODE_BYTECODE = 2 + 0, ...)
_OBJ_TUPLE, _OBJ_STR, _OBJ_BYTES = 10, 5, 6
_SCOPE_VIPERRELOC, _SCOPE_VIPERRODATA, _SCOPE_VIPERBSS = 0x10, 0x20, 0x40
_ARCH_FLAGS_PRESENT = 0x40


class MpyFormatError(ValueError):
    pass


@dataclass(frozen=True)
class RawCode:
    """One bytecode function (or class body, or module) of a .mpy: its frame and the source lines it has code on."""

    n_state: int
    n_exc_stack: int
    lines: tuple[int, ...]

    @property
    def frame_words(self) -> int:
        return self.n_state + EXC_STACK_WORDS * self.n_exc_stack

    @property
    def on_heap(self) -> bool:
        return self.frame_words > STACK_FRAME_WORDS


class _Reader:
    def __init__(self, data: bytes, name: str):
        self.data = data
        self.pos = 0
        self.name = name

    def byte(self) -> int:
        if self.pos >= len(self.data):
            raise MpyFormatError(f"{self.name}: truncated .mpy")
        b = self.data[self.pos]
        self.pos += 1
        return b

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise MpyFormatError(f"{self.name}: truncated .mpy")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def uint(self) -> int:
        value = 0
        while True:
            b = self.byte()
            value = (value << 7) | (b & 0x7F)
            if not b & 0x80:
                return value


def _skip_obj(r: _Reader) -> None:
    kind = r.byte()
    if kind <= 4:  # fun table, None, False, True, Ellipsis
        return
    if kind == _OBJ_TUPLE:
        for _ in range(r.uint()):
            _skip_obj(r)
        return
    if kind > 10:
        raise MpyFormatError(f"{r.name}: unknown constant kind {kind}")
    r.take(r.uint() + (1 if kind in (_OBJ_STR, _OBJ_BYTES) else 0))


def _prelude(code: bytes) -> tuple[int, int, tuple[int, ...]]:
    """(n_state, n_exc_stack, source lines with code) from a bytecode function's prelude (py/bc.h)."""
    r = _Reader(code, "prelude")
    z = r.byte()  # xSSSSEAA, then xFSSKAED while the top bit is set
    n_state, n_exc, n_pos, n_kw = (z >> 3) & 0xF, (z >> 2) & 1, z & 3, 0
    n = 0
    while z & 0x80:
        z = r.byte()
        n_state |= (z & 0x30) << (2 * n)
        n_exc |= (z & 0x02) << n
        n_pos |= (z & 0x4) << n
        n_kw |= ((z & 0x08) >> 3) << n
        n += 1
    n_info = n_cell = n = 0
    while True:  # xIIIIIIC
        z = r.byte()
        n_info |= ((z & 0x7E) >> 1) << (6 * n)
        n_cell |= (z & 1) << n
        n += 1
        if not z & 0x80:
            break
    info_end = r.pos + n_info
    for _ in range(1 + n_pos + n_kw):  # simple name and argument names
        r.uint()
    line, lines = 1, set()
    while r.pos < info_end:  # (bytecode, line) increments: 0LLBBBBB, or 1LLLBBBB LLLLLLLL
        c = r.byte()
        if c & 0xF if c & 0x80 else c & 0x1F:
            lines.add(line)  # that much bytecode is on this line
        line += c >> 5 if not c & 0x80 else ((c << 4) & 0x700) | r.byte()
    lines.add(line)  # the rest of the bytecode
    lines.discard(1)  # a scope's set-up before its first line
    return n_state + 1, n_exc, tuple(sorted(lines))


def read_mpy(path: str | Path) -> list[RawCode]:
    """Every bytecode raw code of a .mpy file (native and viper ones have no VM frame and are left out)."""
    r = _Reader(Path(path).read_bytes(), str(path))
    header = r.take(4)
    if header[0] != ord("M") or header[1] != MPY_VERSION:
        raise MpyFormatError(f"{path}: not a version {MPY_VERSION} .mpy")
    if header[2] & _ARCH_FLAGS_PRESENT:
        r.uint()
    n_qstr, n_obj = r.uint(), r.uint()
    for _ in range(n_qstr):
        n = r.uint()
        if not n & 1:  # not a static qstr: its bytes and a NUL
            r.take((n >> 1) + 1)
    for _ in range(n_obj):
        _skip_obj(r)
    out: list[RawCode] = []
    _read_raw_code(r, out)
    return out


def _read_raw_code(r: _Reader, out: list[RawCode]) -> None:
    kind_len = r.uint()
    kind, has_children, size = kind_len & 3, (kind_len >> 2) & 1, kind_len >> 3
    code = r.take(size)
    if kind == _CODE_BYTECODE:
        out.append(RawCode(*_prelude(code)))
    elif kind == _CODE_NATIVE_PY:
        r.uint()  # prelude offset
    else:
        flags = r.uint()
        if kind == _CODE_NATIVE_VIPER:
            rodata = r.uint() if flags & _SCOPE_VIPERRODATA else 0
            if flags & _SCOPE_VIPERBSS:
                r.uint()
            r.take(rodata)
            if flags & _SCOPE_VIPERRELOC:
                while (op := r.byte()) != 0xFF:
                    if op & 1:
                        r.uint()
                    op >>= 1
                    if op <= 5 and op & 1:
                        r.uint()
        else:  # inline assembler
            r.uint()
            r.uint()
    if has_children:
        for _ in range(r.uint()):
            _read_raw_code(r, out)


def _functions(source: str) -> list[tuple[str, int, int]]:
    """(qualified name, first line, last line) of every function in a module's source."""
    found: list[tuple[str, int, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                found.append((name, child.lineno, child.end_lineno or child.lineno))
                visit(child, name + ".<locals>.")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return found


def frames(mpy_path: str | Path, source_path: str | Path) -> dict[str, RawCode]:
    """{qualified name: its raw code} for the functions of a module compiled to mpy_path from source_path (the
    innermost function whose lines hold all of a raw code's lines is its own)."""
    functions = _functions(Path(source_path).read_text(encoding="utf-8"))
    out: dict[str, RawCode] = {}
    for code in read_mpy(mpy_path):
        if not code.lines:
            continue
        lo, hi = code.lines[0], code.lines[-1]
        holders = [(last - first, name) for name, first, last in functions if first <= lo and hi <= last]
        if holders:
            out[min(holders)[1]] = code
    return out
