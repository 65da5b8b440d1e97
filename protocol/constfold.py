"""Cross-module constant folding for the firmware's build: what mpy-cross does inside one module, across them.

MicroPython folds a `NAME = const(N)` only in the module that defines it. Another module's `from m import NAME`
or `m.NAME` is a dictionary entry and a lookup at run time, and the defining module keeps every such name in its
globals (heap on a board). Staging (protocol.toolchain.stage_firmware) therefore rewrites the package's sources
before mpy-cross:
- in each module, a name imported from another module's const() table, or `alias.NAME` of such a module
  imported as `alias`, becomes the number; an import left bringing nothing becomes `pass`;
- then in the defining module, a const() that no other module names any more is renamed `_NAME`, which
  MicroPython keeps out of the module's globals.

Before both, a module-level integer that nothing ever rebinds (`NAME = 20`, `NAME = 1 << 29`, a tuple of them)
is promoted to `NAME = const(...)` (`promote_plain_constants`): MicroPython looks a plain global up at every use,
and keeps it, and its interned name, on the heap.

Every line stays on its line, so a board's tracebacks give the source's line numbers. A name a module binds
itself (an assignment, an argument, a `for` target...) is left alone, as are names inside f-strings, and a
module used other than as `alias.NAME` (passed, stored, star-imported) keeps all its names. The sources stay
runnable as they are: this is a build step, text to text.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field


class FoldError(ValueError):
    """A module the folding cannot read (a syntax error): one line naming it."""


@dataclass
class _Module:
    name: str
    text: str
    tree: ast.Module
    consts: dict[str, int] = field(default_factory=dict)
    edits: list[tuple[int, int, str]] = field(default_factory=list)  # (start byte, end byte, new text)


def const_table(tree: ast.Module) -> dict[str, int]:
    """The module-level `NAME = const(<integer literal>)` of a module: {NAME: value}."""
    out: dict[str, int] = {}
    for node in tree.body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)
                and isinstance(node.value, ast.Call) and isinstance(node.value.func, ast.Name)
                and node.value.func.id == "const" and len(node.value.args) == 1 and not node.value.keywords):
            try:
                value = ast.literal_eval(node.value.args[0])
            except ValueError:
                continue
            if isinstance(value, int) and not isinstance(value, bool):
                out[node.targets[0].id] = value
    return out


_SMALL = 1 << 30  # const() values stay small integers on a 32-bit board
_OPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
        ast.FloorDiv: lambda a, b: a // b, ast.LShift: lambda a, b: a << b, ast.RShift: lambda a, b: a >> b,
        ast.BitOr: lambda a, b: a | b, ast.BitAnd: lambda a, b: a & b, ast.BitXor: lambda a, b: a ^ b}


def _int_value(node: ast.AST, known: dict[str, int]) -> int | None:
    """The value of an integer expression of literals and `known` names (+ - * // << >> | & ^, unary -),
    None for anything else or a value that would not be a small integer on a board."""
    if isinstance(node, ast.Constant) and isinstance(node.value, int) and not isinstance(node.value, bool):
        value = node.value
    elif isinstance(node, ast.Name) and node.id in known:
        value = known[node.id]
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        inner = _int_value(node.operand, known)
        value = None if inner is None else -inner
    elif isinstance(node, ast.BinOp) and type(node.op) in _OPS:
        a, b = _int_value(node.left, known), _int_value(node.right, known)
        if a is None or b is None or (isinstance(node.op, (ast.LShift, ast.RShift)) and not 0 <= b < 64) or (
                isinstance(node.op, ast.FloorDiv) and b == 0):
            return None
        value = _OPS[type(node.op)](a, b)
    else:
        return None
    return value if -_SMALL <= value < _SMALL else None


def promote_plain_constants(sources: dict[str, str]) -> dict[str, str]:
    """{module: source} with each module-level integer that nothing rebinds written as a const(): `NAME = 20`
    becomes `NAME = const(20)`, `A, B = 1, 2` becomes `A = const(1); B = const(2)` on the same line, a value
    computed from earlier ones (`MASK = (1 << BITS) - 1`) its number. Left alone: a name stored anywhere else in
    its module (another assignment, `global`, an argument, a loop target), a name another module of the package
    stores to (`m.NAME = ...`), and anything but small integers."""
    trees = {name: _parse(name, text) for name, text in sources.items()}
    stored_elsewhere: set[str] = set()
    for tree in trees.values():
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and not isinstance(n.ctx, ast.Load):
                stored_elsewhere.add(n.attr)
    out = {}
    for name, text in sources.items():
        tree = trees[name]
        once = _assigned_once(tree)
        known = const_table(tree)
        offsets = _Offsets(text)
        edits = []
        for node in tree.body:
            if not isinstance(node, ast.Assign) or len(node.targets) != 1 or node.lineno != node.end_lineno:
                continue
            target, value = node.targets[0], node.value
            if isinstance(target, ast.Name):
                pairs = [(target, value)]
            elif (isinstance(target, ast.Tuple) and isinstance(value, ast.Tuple)
                  and len(target.elts) == len(value.elts) and all(isinstance(t, ast.Name) for t in target.elts)):
                pairs = list(zip(target.elts, value.elts, strict=True))
            else:
                continue
            if isinstance(value, ast.Call):
                continue  # const() already, or a call
            values = [_int_value(v, known) for _, v in pairs]
            if any(v is None for v in values) or any(t.id not in once or t.id in stored_elsewhere for t, _ in pairs):
                continue
            for (t, _), v in zip(pairs, values, strict=True):
                known[t.id] = v
            mod_text = "; ".join(f"{t.id} = const({v})" for (t, _), v in zip(pairs, values, strict=True))
            edits.append((*offsets.span(node), mod_text))
        out[name] = _apply(text, edits)
    return out


def _assigned_once(tree: ast.Module) -> set[str]:
    """The names a module binds exactly once, by a plain assignment: not also an argument, a def or class, an
    import, a `global`/`nonlocal`, an exception name, or assigned again."""
    stores: dict[str, int] = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Name) and not isinstance(n.ctx, ast.Load):
            stores[n.id] = stores.get(n.id, 0) + 1
    return {name for name, count in stores.items() if count == 1} - _bound_names(tree, set(), names_stored=False)


def _bound_names(tree: ast.Module, skip: set[int], names_stored: bool = True) -> set[str]:
    """Every name the module binds anywhere, but in the import statements `skip` (ids of nodes) (and, without
    `names_stored`, but by assignments and other stores to a plain name)."""
    bound: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and not isinstance(node.ctx, ast.Load):
            if names_stored:
                bound.add(node.id)
        elif isinstance(node, ast.arg):
            bound.add(node.arg)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            bound.add(node.name)
        elif isinstance(node, (ast.Global, ast.Nonlocal)):
            bound.update(node.names)
        elif isinstance(node, ast.ExceptHandler) and node.name:
            bound.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in skip:
            bound.update((a.asname or a.name).split(".")[0] for a in node.names)
    return bound


class _Offsets:
    """Byte offsets of (line, column) positions: the ast's columns count UTF-8 bytes."""

    def __init__(self, text: str) -> None:
        self.starts = [0]
        for line in text.encode().splitlines(keepends=True):
            self.starts.append(self.starts[-1] + len(line))

    def span(self, node: ast.AST) -> tuple[int, int]:
        return (self.starts[node.lineno - 1] + node.col_offset,  # type: ignore[attr-defined]
                self.starts[node.end_lineno - 1] + node.end_col_offset)  # type: ignore[attr-defined]


def _module_refs(mod: _Module, modules: set[str]) -> tuple[dict[str, str], dict[str, tuple[str, str]], list]:
    """This module's top-level names for the package's modules (`from p import m as x`, `import p.m as x`), the
    names it imports from them ({local: (module, name)}) and the statements that bind those names."""
    aliases: dict[str, str] = {}
    direct: dict[str, tuple[str, str]] = {}
    imports = []
    for node in mod.tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                if f"{node.module}.{a.name}" in modules:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
                elif node.module in modules:
                    direct[a.asname or a.name] = (node.module, a.name)
            if node.module in modules:
                imports.append(node)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.asname and a.name in modules:
                    aliases[a.asname] = a.name
                    if node not in imports:
                        imports.append(node)
    return aliases, direct, imports


def reads(mod: _Module, modules: set[str]) -> set[tuple[str, str]]:
    """What this module reads of the package's modules, as (module, name): its imports from them (at any
    depth) and its `alias.name` uses. A module it uses otherwise (passed, stored, given to getattr), a star
    import, or a dotted `import p.m` (attributes then reached by a path) gives (module, "*")."""
    out: set[tuple[str, str]] = set()
    aliases, _, _ = _module_refs(mod, modules)
    attr_values = set()
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.ImportFrom) and node.module in modules:
            out.update((node.module, a.name) for a in node.names)
        elif isinstance(node, ast.Import):
            out.update((a.name, "*") for a in node.names if a.name in modules and not a.asname)
        elif isinstance(node, ast.Attribute):
            attr_values.add(id(node.value))
            if isinstance(node.value, ast.Name) and node.value.id in aliases:
                out.add((aliases[node.value.id], node.attr))
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.Name) and node.id in aliases and id(node) not in attr_values:
            out.add((aliases[node.id], "*"))
    return out


