"""Issue 32 item 4: every path that the docs, the README and the code's docstrings and comments cite
exists, and `guides-pl --help` names each subcommand of the commands that have them.

A cited path is a backticked or linked relative path (`guides_pl/x/y.py`, `tests/test_z.py`,
`configs/...`, `docs/...`, a file beside the citing one, or a package path such as
`policies/checkpoint_io.py`), or one written plainly starting at a top folder of this repository
(`tests/test_z.py`). Paths outside this repository (robomimic's `robomimic/scripts/train.py`,
run outputs such as `runs/...`) and templates (`<name>`, `*`, `...`) are not ours to check."""

from __future__ import annotations

import ast
import io
import re
import tokenize
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "guides_pl"
TOP = {"guides_pl", "tests", "configs", "docs", "scripts", "benchmarks", "model_zoo"}
SUBPACKAGES = {p.name for p in PKG.iterdir() if (p / "__init__.py").is_file()}
EXT = r"(?:py|md|yaml|yml|toml|sh|json|txt)"
QUOTED = re.compile(r"`([^`\s]+)`|\]\(([^)\s]+)\)")
PATH = re.compile(rf"^(?:\./)?[\w.-]+(?:/[\w.-]+)*(?:\.{EXT}|/)$")
PLAIN = re.compile(rf"(?<![\w/.-])((?:tests|guides_pl|configs|docs|scripts|benchmarks|model_zoo)/[\w./-]*\.{EXT})\b")
SKIP_DOCS = {"docs/results"}  # results pages quote run outputs and old configs by design (history)


def _docs() -> list[Path]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    index = ROOT / "docs/results/index.md"  # the results' index is a page to keep, unlike the pages it lists
    return [p for p in pages if not any(p.is_relative_to(ROOT / s) for s in SKIP_DOCS)] + [index] * index.is_file()


def _python_text(path: Path) -> str:
    """Docstrings and comments of a module (what a reader is told), not its code."""
    src = path.read_text()
    parts = []
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                parts.append(doc)
    parts += [t.string for t in tokenize.generate_tokens(io.StringIO(src).readline) if t.type == tokenize.COMMENT]
    return "\n".join(parts)


def _cited(text: str) -> set[tuple[str, bool]]:
    """(token, is a link) of every backticked, linked or plainly written path-like token."""
    out = {(m.group(1) or m.group(2), m.group(2) is not None) for m in QUOTED.finditer(text)}
    out |= {(m.group(1), False) for m in PLAIN.finditer(text)}
    return {(t.split("::")[0].split("#")[0].rstrip(",.;:"), link) for t, link in out}


def _ours(token: str, link: bool) -> bool:
    if not token or "://" in token or token.startswith(("/", "~", "$", "../")) or "..." in token:
        return False
    if any(c in token for c in "<>*{}[]()|=") or not PATH.match(token):
        return False
    first = token.removeprefix("./").split("/")[0]
    if "/" in token.rstrip("/"):
        return first in TOP | SUBPACKAGES
    # a bare name: a link (beside the citing page) or a test module; other bare names are too often
    # another project's script (`dataset_states_to_obs.py`) or a run's output (`result.json`)
    return link or bool(re.match(r"^test_\w+\.py$", token))


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _exists(token: str, cited_in: Path) -> bool:
    token = token.removeprefix("./")
    return any((base / token).exists() for base in (ROOT, PKG, ROOT / "tests", cited_in.parent))


def _missing(sources: list[tuple[Path, str]]) -> list[str]:
    return sorted({f"{_rel(p)}: {t}" for p, text in sources for t, link in _cited(text)
                   if _ours(t, link) and not _exists(t, p)})


def test_every_path_the_docs_cite_exists() -> None:
    assert not _missing([(p, p.read_text()) for p in _docs()])


TEST_NAME = re.compile(r"`(test_\w+)(?:\[[^\]`]*\])?`")


def _missing_tests(sources: list[tuple[Path, str]]) -> list[str]:
    """Backticked test names (`test_x`, `test_x[param]`) that no tests/*.py defines."""
    defined = {n.name for f in (ROOT / "tests").glob("*.py") for n in ast.walk(ast.parse(f.read_text()))
               if isinstance(n, ast.FunctionDef)}
    return sorted({f"{_rel(p)}: {m.group(1)}" for p, text in sources for m in TEST_NAME.finditer(text)
                   if m.group(1) not in defined})


def test_every_test_the_docs_name_exists() -> None:
    assert not _missing_tests([(p, p.read_text()) for p in _docs()])


def test_every_path_a_docstring_or_comment_cites_exists() -> None:
    assert not _missing([(p, _python_text(p)) for p in sorted(PKG.rglob("*.py"))])


def test_the_check_sees_drift(tmp_path: Path) -> None:
    """The kinds of drift issue 32 found are caught (so the tests above cannot pass vacuously)."""
    doc = tmp_path / "doc.md"
    text = ("atomic writers in `data/tempfiles.py`; see `tests/test_envs_snapshot.py` and "
            "[the arms](arms.md); a test in tests/test_known_cycle.py; kept: `robomimic/scripts/train.py`, "
            "`runs/<name>/last.ckpt`, `guides_pl/atomic.py`, `configs/trainer/cpu.yaml`")
    found = sorted(t for t, link in _cited(text) if _ours(t, link) and not _exists(t, doc))
    assert found == ["arms.md", "data/tempfiles.py", "tests/test_envs_snapshot.py", "tests/test_known_cycle.py"]
    named = "`test_known_cycle_is_gone` holds; `test_layers_only_import_downwards[layer]` checks"
    assert _missing_tests([(doc, named)]) == [f"{_rel(doc)}: test_known_cycle_is_gone"]


def _subcommands(parser) -> list[str]:
    import argparse

    return [name for action in parser._actions if isinstance(action, argparse._SubParsersAction)
            for name in action.choices]


@pytest.mark.parametrize("name", ["analyze", "memory", "zoo", "reflector"])
def test_help_names_every_subcommand(name: str) -> None:
    import importlib

    from guides_pl import cli

    target, text = cli.COMMANDS[name]
    module = importlib.import_module(target.split(":")[0])
    builder = getattr(module, "build_parser", None) or getattr(module, "_parser", None)
    if builder is None:
        pytest.skip(f"{target} has no parser builder")
    subs = _subcommands(builder())
    assert subs, f"{name} has no subcommands"
    buf = io.StringIO()
    with redirect_stdout(buf):
        cli.main(["--help"])
    line = next(ln for ln in buf.getvalue().splitlines() if ln.split()[:1] == [name])
    assert [s for s in subs if s not in line] == [], line
