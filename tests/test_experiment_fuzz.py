"""Fuzz `guides-pl experiment --dry-run` with hostile or careless configs: every input either
validates (exit 0) or ends in one line on stderr with exit 2 — never a traceback, never work
done (nothing is written under output_dir)."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from guides_pl.experiments.experiment_cli import main

DATA = {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": "d.hdf5"}}
GOOD = {"name": "fuzz", "base_ckpt": "b.ckpt", "data": DATA, "seeds": [0],
        "finetune": {"aem": {"d_aem": 8}, "min_epochs": 1}, "trainer": {"accelerator": "cpu"},
        "rollout": {"n_episodes": 2, "horizon": 10}, "rollout_policy": {"source": "instructor", "tau_sim": 0.9},
        "arms": [{"name": "control", "guidance": "none"}, {"name": "guides"},
                 {"name": "oracle", "train_from": "guides", "rollout": {"source": "expert_oracle"}}]}
# where a careless edit lands: every section, nested options, arms, the fields that name code
PATHS = [("name",), ("base_ckpt",), ("seeds",), ("arms",), ("evaluator",), ("output_dir",), ("data",),
         ("data", "class_path"), ("data", "init_args"), ("data", "init_args", "batch_size"), ("finetune",),
         ("finetune", "aem"), ("finetune", "aem", "d_aem"), ("finetune", "lr"), ("finetune", "trainable"),
         ("trainer",), ("trainer", "max_epochs"), ("trainer", "logger"), ("rollout",), ("rollout", "n_episodes"),
         ("rollout", "horizon"), ("rollout_policy",), ("rollout_policy", "source"), ("rollout_policy", "oracle"),
         ("rollout_policy", "rewrite"), ("arms", 0), ("arms", 1, "finetune"), ("arms", 1, "data"),
         ("arms", 2, "rollout"), ("arms", 2, "rollout", "corrupt_p"), ("arms", 2, "train_from"), ("arms", 1, "name"),
         ("arms", 0, "ablation"), ("arms", 0, "kind")]

leaves = (st.none() | st.booleans() | st.integers(-3, 3) | st.floats(allow_nan=True, allow_infinity=True)
          | st.text(max_size=6) | st.sampled_from(["os.system", "os:system", "../../x", "telepathy", "guides_pl.cli",
                                                   "guides_pl.data.RobomimicDataModule", "class_path", "[a]", ""]))
values = st.recursive(leaves, lambda inner: st.lists(inner, max_size=3)
                      | st.dictionaries(st.text(max_size=6) | st.sampled_from(["class_path", "init_args"]), inner,
                                        max_size=3), max_leaves=6)


def _set(doc: dict, path: tuple, value: object) -> dict:
    node = doc
    for key in path[:-1]:
        if isinstance(node, dict) and key in node:
            nxt = node[key]
        elif isinstance(node, list) and isinstance(key, int) and key < len(node):
            nxt = node[key]
        else:
            return doc
        if not isinstance(nxt, dict | list):
            return doc
        node = nxt
    last = path[-1]
    if isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int) and last < len(node)):
        node[last] = value
    return doc


def _dry_run(text: str) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "exp.yaml"
        cfg.write_text(text)
        for name in ("b.ckpt", "d.hdf5"):  # the inputs GOOD names (relative: run from the folder)
            (Path(tmp) / name).write_bytes(b"")
        err = io.StringIO()
        here = os.getcwd()
        os.chdir(tmp)
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                rc = main(["--config", str(cfg), "--dry-run", "--output-dir", str(Path(tmp) / "runs")])
        finally:
            os.chdir(here)
        lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
        assert rc in (0, 2), (rc, text)
        if rc == 2:
            assert len(lines) == 1 and lines[0].startswith("guides-pl experiment: "), (text, err.getvalue())
        assert not (Path(tmp) / "runs").exists()
        return rc


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(PATHS), values), min_size=1, max_size=3),
       extra=st.dictionaries(st.text(min_size=1, max_size=6), values, max_size=1))
def test_mutated_configs_fail_on_one_line(edits: list, extra: dict) -> None:
    doc = yaml.safe_load(yaml.safe_dump(GOOD))
    for path, value in edits:
        doc = _set(doc, path, value)
    doc.update(extra)
    _dry_run(yaml.safe_dump(doc, allow_unicode=True))


@settings(max_examples=40, deadline=None)
@given(text=st.text(max_size=40) | st.sampled_from(["{", "[1, 2]", "arms: 3", "- a", "!!python/object:os.system {}",
                                                    "__base__: exp.yaml", "__base__: [1]", "__base__: nope.yaml"]))
def test_arbitrary_text_fails_on_one_line(text: str) -> None:
    _dry_run(text)


def test_the_good_config_validates() -> None:
    """The fuzz's starting point is accepted, so the tests above exercise more than refusals."""
    assert _dry_run(yaml.safe_dump(GOOD)) == 0
