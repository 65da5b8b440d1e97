"""The firmware's build: cross-module constant folding (protocol.constfold), and what its cache is keyed on."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

import firmware_py
from protocol.constfold import FoldError, fold_constants
from protocol.toolchain import StageError, stage_firmware

CONSTS = """\
from micropython import const
A = const(5)
NEG = const(-3)
UNUSED = const(7)
KEPT = const(9)
"""


def test_imported_and_attribute_consts_become_numbers_on_their_lines():
    user = """\
from pkg.consts import (
    A,
    NEG,
)
import pkg.consts as c


def f(x):
    return x + A * NEG + c.A + c.A.bit_length()
"""
    out = fold_constants({"pkg.consts": CONSTS, "pkg.user": user})
    folded = out["pkg.user"].splitlines()
    assert folded[0] == "pass"  # the import brought only consts
    assert folded[1:4] == ["", "", ""]  # its lines stay lines
    assert folded[8] == "    return x + 5 * (-3) + 5 + (5).bit_length()"
    assert len(folded) == len(user.splitlines())
    # the definer's consts nobody names any more are its own now (kept out of its globals)
    assert "_A = const(5)" in out["pkg.consts"] and "_UNUSED = const(7)" in out["pkg.consts"]


def test_a_name_the_module_binds_or_uses_in_an_fstring_is_left_alone():
    user = """\
from pkg.consts import A, KEPT
import pkg.consts as c


def f(A):
    return A + c.UNUSED


def g():
    return f"{KEPT}"
"""
    out = fold_constants({"pkg.consts": CONSTS, "pkg.user": user})
    assert out["pkg.user"].splitlines()[0] == "from pkg.consts import A, KEPT"  # A is an argument: not folded
    assert "return A + 7" in out["pkg.user"]
    assert "KEPT = const(9)" in out["pkg.consts"] and "\nA = const(5)" in out["pkg.consts"]
    assert "_UNUSED = const(7)" in out["pkg.consts"]


def test_a_module_used_as_an_object_keeps_every_name_and_a_reexport_keeps_its_import():
    escapes = "import pkg.consts as c\n\n\ndef f():\n    return getattr(c, 'A')\n"
    out = fold_constants({"pkg.consts": CONSTS, "pkg.escapes": escapes})
    assert out["pkg.consts"] == CONSTS and out["pkg.escapes"] == escapes
    middle = "from pkg.consts import A\n\nB = A + 1\n"
    last = "from pkg.middle import A\n\nC = A\n"
    out = fold_constants({"pkg.consts": CONSTS, "pkg.middle": middle, "pkg.last": last})
    assert out["pkg.middle"] == "from pkg.consts import A\n\nB = 5 + 1\n"  # pkg.last still reads A from it
    assert "\nA = const(5)" in out["pkg.consts"]


def test_folded_modules_compute_what_the_sources_compute():
    user = "from pkg.consts import A, NEG\nimport pkg.consts as c\n\nVALUE = (A - NEG) * c.KEPT\n"
    results = []
    for sources in ({"pkg.consts": CONSTS, "pkg.user": user},
                    fold_constants({"pkg.consts": CONSTS, "pkg.user": user})):
        saved = {k: sys.modules.get(k) for k in ("micropython", "pkg", "pkg.consts", "pkg.user")}
        try:
            sys.modules["micropython"] = types.SimpleNamespace(const=lambda x: x)
            pkg = sys.modules["pkg"] = types.ModuleType("pkg")
            for name in ("pkg.consts", "pkg.user"):
                mod = sys.modules[name] = types.ModuleType(name)
                setattr(pkg, name.split(".")[1], mod)
                exec(compile(sources[name], name, "exec"), mod.__dict__)
            results.append(sys.modules["pkg.user"].VALUE)
        finally:
            for k, v in saved.items():
                if v is None:
                    sys.modules.pop(k, None)
                else:
                    sys.modules[k] = v
    assert results == [72, 72]


def test_a_module_that_does_not_parse_is_named():
    with pytest.raises(FoldError, match=r"pkg\.bad: line 1"):
        fold_constants({"pkg.consts": CONSTS, "pkg.bad": "def f(:\n"})


def test_staging_refuses_a_source_that_does_not_parse_in_one_line(tmp_path):
    pkg = tmp_path / "fw"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "broken.py").write_text("x = (\n")
    with pytest.raises(StageError, match=r"fw\.broken: line 1"):
        stage_firmware(pkg, tmp_path / "out")


def test_the_staged_firmware_is_folded_line_for_line():
    """What a board gets (and the SIL compiles): the firmware's fishlink and DYNAMIXEL names as numbers in the
    modules that use them, each module as many lines as its source, the generated tables' unused names private."""
    src = Path(firmware_py.__file__).resolve().parent
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        staged = stage_firmware(src, Path(tmp), skip=("__pycache__",))
        changed = 0
        for path in sorted(src.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            text = path.read_text()
            out = (staged / path.relative_to(src)).read_text()
            assert out.count("\n") == text.count("\n"), path.name
            changed += out != text
        failsafe = (staged / "failsafe.py").read_text()
        msgs = (staged / "gen" / "fishlink_msgs.py").read_text()
    assert changed >= 10
    assert "fl.FAULT_" in (src / "failsafe.py").read_text() and "fl.FAULT_" not in failsafe
    assert "\n_SYNC0 = const(165)" in msgs  # framing used it; it is a number there now


def test_the_mpy_cross_version_is_asked_once_per_installed_tool(tmp_path, monkeypatch):
    """Each simulator start keys its .mpy build on mpy-cross's version: remembered in the cache folder under the
    tool's size and mtime (asking costs a process start), asked again when the tool is reinstalled."""
    import os

    from hil_sim import firmware

    calls = tmp_path / "calls"
    tool = tmp_path / "mpy-cross"
    tool.write_text(f"#!/bin/sh\necho x >> {calls}\necho 'mpy-cross v9'\n")
    tool.chmod(0o755)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    for _ in range(2):
        firmware._mpy_cross_version.cache_clear()
        assert firmware._mpy_cross_version(str(tool)) == "mpy-cross v9\n"
    assert calls.read_text().count("x") == 1
    stat = tool.stat()
    os.utime(tool, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))  # reinstalled
    firmware._mpy_cross_version.cache_clear()
    assert firmware._mpy_cross_version(str(tool)) == "mpy-cross v9\n" and calls.read_text().count("x") == 2
    firmware._mpy_cross_version.cache_clear()


