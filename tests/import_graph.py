"""The module-level import graph of guides_pl/, read from the source (no import runs).

An edge `a -> b` is any import statement in `a` that names `b`: top-level, lazy (inside a
function), under `if TYPE_CHECKING:`, and dotted paths in string constants ("guides_pl.x.y" or
"guides_pl.x.y:name", what `importlib.import_module` dispatches and command tables hold).
`from pkg import name` points at the module that defines `name` when `pkg/__init__.py` says so
(its own `from ... import name` or a lazy-export table), else at the package itself, so a
package's re-export table is not mistaken for an import of every module it lists. A string
right after "-m" in a list (`[sys.executable, "-m", "guides_pl.cli", ...]`) starts another
interpreter, not an import, and is no edge (the quickstart runs each step as `guides-pl` would).
"""

from __future__ import annotations

import ast
import re
from collections import deque
from pathlib import Path

# "guides_pl.layer.module" or "guides_pl.layer.module:function" inside a string: a dispatch by name
# (importlib.import_module, a command table, a registry) is an import too.
DOTTED = re.compile(r"^guides_pl\.([a-z_]+)(?:\.[a-z_0-9]+)*(?::[A-Za-z_0-9]+)?$")


def module_files(pkg: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under `pkg` (a package's name is its __init__)."""
    out = {}
    for p in sorted(pkg.rglob("*.py")):
        parts = list(p.relative_to(pkg.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _deepest_module(name: str, modules: dict[str, Path]) -> str | None:
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        if ".".join(parts[:i]) in modules:
            return ".".join(parts[:i])
    return None


def _absolute(node: ast.ImportFrom, mod: str, is_pkg: bool) -> str:
    if not node.level:
        return node.module or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _package_exports(tree: ast.Module) -> dict[str, str]:
    """name -> defining module, from a package __init__: `from x import name` and lazy tables
    ({"Name": "guides_pl.pkg.mod"} or {"Name": "mod"})."""
    out: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                out[a.asname or a.name] = node.module
        elif isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values, strict=True):
                if isinstance(k, ast.Constant) and isinstance(v, ast.Constant) and isinstance(v.value, str):
                    out.setdefault(str(k.value), v.value)
    return out


def import_graph(pkg: Path) -> dict[str, set[str]]:
    """module -> the guides_pl modules it imports (see the module docstring)."""
    modules = module_files(pkg)
    trees = {m: ast.parse(p.read_text(), filename=str(p)) for m, p in modules.items()}
    exports = {m: _package_exports(t) for m, t in trees.items() if modules[m].name == "__init__.py"}

    def resolve_from(target: str, name: str) -> str | None:
        if f"{target}.{name}" in modules:  # `from pkg import submodule`
            return f"{target}.{name}"
        if target in exports and name in exports[target]:
            where = exports[target][name]
            where = where if where.startswith("guides_pl.") else f"{target}.{where}"
            return _deepest_module(where, modules) or target
        return _deepest_module(target, modules)

    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, tree in trees.items():
        is_pkg = modules[mod].name == "__init__.py"
        spawned = _subprocess_targets(tree)
        for node in ast.walk(tree):
            if id(node) in spawned:
                continue
            targets: list[str | None] = []
            if isinstance(node, ast.Import):
                targets = [_deepest_module(a.name, modules) for a in node.names if a.name.startswith("guides_pl")]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(node, mod, is_pkg)
                if base.split(".")[0] == "guides_pl":
                    targets = [resolve_from(base, a.name) for a in node.names]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and DOTTED.match(node.value):
                targets = [_deepest_module(node.value.split(":")[0], modules)]
            graph[mod].update(t for t in targets if t and t != mod)
    return graph


def _subprocess_targets(tree: ast.AST) -> set[int]:
    """ids of the string nodes that follow a "-m" in a list or tuple literal."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.List | ast.Tuple):
            for a, b in zip(node.elts, node.elts[1:], strict=False):
                if isinstance(a, ast.Constant) and a.value == "-m" and isinstance(b, ast.Constant):
                    out.add(id(b))
    return out


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[set[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(comp)
            elif child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph.get(child, ())))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return out


def a_cycle(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """One shortest cycle through the component's first module, as [a, b, ..., a]."""
    start = min(component)
    prev: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for nxt in sorted(graph[node] & component):
            if nxt == start:
                path = [node]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return [start, *reversed(path[:-1]), start] if len(path) > 1 else [start, node, start]
            if nxt not in prev:
                prev[nxt] = node
                queue.append(nxt)
    return sorted(component)
