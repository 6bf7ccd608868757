"""`guides_pl.reflector.memory`'s modules import in one direction only (no circle, not even lazily)."""

from __future__ import annotations

import ast
from pathlib import Path

import guides_pl.reflector.memory as memory_pkg

# bottom to top: a module may import only modules on a lower floor
FLOORS = [{"schema", "dedup"}, {"io", "index"}, {"store"}, {"seed"}, {"cli"}]
PKG = "guides_pl.reflector.memory"


def _floor(name: str) -> int:
    return next(i for i, names in enumerate(FLOORS) if name in names)


def _imports(path: Path) -> set[str]:
    """Sibling modules `path` imports, wherever the import statement is (top level, function, TYPE_CHECKING)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith(PKG + "."):
                out.add(node.module.split(".")[3])
            elif node.module == PKG:
                out.update(a.name for a in node.names)  # `from ...memory import io` or a package-level name
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[3] for a in node.names if a.name.startswith(PKG + "."))
    return out


def test_every_module_has_a_floor() -> None:
    modules = {p.stem for p in Path(memory_pkg.__file__).parent.glob("*.py")} - {"__init__"}
    assert modules == set().union(*FLOORS)


def test_imports_point_down_only() -> None:
    here = Path(memory_pkg.__file__).parent
    bad = [f"{p.stem} -> {dep}" for p in sorted(here.glob("*.py")) if p.stem != "__init__"
           for dep in sorted(_imports(p)) if _floor(dep if dep in set().union(*FLOORS) else "cli") >= _floor(p.stem)]
    assert not bad, f"imports that do not point down: {bad}"


def test_public_names_import_from_the_package() -> None:
    from guides_pl.reflector import AddReport, ExecutionLog, ExecutionLogError, Record
    from guides_pl.reflector.memory import SOURCES, text_hash
    from guides_pl.reflector.memory import AddReport as A2
    from guides_pl.reflector.memory import ExecutionLog as E2

    assert (A2, E2) == (AddReport, ExecutionLog)
    assert issubclass(ExecutionLogError, RuntimeError) and Record.__dataclass_fields__["score"].default is None
    assert SOURCES == ("instructor", "reflector", "demo") and text_hash("A b.", "c") == text_hash("a  b", "c")