def test_a_cache_file_is_replaced_whole_or_not_at_all(tmp_path):
    from hil_sim.cache import replaced

    path = tmp_path / "sub" / "known.json"
    with replaced(path) as f:
        f.write("old")
    with pytest.raises(RuntimeError):
        with replaced(path) as f:
            f.write("half of the new")
            raise RuntimeError("interrupted")
    assert path.read_text() == "old" and sorted(p.name for p in path.parent.iterdir()) == ["known.json"]


def test_plain_module_integers_nothing_rebinds_become_consts_on_their_lines():
    from protocol.constfold import promote_plain_constants

    src = """\
BITS = 24
MASK = (1 << BITS) - 1  # derived
A, B = 0xAA, -1
SET_LATER = 5
STORED_BY_OTHERS = 6
NOT_INT = 1.5
BIG = 1 << 40
ARG = 3
LOOPED = 0
TAKEN = 7


def f(ARG):
    global SET_LATER
    SET_LATER = 1
    for LOOPED in range(2):
        pass
    return MASK + A + B + TAKEN
"""
    other = "import pkg.m as m\n\n\ndef g():\n    m.STORED_BY_OTHERS = 1\n"
    out = promote_plain_constants({"pkg.m": src, "pkg.other": other})["pkg.m"].splitlines()
    assert out[0] == "BITS = const(24)"
    assert out[1] == "MASK = const(16777215)  # derived"
    assert out[2] == "A = const(170); B = const(-1)"
    assert out[3:9] == src.splitlines()[3:9]  # rebound, stored by another module, a float, a long int, an argument
    assert out[8] == "LOOPED = 0" and out[9] == "TAKEN = const(7)"
    assert len(out) == len(src.splitlines())
    # and the build folds them: within the module mpy-cross does it, other modules' uses become numbers
    folded = fold_constants({"pkg.m": src, "pkg.user": "from pkg.m import TAKEN\n\n\ndef h():\n    return TAKEN\n"})
    assert folded["pkg.user"].splitlines() == ["pass", "", "", "def h():", "    return 7"]
