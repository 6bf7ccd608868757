"""The execution log: persistence, dedup, retrieval, JSONL, prune, and the reliability guarantees."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from guides_pl.reflector.embed import HashingEmbedder
from guides_pl.reflector.memory import ExecutionLog, ExecutionLogError

ROOT = Path(__file__).resolve().parents[1]
LIFT = "Lift the cube."
PAIRS = [
    ("The gripper is open and far above the red cube.", "Move the end-effector down toward the cube."),
    ("The gripper is open around the red cube.", "Close the gripper to grasp the cube."),
    ("The cube is held in the closed gripper.", "Lift the cube vertically off the table."),
]


def _log(path: Path, **kw) -> ExecutionLog:
    return ExecutionLog(path, embedder=HashingEmbedder(), **kw)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_episode_roundtrip_dedup_and_provenance(tmp_path: Path) -> None:
    store = tmp_path / "mem.sqlite"
    with _log(store) as log:
        assert len(log.add_episode(LIFT, PAIRS, success=False, provenance={"run_id": "a"}).ids) == 0
        rep = log.add_episode(LIFT, PAIRS, success=True, provenance={"run_id": "a", "episode": 3})
        assert (rep.added, rep.merged) == (3, 0)
        # Case, whitespace and final punctuation differences are the same pair.
        again = log.add(LIFT, "the gripper is OPEN and far above the red cube", "Move the end-effector down toward the cube",
                        source="reflector", run_id="b")
        assert again == rep.ids[0]
    # A new process-level handle sees everything, with provenance.
    with _log(store) as log:
        recs = list(log.records(LIFT))
        assert [r.condition for r in recs] == [c for c, _ in PAIRS]
        assert [r.step for r in recs] == [0, 1, 2] and {r.run_id for r in recs} == {"a"} and recs[0].episode == 3
        assert recs[0].count == 2 and recs[1].count == 1
        st = log.stats()
        assert st["records"] == 3 and st["pairs_seen"] == 4 and st["tasks"] == {LIFT: 3}
        assert st["embedding_model"] == "hashing-bow-384" and st["dim"] == 384


def test_near_duplicate_by_cosine_within_task_only(tmp_path: Path) -> None:
    with _log(tmp_path / "m.sqlite", dedup_threshold=0.9) as log:
        v = np.random.default_rng(0).normal(size=384).astype(np.float32)
        a = log.add(LIFT, "c1", "a1", embedding=v)
        near = v + 0.05 * np.random.default_rng(1).normal(size=384).astype(np.float32)  # cosine ~0.999
        assert log.add(LIFT, "c1 slightly reworded", "a1 reworded", embedding=near) == a
        assert log.add("Open the door.", "c1 slightly reworded", "a1 reworded", embedding=near) != a
        far = np.random.default_rng(2).normal(size=384).astype(np.float32)
        assert log.add(LIFT, "c2", "a2", embedding=far) != a
        assert len(log) == 3
        # Duplicates inside one call fold together too (exact text first, then cosine).
        w = np.random.default_rng(3).normal(size=384).astype(np.float32)
        rep = log.add_many(LIFT, [("c3", "a3"), ("C3.", "A3"), ("c3 again", "a3 again")],
                           embeddings=np.stack([w, w, w + 0.01]))
        assert (rep.added, rep.merged) == (1, 2) and len(set(rep.ids)) == 1
        assert next(r for r in log.records() if r.id == rep.ids[0]).count == 3


def test_search_ranks_by_cosine_and_filters_task(tmp_path: Path) -> None:
    with _log(tmp_path / "m.sqlite") as log:
        log.add_episode(LIFT, PAIRS, True, {"run_id": "r"})
        log.add_episode("Open the door.", [("The gripper holds the door handle.", "Rotate the handle down.")], True, {})
        hits = log.search("gripper is closed and holding the cube, lift it", k=2, task=LIFT)
        assert len(hits) == 2 and hits[0].action.startswith("Lift the cube") and hits[0].score >= hits[1].score
        assert all(h.task == LIFT for h in hits)
        assert log.search("door handle", k=1)[0].task == "Open the door."
        assert log.search("anything", k=3, task="No such task") == []
        exact = log.search(log.embed(["Condition: x Action: y"])[0], k=10)
        assert len(exact) == 4


def test_embedder_mismatch_is_refused(tmp_path: Path) -> None:
    store = tmp_path / "m.sqlite"
    with _log(store) as log:
        log.add(LIFT, "c", "a")
    with ExecutionLog(store, embedder=HashingEmbedder(dim=128)) as other, pytest.raises(ExecutionLogError, match="refusing to mix"):
        other.add(LIFT, "c2", "a2")


def test_ann_index_matches_bruteforce_and_is_saved(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    centers = rng.normal(size=(20, 384))
    vecs = (centers[rng.integers(0, 20, 3000)] + 0.3 * rng.normal(size=(3000, 384))).astype(np.float32)
    store = tmp_path / "m.sqlite"
    with _log(store, ann_threshold=1000, dedup_threshold=None) as log:
        log.add_many(LIFT, [(f"c{i}", f"a{i}") for i in range(3000)], embeddings=vecs)
        q = vecs[:20] + 0.1 * rng.normal(size=(20, 384)).astype(np.float32)
        got = [[r.id for r in log.search(x, k=5, task=LIFT)] for x in q]
        assert log._index.groups[1].is_ann
        log.save_index()
    vn = vecs / np.linalg.norm(vecs, axis=1, keepdims=True)
    truth = [list(np.argsort(-(vn @ (x / np.linalg.norm(x))))[:5] + 1) for x in q]
    recall = np.mean([len(set(g) & set(t)) / 5 for g, t in zip(got, truth, strict=True)])
    assert recall >= 0.9
    with _log(store, ann_threshold=1000, dedup_threshold=None) as log:  # loads the saved index, adds the new row
        new = log.add(LIFT, "fresh", "pair", embedding=rng.normal(size=384).astype(np.float32))
        assert log._index.groups[1].is_ann and len(log._index) == 3001
        assert log.search(log.embeddings([new])[0], k=1)[0].id == new


def test_jsonl_export_import_and_prune(tmp_path: Path) -> None:
    src, dst, out = tmp_path / "a.sqlite", tmp_path / "b.sqlite", tmp_path / "x.jsonl"
    with _log(src) as log:
        log.add_episode(LIFT, PAIRS, True, {"run_id": "r1", "episode": 0})
        assert log.export_jsonl(out) == 3
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert rows[2]["action"] == PAIRS[2][1] and len(rows[0]["embedding"]) == 384 and rows[0]["run_id"] == "r1"
    with _log(dst) as log:
        assert log.import_jsonl(out).added == 3
        assert log.import_jsonl(out).added == 0  # dedup makes import idempotent
        assert [r.step for r in log.records()] == [0, 1, 2]
        assert log.prune(max_records=2, dry_run=True) == 1 and len(log) == 3
        assert log.prune(max_records=2) == 1 and len(log) == 2
        assert len(log.search("cube", k=5)) == 2  # the index was rebuilt after the delete
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"task": LIFT, "condition": "c", "action": "a"}) + "\n" + json.dumps({"task": LIFT, "condition": ""}) + "\n")
    with _log(dst) as log, pytest.raises(ValueError, match=r"bad.jsonl:2: field 'condition'"):
        log.import_jsonl(bad)


def test_corrupt_store_gives_clear_error_and_is_left_untouched(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.sqlite"
    garbage.write_bytes(b"this is not a database\n" * 200)
    before = _sha(garbage)
    with pytest.raises(ExecutionLogError, match="garbage.sqlite"):
        _log(garbage)
    assert _sha(garbage) == before

    foreign = tmp_path / "foreign.sqlite"
    with sqlite3.connect(foreign) as c:
        c.execute("CREATE TABLE t (x)")
    with pytest.raises(ExecutionLogError, match="foreign.sqlite.*not a guides-pl execution log"):
        _log(foreign)

    store = tmp_path / "damaged.sqlite"
    with _log(store, dedup_threshold=None) as log:
        log.add_many(LIFT, [(f"condition {i}", f"action {i}") for i in range(300)])
    with sqlite3.connect(store) as c:  # fold the WAL into the main file, then damage its pages
        c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(store.read_bytes())
    data[8192:16384] = os.urandom(8192)
    store.write_bytes(bytes(data))
    before = _sha(store)
    with pytest.raises(ExecutionLogError, match="damaged.sqlite"):
        with _log(store) as log:
            log.stats()
            list(log.records())
    assert _sha(store) == before


_WRITER = textwrap.dedent("""
    import sys, numpy as np
    from guides_pl.reflector.embed import HashingEmbedder
    from guides_pl.reflector.memory import ExecutionLog
    store, worker, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    rng = np.random.default_rng(worker)
    log = ExecutionLog(store, embedder=HashingEmbedder())
    for i in range(n):
        log.add("Lift the cube.", f"worker {worker} condition {i}", f"action {i}", run_id=f"w{worker}", step=i,
                embedding=rng.normal(size=384).astype(np.float32))
    log.close()
