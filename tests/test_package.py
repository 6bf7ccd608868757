"""Spine checks: every module imports and compiles, layers only import downwards, the CLI lists
its commands, and the code passes ruff."""

from __future__ import annotations

import ast
import compileall
import importlib
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import guides_pl
from guides_pl import cli

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "guides_pl"

# Lower layers never import upper ones (docs/architecture.md). zoo is usable from any layer.
LAYERS = ["data", "envs", "policies", "instructor", "guidance", "reflector", "evaluation"]


def _modules() -> list[str]:
    return [m.name for m in pkgutil.walk_packages(guides_pl.__path__, "guides_pl.")]


def test_package_compiles():
    assert compileall.compile_dir(str(PKG), quiet=1, force=True)


@pytest.mark.parametrize("name", _modules())
def test_module_imports(name):
    importlib.import_module(name)


def _imported_layers(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for n in names:
            parts = n.split(".")
            if parts[0] == "guides_pl" and len(parts) > 1:
                found.add(parts[1])
    return found


@pytest.mark.parametrize("layer", LAYERS)
def test_layers_only_import_downwards(layer):
    upper = set(LAYERS[LAYERS.index(layer) + 1 :]) | {"cli", "lightning_cli", "quickstart"}
    if layer in ("data", "envs"):  # siblings at the bottom: data may use envs lazily to collect defaults
        upper -= {"data", "envs"}
    offenders = {
        str(p.relative_to(ROOT)): sorted(_imported_layers(p) & upper) for p in (PKG / layer).rglob("*.py")
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"{layer} imports upper layers: {offenders}"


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
    assert guides_pl.__file__ is not None
