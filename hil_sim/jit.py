"""numba's njit where numba is installed, else a stand-in that leaves the function as plain Python.

The simulator's hot loops (plant step, servo loops, battery) are written once, as plain numeric Python on
floats and float arrays; numba compiles them. `func.py_func` is always the plain version (tests compare).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from hil_sim.cache import cache_folder

# numba's on-disk cache is keyed by the file a compiled function is in, not by the files it calls: an edit to
# battery.py left plant/core.py's cached kernel with the old battery inlined. The cache goes to a folder named
# by a hash of every module with compiled code (unless NUMBA_CACHE_DIR is set), so a change to any recompiles.
_COMPILED_SOURCES = ("jit.py", "battery.py", "xc430.py", "plant/core.py")


def _cache_dir() -> str:
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in _COMPILED_SOURCES:
        try:
            digest.update((root / name).read_bytes())
        except OSError:
            pass
    return str(cache_folder("numba") / digest.hexdigest()[:16])


os.environ.setdefault("NUMBA_CACHE_DIR", _cache_dir())

_BLAS_PROBE = "scipy.linalg.cython_blas"  # what numba imports to learn whether compiled code has a BLAS


def _load_numba_arrays_without_blas_check() -> None:
    """Load numba's array library with its BLAS check answered "none". The check imports scipy.linalg, ~0.2 s
    at every simulator start (a third of `forward`'s), so that compiled np.dot and the like may call BLAS; the
    simulator's compiled code has no linear algebra (numba then uses its own loops for it anyway). scipy.linalg
    itself imports as usual afterwards, for whatever wants it (model fits)."""
    import sys

    if _BLAS_PROBE in sys.modules:
        return  # there already: nothing to save
    sys.modules[_BLAS_PROBE] = None  # importing it raises ImportError at once (scipy.linalg is not loaded)
    try:
        import numba.np.arraymath  # noqa: F401 - its _check_blas() runs at import
    finally:
        if _BLAS_PROBE in sys.modules and sys.modules[_BLAS_PROBE] is None:
            del sys.modules[_BLAS_PROBE]


try:
    from numba import njit as _njit

    COMPILED = True
    _load_numba_arrays_without_blas_check()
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
    `x = slot("s", S_X, "head x (m)")` reads and writes self.s[S_X] (as `kind`: float, int or bool). Its two
    functions are made for it, the way namedtuple makes its own (the array's name and the index in their code, no
    getattr call): the servos' and the battery's slots are read a dozen times a simulated control cycle."""
    if not array.isidentifier() or not isinstance(index, int):
        raise ValueError(f"slot: {array!r}[{index!r}] is not an attribute name and an index")
    scope = {"_kind": kind}
    exec(f"def get(self):\n    return _kind(self.{array}[{index}])\n"  # noqa: S102
         f"def put(self, value):\n    self.{array}[{index}] = value\n", scope)
    return property(scope["get"], scope["put"], doc=doc)