def _fold_uses(mod: _Module, tables: dict[str, dict[str, int]], modules: set[str],
               read_elsewhere: set[tuple[str, str]], offsets: _Offsets) -> None:
    """Edits that replace this module's uses of other modules' consts by their values, and drop from its imports
    the names it no longer needs (unless another module reads that name from this one)."""
    aliases_all, direct_all, imports = _module_refs(mod, modules)
    bound = _bound_names(mod.tree, {id(n) for n in imports})
    direct = {local: tables[m][n] for local, (m, n) in direct_all.items()
              if n in tables.get(m, {}) and m != mod.name and local not in bound}
    aliases = {local: m for local, m in aliases_all.items() if m in tables and m != mod.name and local not in bound}
    in_fstring = {id(n) for j in ast.walk(mod.tree) if isinstance(j, ast.JoinedStr) for n in ast.walk(j)}
    stored = {(n.value.id, n.attr) for n in ast.walk(mod.tree) if isinstance(n, ast.Attribute)
              and not isinstance(n.ctx, ast.Load) and isinstance(n.value, ast.Name)}
    parents = {id(c): p for p in ast.walk(mod.tree) for c in ast.iter_child_nodes(p)}
    unfolded: set[str] = set()
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id in direct:
            if id(node) in in_fstring:
                unfolded.add(node.id)
                continue
            value = direct[node.id]
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
              and node.attr in tables[aliases[node.value.id]] and isinstance(node.ctx, ast.Load)
              and id(node) not in in_fstring and node.lineno == node.end_lineno
              and (node.value.id, node.attr) not in stored):
            value = tables[aliases[node.value.id]][node.attr]
        else:
            continue
        parent = parents.get(id(node))
        wrap = value < 0 or (isinstance(parent, ast.Attribute) and parent.value is node)
        mod.edits.append((*offsets.span(node), f"({value})" if wrap else str(value)))
    everything_read = (mod.name, "*") in read_elsewhere
    for node in imports:
        if not isinstance(node, ast.ImportFrom):
            continue
        keep = [a for a in node.names if (a.asname or a.name) not in direct or (a.asname or a.name) in unfolded
                or everything_read or (mod.name, a.asname or a.name) in read_elsewhere]
        if len(keep) == len(node.names):
            continue
        stmt = "pass" if not keep else f"from {node.module} import " + ", ".join(
            a.name + (f" as {a.asname}" if a.asname else "") for a in keep)
        stmt += "\n" * (node.end_lineno - node.lineno)  # the lines it spanned stay lines
        mod.edits.append((*offsets.span(node), stmt))


