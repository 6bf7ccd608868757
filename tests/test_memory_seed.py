"""`guides-pl memory seed` on real collected Lift demos labeled with directions: every distinct
(condition, instruction) pair is stored once under the task a rollout retrieves with, the
Reflector's own query with a demo's condition finds that demo's instruction, seeding twice adds
nothing, bad input names the file and field and leaves an existing store as it was, and a
Reflector config seeds its log at build."""

from __future__ import annotations

import shutil
import sqlite3
from collections import Counter
from pathlib import Path

import h5py
import pytest

from guides_pl.cli import main as cli
from guides_pl.data.datamodule import RobomimicDataModule
from guides_pl.reflector.embed import HashingEmbedder
from guides_pl.reflector.llm import TemplateLLM
from guides_pl.reflector.loop import ReflectorConfig
from guides_pl.reflector.memory import ExecutionLog, ExecutionLogError
from guides_pl.reflector.memory.seed import plan_seed, seed_log


@pytest.fixture(scope="module")
def labeled(lift_hdf5_dir_labeled: Path) -> Path:
    return lift_hdf5_dir_labeled


def _pairs(path: Path, filter_key: str | None) -> list[tuple[str, str, str, int]]:
    """(demo, condition, instruction, step) of every parsed labeled step, read with h5py alone."""
    out = []
    with h5py.File(path, "r") as f:
        demos = ([d.decode() for d in f["mask"][filter_key][()]] if filter_key
                 else sorted(f["data"], key=lambda d: int(d.split("_")[1])))
        for d in demos:
            ig = f["data"][d]["instructions"]
            cond, act, ok = ig["condition"].asstr()[()], ig["next_action"].asstr()[()], ig["parsed"][()]
            out += [(d, str(cond[t]), str(act[t]), t) for t in range(len(ok)) if ok[t]]
    return out


def _snapshot(store: Path) -> tuple[list, list]:
    """Every record (without its vector) and every meta row of a store, read with sqlite3 alone."""
    conn = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        recs = conn.execute("SELECT id, task_id, condition, action, source, run_id, episode, step, created_at, "
                            "last_seen, count FROM records ORDER BY id").fetchall()
        return recs, conn.execute("SELECT key, value FROM meta ORDER BY key").fetchall()
    finally:
        conn.close()


def test_seed_stores_each_distinct_pair_under_the_rollout_task(labeled: Path, tmp_path: Path, capsys) -> None:
    steps = _pairs(labeled, "train")
    distinct = {(c, a) for _, c, a, _ in steps}
    assert len(distinct) >= 5  # directions labels: several phases, several directions
    # the policy a rollout runs was trained on this file: its checkpoint's task is the data module's
    dm = RobomimicDataModule(str(labeled), batch_size=4)
    dm.setup()
    task = dm.task_descriptions[0]

    # exact-text dedup only: one record per distinct pair
    with ExecutionLog(tmp_path / "exact.sqlite", embedder=HashingEmbedder(), dedup_threshold=None) as log:
        rep = seed_log(log, plan_seed([labeled], filter_key="train"))
        assert rep.added == len(log) == len(distinct) and rep.duplicates == 0 and rep.tasks == [task]
        recs = list(log.records())
        assert {(r.condition, r.action) for r in recs} == distinct and {r.task for r in recs} == {task}
        assert {r.source for r in recs} == {"demo"}
        first = {}
        for d, c, a, t in steps:
            first.setdefault((c, a), (d, t))
        for r in recs:  # provenance: the pair's first occurrence, the file by name and content hash
            d, t = first[(r.condition, r.action)]
            assert (r.episode, r.step) == (int(d.split("_")[1]), t)
            assert r.run_id.startswith(f"seed:{labeled.name}:sha256=") and r.run_id.endswith(f":{d}")
        # the Reflector's own query (template diagnosis of an answer with this condition) finds the instruction
        per_cond = Counter(c for c, _ in distinct)
        for c, a in distinct:
            query = TemplateLLM().diagnose(f"Condition: {c}", task)
            found = log.search(query, k=per_cond[c], task=task)
            assert a in [r.action for r in found] and {r.condition for r in found} == {c}, (c, a)

    # the CLI with exact-text dedup: one record per distinct pair too
    exact = tmp_path / "exact_cli.sqlite"
    assert cli(["memory", "seed", "--store", str(exact), "--data", str(labeled), "--filter-key", "train",
                "--embedder", "hashing", "--dedup-threshold", "none"]) == 0
    assert f"{len(distinct)} records added, 0 duplicates" in capsys.readouterr().out

    # the CLI, with the store's default near-duplicate folding: added + folded = distinct pairs
    store = tmp_path / "m.sqlite"
    args = ["memory", "seed", "--store", str(store), "--data", str(labeled), "--filter-key", "train",
            "--embedder", "hashing"]
    assert cli(args) == 0
    line = capsys.readouterr().out.strip()
    assert cli(["memory", "stats", "--store", str(store), "--json"]) == 0
    import json

    st = json.loads(capsys.readouterr().out)
    n = st["records"]
    assert 0 < n <= len(distinct) and st["tasks"] == {task: n} and st["sources"] == {"demo": n}
    assert line.startswith(f"seeded {store}: {n} records added, {len(distinct) - n} duplicates "
                           f"({len(distinct)} distinct pairs of {len(steps)} labeled steps in 3 demos") and repr(task) in line

    # seeding again adds nothing and changes nothing (not even the records' counts)
    before = _snapshot(store)
    assert cli(args) == 0
    again = capsys.readouterr().out
    assert "0 records added" in again and "already seeded: lift_labeled.hdf5" in again
    assert _snapshot(store) == before