""")


def test_four_concurrent_writers_lose_nothing(tmp_path: Path) -> None:
    store = tmp_path / "shared.sqlite"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([sys.executable, "-c", _WRITER, str(store), str(w), "1000"], env=env, stderr=subprocess.PIPE)
             for w in range(4)]
    for p in procs:
        _, err = p.communicate(timeout=240)
        assert p.returncode == 0, err.decode()
    with _log(store) as log:
        assert len(log) == 4000
        by_run = {}
        for r in log.records():
            by_run.setdefault(r.run_id, set()).add(r.step)
        assert by_run == {f"w{w}": set(range(1000)) for w in range(4)}


_KILLED = textwrap.dedent("""
    import sys, time
    from guides_pl.reflector.embed import HashingEmbedder
    from guides_pl.reflector.memory import ExecutionLog
    log = ExecutionLog(sys.argv[1], embedder=HashingEmbedder(), dedup_threshold=None)
    for i in range(40):
        rid = log.add("Lift the cube.", f"committed condition {i}", "action", step=i)
        print("committed", rid, flush=True)
    with log.transaction():
        for i in range(200):
            log.add("Lift the cube.", f"uncommitted condition {i}", "action", step=i)
        print("inside", flush=True)
        time.sleep(60)
""")


def test_writer_killed_mid_transaction_keeps_committed_records(tmp_path: Path) -> None:
    store = tmp_path / "killed.sqlite"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", _KILLED, str(store)], env=env, stdout=subprocess.PIPE, text=True)
    committed = []
    for line in proc.stdout:
        if line.startswith("inside"):
            break
        committed.append(int(line.split()[1]))
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert len(committed) == 40
    with _log(store) as log:
        assert [r.id for r in log.records()] == committed
        assert log.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        log.add(LIFT, "after the crash", "still writable")
        assert len(log) == 41


def test_ann_index_is_resized_from_the_store_as_it_grows(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    vecs = rng.normal(size=(2000, 384)).astype(np.float32)
    with _log(tmp_path / "m.sqlite", ann_threshold=200, dedup_threshold=None) as log:
        log.add_many(LIFT, [(f"c{i}", f"a{i}") for i in range(200)], embeddings=vecs[:200])
        assert log._index.groups[1].is_ann and log._index.groups[1]._n_planned == 200
        for s in range(200, 2000, 300):
            log.add_many(LIFT, [(f"c{i}", f"a{i}") for i in range(s, s + 300)], embeddings=vecs[s : s + 300])
        log.search(vecs[0], k=1)  # the sync after 8x growth rebuilt the IVF for the new size
        assert log._index.groups[1]._n_planned >= 1600 and len(log._index) == 2000
        hits = [log.search(vecs[i], k=1, task=LIFT)[0].id for i in range(0, 2000, 97)]
        assert hits == [i + 1 for i in range(0, 2000, 97)]


def test_query_checks_staleness_with_one_pragma_and_sees_other_writers(tmp_path: Path) -> None:
    """A query on an unchanged store runs `PRAGMA data_version` and the one row SELECT, nothing
    that reads the table for staleness; a commit by another connection, or this handle's own
    prune, is seen by the next query."""
    store = tmp_path / "m.sqlite"
    with _log(store) as reader, _log(store) as writer:
        reader.add_episode(LIFT, PAIRS, True, {})
        reader.search("cube", k=2, task=LIFT)  # first query after the write: one re-sync
        sql: list[str] = []
        reader.conn.set_trace_callback(sql.append)
        assert len(reader.search("cube", k=2, task=LIFT)) == 2
        assert len(sql) == 2 and sql[0] == "PRAGMA data_version" and sql[1].startswith("SELECT r.id")
        rid = writer.add(LIFT, "The cube lies on its side.", "Rotate the gripper by ninety degrees.")
        sql.clear()
        assert reader.search(writer.embeddings([rid])[0], k=1, task=LIFT)[0].id == rid
        assert any(q.startswith("SELECT id, task_id, embedding FROM records WHERE id >") for q in sql)  # re-sync
        assert reader.prune(task=LIFT, max_records=1) == 3
        assert [r.id for r in reader.search("cube", k=5, task=LIFT)] == [rid]


def test_grown_ivf_is_rebuilt_after_the_write_commits(tmp_path: Path) -> None:
    """The 8x-growth rebuild reads the store after COMMIT, so other writers are not held up by it."""
    vecs = np.random.default_rng(6).normal(size=(1800, 384)).astype(np.float32)
    with _log(tmp_path / "m.sqlite", ann_threshold=200, dedup_threshold=None) as log:
        log.add_many(LIFT, [(f"c{i}", f"a{i}") for i in range(200)], embeddings=vecs[:200])
        sql: list[str] = []
        log.conn.set_trace_callback(sql.append)
        log.add_many(LIFT, [(f"c{i}", f"a{i}") for i in range(200, 1800)], embeddings=vecs[200:])
        assert log._index.groups[1]._n_planned == 1800
        rebuild = next(i for i, q in enumerate(sql) if q.startswith("SELECT id FROM records WHERE task_id"))
        assert "COMMIT" in sql[:rebuild]


@pytest.mark.slow
def test_benchmark_script_runs_small(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(ROOT / "benchmarks/memory_topk.py"), "--n", "4000", "--ann-threshold", "1000",
           "--queries", "20", "--clusters", "40", "--nprobe", "16,2", "--workdir", str(tmp_path), "--out", str(out)]
    done = subprocess.run([*cmd, "--mode", "both", "--keep"], check=True, capture_output=True, text=True, timeout=300)
    res = json.loads(out.read_text())
    assert res["store"]["search"]["nprobe=16"]["recall_at_k"] >= 0.9 and res["index"]["ivf"]["nprobe=16"]["recall_at_k"] >= 0.8
    assert res["store"]["search"]["nprobe=2"]["cpu_mean_ms"] > 0 and res["store"]["reopen_rebuild_index_first_query_s"] > 0
    assert "numpy brute force (baseline)" in done.stdout and "store.search, task, nprobe=2" in done.stdout
    subprocess.run([*cmd, "--reuse", "--no-bruteforce"], check=True, capture_output=True, timeout=300)
    again = json.loads(out.read_text())["store"]  # the kept store and its saved index are reused
    assert again["reused_store"] and "insert_s" not in again and "reopen_rebuild_index_first_query_s" not in again
    assert again["search"]["nprobe=16"]["recall_at_k"] == res["store"]["search"]["nprobe=16"]["recall_at_k"]