def _apply(text: str, edits: list[tuple[int, int, str]]) -> str:
    data = text.encode()
    for start, end, new in sorted(edits, reverse=True):
        data = data[:start] + new.encode() + data[end:]
    return data.decode()


def _parse(name: str, text: str) -> ast.Module:
    try:
        return ast.parse(text)
    except SyntaxError as exc:
        raise FoldError(f"{name}: line {exc.lineno}: {exc.msg}") from None


def fold_constants(sources: dict[str, str]) -> dict[str, str]:
    """{module name: source} of one package -> the same modules folded (see the module's docstring). Raises
    FoldError naming a module whose source does not parse."""
    sources = promote_plain_constants(sources)
    mods = {name: _Module(name, text, _parse(name, text)) for name, text in sources.items()}
    for mod in mods.values():
        mod.consts = const_table(mod.tree)
    modules = set(mods)
    tables = {name: m.consts for name, m in mods.items() if m.consts}
    read_by = {name: reads(m, modules) for name, m in mods.items()}
    for name, mod in mods.items():
        elsewhere = set().union(*(r for other, r in read_by.items() if other != name))
        _fold_uses(mod, tables, modules, elsewhere, _Offsets(mod.text))
    # second round: a const that no other module names any more becomes its defining module's own
    folded = {name: _Module(name, _apply(m.text, m.edits), ast.Module(body=[], type_ignores=[]), m.consts)
              for name, m in mods.items()}
    for mod in folded.values():
        mod.tree = _parse(mod.name, mod.text)
    read_by = {name: reads(m, modules) for name, m in folded.items()}
    for name, mod in folded.items():
        still = set().union(*(r for other, r in read_by.items() if other != name))
        if not mod.consts or (name, "*") in still:
            continue
        once = _assigned_once(mod.tree)
        taken = _bound_names(mod.tree, set())
        private = {n for n in mod.consts if (name, n) not in still and n in once and not n.startswith("_")
                   and "_" + n not in taken}
        offsets = _Offsets(mod.text)
        mod.edits = [(*offsets.span(n), "_" + n.id) for n in ast.walk(mod.tree)
                     if isinstance(n, ast.Name) and n.id in private]
    return {name: _apply(m.text, m.edits) for name, m in folded.items()}
