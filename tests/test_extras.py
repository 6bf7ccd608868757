"""Optional features name their pip extra when it is missing; pyproject declares what the package
imports, and keeps single-feature libraries out of the base install."""

from __future__ import annotations

import ast
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

import numpy as np
import pytest

from guides_pl.extras import EXTRAS, MissingExtraError, require

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[1]


def _requirement_name(req: str) -> str:
    for sep in "<>=!~[; ":
        req = req.split(sep)[0]
    return req.strip().lower().replace("_", "-")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


@pytest.mark.parametrize("module", sorted(EXTRAS))
def test_a_missing_extra_is_named(module, monkeypatch):
    monkeypatch.setitem(sys.modules, module, None)  # makes `import module` raise ImportError
    extra, dist, _ = EXTRAS[module]
    with pytest.raises(MissingExtraError, match=rf"guides-pl\[{extra}\].*{dist}"):
        require(module)


def test_the_reflector_index_without_faiss_names_its_extra(monkeypatch):
    from guides_pl.reflector.index import VectorIndex

    monkeypatch.setitem(sys.modules, "faiss", None)
    index = VectorIndex(dim=4, ann_threshold=8)
    with pytest.raises(MissingExtraError, match=r"guides-pl\[reflector\]"):
        index.add(np.arange(8), np.random.default_rng(0).normal(size=(8, 4)).astype(np.float32))


def test_single_feature_libraries_are_extras_not_base_dependencies():
    project = _pyproject()["project"]
    base = {_requirement_name(r) for r in project["dependencies"]}
    extras = project["optional-dependencies"]
    for extra, dist, _ in EXTRAS.values():
        assert dist not in base, f"{dist} is only needed by one feature: keep it in the [{extra}] extra"
        assert any(_requirement_name(r) == dist for r in extras[extra]), f"[{extra}] does not list {dist}"
    assert "guides-pl[all]" in extras["dev"], "the test install must bring every optional feature"


def _third_party_imports() -> set[str]:
    found: set[str] = set()
    for path in (ROOT / "guides_pl").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module.split(".")[0])
    return {m for m in found if m not in sys.stdlib_module_names and m != "guides_pl"}


# Imported only to load it in the right order, and installed with the pinned torch build itself.
_COMES_WITH = {"triton": "torch"}


def test_every_directly_imported_distribution_is_declared():
    project = _pyproject()["project"]
    declared = {_requirement_name(r) for r in project["dependencies"]}
    for reqs in project["optional-dependencies"].values():
        declared |= {_requirement_name(r) for r in reqs}
    dists = packages_distributions()
    undeclared = {}
    for module in sorted(_third_party_imports()):
        names = {d.lower().replace("_", "-") for d in dists.get(module, [])}
        if not names:  # not installed here: only EXTRAS-guarded imports may be absent
            assert module in EXTRAS, f"guides_pl imports {module}, which is not installed"
            continue
        if not names & declared and _COMES_WITH.get(module) not in declared:
            undeclared[module] = sorted(names)
    assert not undeclared, f"imported directly but not declared in pyproject.toml: {undeclared}"
