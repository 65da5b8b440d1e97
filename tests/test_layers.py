"""The layers (docs/architecture.md): who may import whom, enforced on every import statement in the tree
(function-local ones too).

    host_sdk/cli/   the crankfish command: may import everything below
    hil_sim/        emulators, plant, SIL, the sim:// transport     } neither imports the other
    host_sdk/       Fish client, transports registry, flash, logs  }
    protocol/       specs, CPython codecs, codegen, vectors, toolchain lookup
    firmware_py/    sealed: only itself and what MicroPython has
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROJECT = {"firmware_py", "protocol", "host_sdk", "hil_sim"}
ALLOWED = {
    "firmware_py": {"firmware_py"},
    "protocol": {"protocol"},
    "host_sdk": {"host_sdk", "protocol", "firmware_py"},
    "hil_sim": {"hil_sim", "protocol", "firmware_py"},
    "host_sdk.cli": {"host_sdk", "protocol", "firmware_py", "hil_sim"},
}
# what MicroPython has (the firmware imports nothing else)
MICROPYTHON = {"gc", "math", "sys", "struct", "json", "os", "select", "termios", "time", "micropython", "machine",
               "array", "tty", "hashlib", "binascii", "errno", "io", "random", "uctypes"}


def layer_of(path: Path, root: Path) -> str:
    rel = path.relative_to(root).parts
    if rel[0] == "host_sdk" and len(rel) > 1 and rel[1] in ("cli", "cli.py"):
        return "host_sdk.cli"
    return rel[0]


def imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def violations(root: Path) -> list[str]:
    found = []
    for package in sorted(PROJECT):
        for path in sorted((root / package).rglob("*.py")):
            layer = layer_of(path, root)
            for line, name in imports(path):
                top = name.split(".")[0]
                where = f"{path.relative_to(root)}:{line}"
                if top in PROJECT and top not in ALLOWED[layer]:
                    found.append(f"{where}: {layer} imports {name}")
                elif layer == "firmware_py" and top not in PROJECT and top not in MICROPYTHON:
                    found.append(f"{where}: firmware_py imports {name} (not in MicroPython)")
    return found


def test_every_import_keeps_to_the_layers():
    assert violations(ROOT) == []


@pytest.mark.parametrize("package,source,flagged", [
    ("hil_sim", "def f():\n    from host_sdk import client\n", "hil_sim imports host_sdk"),
    ("host_sdk", "import hil_sim.sil\n", "host_sdk imports hil_sim.sil"),
    ("protocol", "from host_sdk import errors\n", "protocol imports host_sdk"),
    ("firmware_py", "import numpy\n", "firmware_py imports numpy (not in MicroPython)"),
    ("firmware_py", "from protocol import fishlink\n", "firmware_py imports protocol"),
])
def test_the_rule_catches_a_forbidden_import(tmp_path, package, source, flagged):
    for name in PROJECT:
        (tmp_path / name).mkdir()
    (tmp_path / package / "bad.py").write_text(source)
    (tmp_path / "host_sdk" / "cli").mkdir()
    (tmp_path / "host_sdk" / "cli" / "ok.py").write_text("import hil_sim\nimport host_sdk\n")  # the top may
    found = violations(tmp_path)
    assert len(found) == 1 and flagged in found[0], found


def _firmware_imports(module: str) -> list[str]:
    """The firmware_py modules `module` imports (a `from package import module` counts as the module)."""
    path = ROOT / Path(*module.split("."))
    source = path.with_suffix(".py") if path.with_suffix(".py").exists() else path / "__init__.py"
    out = []
    for node in ast.walk(ast.parse(source.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("firmware_py"):
            out.append(node.module)
            for alias in node.names:
                sub = ROOT / Path(*f"{node.module}.{alias.name}".split("."))
                if sub.with_suffix(".py").exists() or (sub / "__init__.py").exists():
                    out.append(f"{node.module}.{alias.name}")
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.startswith("firmware_py")]
    # viper: an optional import (MicroPython's emitter), and loops, its fallbacks: loaded by the module that tries
    # them
    packages = {"firmware_py", "firmware_py.gen", "firmware_py.viper", "firmware_py.loops"}
    return [m for m in out if m not in packages]


@pytest.mark.parametrize("hal", ["unix", "board"])
def test_boot_preloads_every_firmware_module_after_what_it_imports(hal):
    """boot.preload() keeps the heap peak at start small only if it loads each module after its imports, and
    loads all of them (a module it misses would be imported inside another one's import)."""
    from firmware_py import boot

    order = list(boot.MODULES) + [boot.HAL_MODULES[hal], "firmware_py.hal"]
    position = {m: k for k, m in enumerate(order)}
    other_hals = set(boot.HAL_MODULES.values()) - {boot.HAL_MODULES[hal]}  # make_hal imports only the one named
    for m in order:
        for dep in _firmware_imports(m):
            if dep == m or dep in other_hals or dep in boot.ON_DEMAND:
                continue
            assert dep in position, f"{m} imports {dep}, which preload() does not load"
            assert position[dep] < position[m], f"preload() loads {m} before {dep}, which it imports"