def test_more_demos_of_a_seeded_file_add_only_their_new_pairs(labeled: Path, tmp_path: Path) -> None:
    train, every = {(c, a) for _, c, a, _ in _pairs(labeled, "train")}, {(c, a) for _, c, a, _ in _pairs(labeled, None)}
    with ExecutionLog(tmp_path / "m.sqlite", embedder=HashingEmbedder(), dedup_threshold=None) as log:
        seed_log(log, plan_seed([labeled], filter_key="train", max_demos=1))
        n1 = len(log)
        assert 0 < n1 < len(train)
        rep = seed_log(log, plan_seed([labeled]))  # another selection of the same file: seeded too
        assert len(log) == len(every) and rep.added == len(every) - n1 and rep.duplicates == n1


def test_bad_input_names_file_and_field_and_leaves_the_store_unchanged(labeled: Path, lift_hdf5: Path,
                                                                      tmp_path: Path, capsys) -> None:
    store = tmp_path / "m.sqlite"
    assert cli(["memory", "seed", "--store", str(store), "--data", str(labeled), "--max-demos", "2",
                "--embedder", "hashing"]) == 0
    capsys.readouterr()
    before = _snapshot(store)
    assert before[0]

    broken = tmp_path / "no_next_action.hdf5"
    shutil.copy(labeled, broken)
    with h5py.File(broken, "r+") as f:
        del f["data/demo_3/instructions/next_action"]
    cases = [([str(labeled), str(broken)], [], [str(broken), "data/demo_3/instructions/next_action"]),
             ([str(lift_hdf5)], [], [str(lift_hdf5), "instructions", "guides-pl label"]),
             ([str(labeled)], ["--filter-key", "nope"], [str(labeled), "mask/nope", "train", "valid"]),
             ([str(labeled), str(tmp_path / "missing.hdf5")], [], [str(tmp_path / "missing.hdf5"), "no such file"])]
    for data, extra, words in cases:
        argv = ["memory", "seed", "--store", str(store), "--embedder", "hashing", *extra]
        for d in data:
            argv += ["--data", d]
        assert cli(argv) == 2, data
        err = capsys.readouterr().err
        assert "error:" in err and all(w in err for w in words), (words, err)
        assert _snapshot(store) == before
    # a missing input never creates a store either
    assert cli(["memory", "seed", "--store", str(tmp_path / "new.sqlite"), "--embedder", "hashing",
                "--data", str(broken)]) == 2
    assert not (tmp_path / "new.sqlite").exists()

    # a failure inside the write (vectors of another embedder than the store's) rolls the whole seed back
    other = tmp_path / "relabeled.hdf5"  # another file: not yet seeded
    shutil.copy(labeled, other)
    with h5py.File(other, "r+") as f:
        f["data"].attrs["note"] = "a copy"
    with ExecutionLog(store, embedder=HashingEmbedder(dim=64)) as log, pytest.raises(ExecutionLogError, match="refusing to mix"):
        seed_log(log, plan_seed([other]))
    assert _snapshot(store) == before


def test_reflector_config_seeds_its_log_once_before_the_first_episode(labeled: Path, tmp_path: Path) -> None:
    store = tmp_path / "arm.sqlite"
    cfg = ReflectorConfig.load({"store": str(store), "embedder": "hashing", "seed_data": [str(labeled)],
                                "seed_filter_key": "train", "seed_max_demos": 2})
    refl = cfg.build(instructor=None)
    n = len(refl.memory)
    assert n > 0 and {r.source for r in refl.memory.records()} == {"demo"}
    refl.memory.close()
    before = _snapshot(store)
    again = cfg.build(instructor=None)  # every rollout worker builds: the second seeds nothing
    assert len(again.memory) == n
    again.memory.close()
    assert _snapshot(store) == before
    # exact-text dedup for the seed only: every distinct pair of the two demos, the store's threshold kept after
    exact = ReflectorConfig(store=str(tmp_path / "exact.sqlite"), embedder="hashing", seed_data=[str(labeled)],
                            seed_filter_key="train", seed_max_demos=2, seed_dedup_threshold=None).build(instructor=None)
    with h5py.File(labeled, "r") as f:
        two = [d.decode() for d in f["mask"]["train"][()]][:2]
    assert len(exact.memory) == len({(c, a) for d, c, a, _ in _pairs(labeled, "train") if d in two}) >= n
    assert exact.memory.dedup_threshold == 0.95
    exact.memory.close()
    with pytest.raises(ValueError, match="mask/nope"):
        ReflectorConfig(store=str(tmp_path / "x.sqlite"), embedder="hashing", seed_data=[str(labeled)],
                        seed_filter_key="nope").build(instructor=None)
    assert not (tmp_path / "x.sqlite").exists()


def test_a_reflector_arms_log_start_counts_the_seeded_records(labeled: Path, tmp_path: Path) -> None:
    """The experiment measures a Reflector arm's log before its first episode: with `seed_data`
    the seeded demos are already in it (it used to read 0, the workers seeding later)."""
    from guides_pl.experiments.experiment import _log_size, _reflector_store

    store = tmp_path / "arm.sqlite"
    spec = {"store": str(store), "embedder": "hashing", "seed_data": [str(labeled)], "seed_filter_key": "train",
            "seed_max_demos": 2, "seed_dedup_threshold": None}
    assert _reflector_store({"reflector": spec}) == str(store)
    with h5py.File(labeled, "r") as f:
        two = [d.decode() for d in f["mask"]["train"][()]][:2]
    distinct = {(c, a) for d, c, a, _ in _pairs(labeled, "train") if d in two}
    assert _log_size(str(store))["records"] == len(distinct) > 0
    before = _snapshot(store)
    ReflectorConfig.load(spec).build(instructor=None).memory.close()  # a worker's build seeds nothing more
    assert _snapshot(store) == before
