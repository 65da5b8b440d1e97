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
               "array", "tty", "hashlib", "binascii", "errno", "io", "random"}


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
