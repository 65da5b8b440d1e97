"""numba's njit where numba is installed, else a stand-in that leaves the function as plain Python.

The simulator's hot loops (plant step, servo loops, battery) are written once, as plain numeric Python on
floats and float arrays; numba compiles them. `func.py_func` is always the plain version (tests compare).
"""

from __future__ import annotations

try:
    from numba import njit as _njit

    COMPILED = True
except ImportError:  # pragma: no cover - only where numba has no wheel: same results, slower
    _njit = None
    COMPILED = False


def njit(func):
    """Compile func (cached on disk, GIL released) or, without numba, return it with .py_func = itself."""
    if _njit is not None:
        return _njit(cache=True, nogil=True)(func)
    func.py_func = func
    return func


def slot(array: str, index: int, doc: str = "", kind: type = float) -> property:
    """A named attribute that is one element of a float array the compiled code works on:
    `x = slot("s", S_X, "head x (m)")` reads and writes self.s[S_X] (as `kind`: float, int or bool)."""

    def get(self):
        return kind(getattr(self, array)[index])

    def put(self, value) -> None:
        getattr(self, array)[index] = value

    return property(get, put, doc=doc)
