"""Spine checks: every module imports, layers only import downwards (also through string imports
and at import time), the import graph has no cycle, the CLI lists its commands, and the code
passes ruff."""

from __future__ import annotations

import ast
import importlib
import json
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from import_graph import DOTTED, a_cycle, import_graph, strongly_connected

import guides_pl
from guides_pl import cli

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "guides_pl"

# Lower layers never import upper ones (docs/architecture.md). zoo is usable from any layer; the
# top-level helpers (stats.py, extras.py, ...) sit below data; cli / lightning_cli / quickstart / upgrade on top.
LAYERS = ["data", "envs", "policies", "instructor", "guidance", "reflector", "evaluation", "experiments"]
ENTRY_POINTS = {"cli", "lightning_cli", "quickstart", "upgrade"}


def _modules() -> list[str]:
    return [m.name for m in pkgutil.walk_packages(guides_pl.__path__, "guides_pl.")]


def _imported_layers(path: Path) -> set[str]:
    """The top-level guides_pl modules that `path` imports: import statements (lazy ones too) and
    dotted module paths in string constants."""
    tree = ast.parse(path.read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and DOTTED.match(node.value):
            names = [node.value.split(":")[0]]
        for n in names:
            parts = n.split(".")
            if parts[0] == "guides_pl" and len(parts) > 1:
                found.add(parts[1])
    return found


def test_string_imports_are_seen_by_the_layer_check(tmp_path):
    f = tmp_path / "m.py"
    f.write_text('TABLE = {"go": "guides_pl.evaluation.rollout:run_rollouts"}\nX = "guides_pl is nice."\n')
    assert _imported_layers(f) == {"evaluation"}


@pytest.mark.parametrize("name", _modules())
def test_module_imports(name):
    module = importlib.import_module(name)
    assert module.__name__ == name and module.__spec__ is not None


def test_importing_a_layer_loads_no_upper_layer():
    """Import the layers bottom-up in one fresh interpreter: after every module of a layer is
    imported, no module of a layer above it may be in sys.modules (an import hidden behind a
    helper function or a registry would pass the AST check)."""
    code = (
        "import importlib, json, pkgutil, sys\n"
        f"layers = {LAYERS!r}\n"
        "leaks = {}\n"
        "for i, layer in enumerate(layers):\n"
        "    pkg = importlib.import_module('guides_pl.' + layer)\n"
        "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'): importlib.import_module(m.name)\n"
        f"    upper = set(layers[i + 1:]) | {ENTRY_POINTS!r}\n"
        "    bad = sorted(m for m in sys.modules if m.startswith('guides_pl.') and m.split('.')[1] in upper)\n"
        "    if bad: leaks[layer] = bad\n"
        "print(json.dumps(leaks))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    leaks = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not leaks, f"importing a layer loaded upper layers: {leaks}"


@pytest.mark.parametrize("layer", LAYERS)
def test_layers_only_import_downwards(layer):
    upper = set(LAYERS[LAYERS.index(layer) + 1 :]) | ENTRY_POINTS
    offenders = {
        str(p.relative_to(ROOT)): sorted(_imported_layers(p) & upper) for p in (PKG / layer).rglob("*.py")
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"{layer} imports upper layers: {offenders}"


def test_top_level_helpers_are_the_bottom_floor():
    """stats.py, extras.py and the other top-level helpers import no layer (zoo aside)."""
    helpers = [p for p in PKG.glob("*.py") if p.stem not in ENTRY_POINTS | {"__init__"}]
    offenders = {p.name: sorted(_imported_layers(p) & (set(LAYERS) | ENTRY_POINTS)) for p in helpers}
    assert helpers and not {k: v for k, v in offenders.items() if v}, offenders


def test_the_import_graph_has_no_cycle():
    """Every import of guides_pl/ (top-level, lazy, TYPE_CHECKING, and "guides_pl.x.y[:name]"
    strings) as a module graph: no module may reach itself (tests/import_graph.py)."""
    graph = import_graph(PKG)
    assert sum(map(len, graph.values())) > 200  # the reader sees the imports (289 edges on 19 Dec)
    cycles = strongly_connected(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(a_cycle(graph, c)) for c in cycles)


def test_the_cycle_check_sees_lazy_and_string_imports(tmp_path):
    pkg = tmp_path / "guides_pl"
    (pkg / "low").mkdir(parents=True)
    for f in ("__init__.py", "low/__init__.py"):
        (pkg / f).write_text("")
    (pkg / "low" / "a.py").write_text("def f():\n    from guides_pl.low.b import g\n")
    (pkg / "low" / "b.py").write_text('TABLE = {"x": "guides_pl.low.a:f"}\n'
                                      'CMD = ["python", "-m", "guides_pl.low.c"]\n')
    (pkg / "low" / "c.py").write_text("import guides_pl.low.b\n")
    graph = import_graph(pkg)
    assert strongly_connected(graph) == [{"guides_pl.low.a", "guides_pl.low.b"}]
    assert a_cycle(graph, {"guides_pl.low.a", "guides_pl.low.b"}) == ["guides_pl.low.a", "guides_pl.low.b", "guides_pl.low.a"]


def test_help_lists_every_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in list(cli.LIGHTNING_COMMANDS) + list(cli.COMMANDS):
        assert f"  {name} " in out


def test_every_registered_command_exists():
    for name, (target, _) in cli.COMMANDS.items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), name


def test_unknown_command_fails(capsys):
    assert cli.main(["frobnicate"]) == 2
    assert "unknown command" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff not installed")
def test_ruff_clean():
    proc = subprocess.run(["ruff", "check", "guides_pl", "tests", "benchmarks"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_console_script_help():
    proc = subprocess.run([sys.executable, "-m", "guides_pl.cli", "--help"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0 and "collect" in proc.stdout


def test_every_package_is_a_regular_package():
    """Namespace packages (a folder without __init__.py) are left out of a wheel by setuptools'
    find_packages; guides_pl itself once was one."""
    missing = [str(d.relative_to(ROOT)) for d in [PKG, *PKG.rglob("*")]
               if d.is_dir() and d.name != "__pycache__" and any(d.glob("*.py")) and not (d / "__init__.py").exists()]
    assert not missing, f"folders without __init__.py: {missing}"
