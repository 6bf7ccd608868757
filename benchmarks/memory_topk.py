"""Top-k latency and recall of the Reflector's execution log at scale (synthetic 384-d vectors).

Vectors are clustered (a mixture of `--clusters` Gaussians, then L2-normalised), like sentence
embeddings of many paraphrased (condition, action) pairs; queries are stored vectors plus noise.
Recall@k is measured against exact brute force over every stored vector.

    python benchmarks/memory_topk.py --n 1000000            # the full store (SQLite + faiss IVF)
    python benchmarks/memory_topk.py --n 1000000 --mode index   # the index alone, plus numpy brute force

Prints one JSON object (and writes it to --out when given).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from guides_pl.reflector.index import VectorIndex, normalize  # noqa: E402
from guides_pl.reflector.memory import ExecutionLog  # noqa: E402


def chunks(n: int, dim: int, clusters: int, sigma: float, seed: int, size: int = 100_000):
    """Deterministic clustered unit vectors, `(size, dim)` float32 at a time."""
    centers = np.random.default_rng(seed).normal(size=(clusters, dim)).astype(np.float32)
    for start in range(0, n, size):
        rng = np.random.default_rng(seed + 1 + start)
        m = min(size, n - start)
        yield start, normalize(centers[rng.integers(0, clusters, m)] + sigma * rng.normal(size=(m, dim)).astype(np.float32))


def exact_topk(args: argparse.Namespace, queries: np.ndarray, k: int) -> np.ndarray:
    """`(Q, k)` 0-based row indices of the exact top-k, streaming over the generated vectors."""
    best_s = np.full((len(queries), k), -np.inf, np.float32)
    best_i = np.zeros((len(queries), k), np.int64)
    for start, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
        s = queries @ x.T
        top = np.argpartition(-s, k - 1, axis=1)[:, :k]
        cand_s = np.concatenate([best_s, np.take_along_axis(s, top, 1)], 1)
        cand_i = np.concatenate([best_i, top + start], 1)
        order = np.argsort(-cand_s, axis=1)[:, :k]
        best_s, best_i = np.take_along_axis(cand_s, order, 1), np.take_along_axis(cand_i, order, 1)
    return best_i


def make_queries(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(args.seed + 999)
    rows = np.sort(rng.choice(args.n, args.queries, replace=False))
    picked = []
    for start, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
        sel = rows[(rows >= start) & (rows < start + len(x))] - start
        picked.append(x[sel])
    q = np.concatenate(picked)
    return normalize(q + args.query_noise * rng.normal(size=q.shape).astype(np.float32)), rows


def latency(fn, queries: np.ndarray) -> dict[str, float]:
    """Wall-clock percentiles per query, and mean CPU time (robust to a busy shared machine)."""
    fn(queries[0])  # warm-up
    times = []
    cpu0 = time.process_time()
    for q in queries:
        t = time.perf_counter()
        fn(q)
        times.append((time.perf_counter() - t) * 1e3)
    cpu = (time.process_time() - cpu0) * 1e3 / len(queries)
    t = np.array(times)
    return {"p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)),
            "p99_ms": float(np.percentile(t, 99)), "mean_ms": float(t.mean()), "cpu_mean_ms": cpu}


def recall(got: list[list[int]], truth: np.ndarray) -> float:
    return float(np.mean([len(set(g) & set(t.tolist())) / truth.shape[1] for g, t in zip(got, truth, strict=True)]))


def bench_index(args: argparse.Namespace, queries: np.ndarray, truth: np.ndarray) -> dict:
    out: dict = {}
    t = time.perf_counter()
    index = VectorIndex(args.dim, ann_threshold=1, nprobe=args.nprobe)
    sample_rows = np.random.default_rng(0).choice(args.n, VectorIndex.train_size(args.n), replace=False)
    sample = []
    for start, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
        sel = sample_rows[(sample_rows >= start) & (sample_rows < start + len(x))] - start
        sample.append(x[sel])
    index.init_ann(np.concatenate(sample), args.n)
    for start, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
        index.add(np.arange(start, start + len(x)), x)
    out["build_s"] = time.perf_counter() - t
    out["ivf"] = {**latency(lambda q: index.search(q, args.k), queries),
                  "recall_at_k": recall([index.search(q, args.k)[1][0].tolist() for q in queries], truth)}
    if args.n <= 2_000_000:  # numpy brute force for reference (holds all vectors in memory)
        allv = np.concatenate([x for _, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed)])
        out["numpy_bruteforce"] = latency(lambda q: np.argpartition(-(allv @ q), args.k)[: args.k], queries[:20])
    return out


def bench_store(args: argparse.Namespace, queries: np.ndarray, truth: np.ndarray) -> dict:
    out: dict = {}
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="memtopk-"))
    store = workdir / "bench.sqlite"
    for p in workdir.glob("bench.sqlite*"):
        p.unlink()
    task = "Lift the cube."
    t = time.perf_counter()
    with ExecutionLog(store, embedder=lambda texts: None, dedup_threshold=None, ann_threshold=args.ann_threshold,
                      nprobe=args.nprobe) as log:
        for start0, x0 in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
            for off in range(0, len(x0), 20_000):  # one transaction per 20k rows
                start, x = start0 + off, x0[off : off + 20_000]
                log.add_many(task, [(f"condition {start + i}", f"action {start + i}") for i in range(len(x))],
                             run_id="bench", steps=list(range(start, start + len(x))), embeddings=x)
    out["insert_s"] = time.perf_counter() - t
    out["insert_per_s"] = args.n / out["insert_s"]
    out["store_bytes"] = sum(p.stat().st_size for p in workdir.glob("bench.sqlite*"))
    index_file = store.with_name(store.name + ".index.npz")
    index_file.unlink(missing_ok=True)
    for label in ("reopen_rebuild_index", "reopen_saved_index"):  # close() saves the rebuilt index
        t = time.perf_counter()
        log = ExecutionLog(store, embedder=lambda texts: None, ann_threshold=args.ann_threshold, nprobe=args.nprobe)
        log.search(queries[0], k=args.k, task=task)
        out[f"{label}_first_query_s"] = time.perf_counter() - t
        if label == "reopen_rebuild_index":
            log.close()
    out["index_file_bytes"] = index_file.stat().st_size if index_file.exists() else None
    out["search"] = {**latency(lambda q: log.search(q, k=args.k, task=task), queries),
                     "recall_at_k": recall([[r.id - 1 for r in log.search(q, k=args.k, task=task)] for q in queries], truth)}
    out["search_any_task"] = latency(lambda q: log.search(q, k=args.k), queries[:50])
    t = time.perf_counter()
    log.add(task, "one more condition", "one more action", embedding=queries[0])
    out["add_one_at_scale_ms"] = (time.perf_counter() - t) * 1e3
    log.close()
    if not args.keep:
        for p in workdir.glob("bench.sqlite*"):
            p.unlink()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1_000_000)
    p.add_argument("--dim", type=int, default=384)
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--queries", type=int, default=200)
    p.add_argument("--clusters", type=int, default=2000)
    p.add_argument("--sigma", type=float, default=0.5, help="per-dim spread around N(0, I) centres (0.5: cos ~0.9 to the centre)")
    p.add_argument("--query-noise", type=float, default=0.01, help="per-dim noise added to a stored vector to make a query")
    p.add_argument("--nprobe", type=int, default=16)
    p.add_argument("--ann-threshold", type=int, default=50_000)
    p.add_argument("--mode", choices=("store", "index", "both"), default="store")
    p.add_argument("--workdir", default=None, help="where the SQLite store goes (default: a temp dir)")
    p.add_argument("--keep", action="store_true", help="keep the store")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    import faiss

    faiss.omp_set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    queries, _ = make_queries(args)
    truth = exact_topk(args, queries, args.k)
    result: dict = {"loadavg_at_start": os.getloadavg()[0], "n": args.n, "dim": args.dim, "k": args.k, "queries": args.queries, "nprobe": args.nprobe,
                    "nlist": VectorIndex.nlist_for(args.n), "threads": args.threads, "faiss": faiss.__version__}
    if args.mode in ("index", "both"):
        result["index"] = bench_index(args, queries, truth)
    if args.mode in ("store", "both"):
        result["store"] = bench_store(args, queries, truth)
    result["loadavg_at_end"] = os.getloadavg()[0]
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
