"""Top-k latency and recall of the Reflector's execution log at scale (synthetic 384-d vectors).

Vectors are clustered (a mixture of `--clusters` Gaussians, then L2-normalised), like sentence
embeddings of many paraphrased (condition, action) pairs; queries are stored vectors plus noise.
Recall@k is measured against exact brute force over every stored vector.

    python benchmarks/memory_topk.py --n 1000000            # the full store (SQLite + faiss IVF)
    python benchmarks/memory_topk.py --n 1000000 --mode index   # the index alone
    python benchmarks/memory_topk.py --n 1000000 --workdir /tmp/mt --reuse --nprobe 4,8,16  # build once, sweep

Latency is measured through `ExecutionLog.search` (what the Reflector calls), back to back, one
thread; wall-clock percentiles on a shared machine depend on its load, so the load average and
the mean CPU time per query are reported with them. Prints one JSON object (also written to
--out), then a table with the speed-up over numpy brute force measured in the same run.
"""

from __future__ import annotations

import argparse
import inspect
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


def latency(fn, queries: np.ndarray, pause_s: float = 0.0, warm: bool = False) -> dict[str, float]:
    """Wall-clock percentiles per query, and mean CPU time (robust to a busy shared machine).

    `pause_s` sleeps between queries (a caller that does other things between retrievals);
    0 runs them back to back, the worst case on a loaded machine (a CPU-bound loop is preempted
    whenever its time slice ends, and then waits for every other runnable process). `warm` runs
    every query once untimed first, so each setting of a sweep finds the same (cached) pages.
    """
    for q in queries if warm else queries[:1]:  # warm-up
        fn(q)
    times = []
    cpu0 = time.process_time()
    for q in queries:
        if pause_s:
            time.sleep(pause_s)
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
    index = VectorIndex(args.dim, ann_threshold=1, nprobe=args.nprobe[0])
    sample_rows = np.random.default_rng(0).choice(args.n, VectorIndex.train_size(args.n), replace=False)
    sample = []
    for start, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
        sel = sample_rows[(sample_rows >= start) & (sample_rows < start + len(x))] - start
        sample.append(x[sel])
    index.init_ann(np.concatenate(sample), args.n)
    for start, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
        index.add(np.arange(start, start + len(x)), x)
    out["build_s"] = time.perf_counter() - t
    out["ivf"] = {}
    for nprobe in args.nprobe:
        index.set_nprobe(nprobe)
        out["ivf"][f"nprobe={nprobe}"] = {**latency(lambda q: index.search(q, args.k), queries),
                                          "recall_at_k": recall([index.search(q, args.k)[1][0].tolist() for q in queries], truth)}
    return out


def no_embedder(texts: list[str]) -> np.ndarray:
    """The benchmark passes every vector itself; the store only records this function's name."""
    raise RuntimeError("the benchmark store is written with explicit embeddings only")


no_embedder.name = "memory_topk synthetic vectors"  # type: ignore[attr-defined]


def _store_rows(store: Path) -> int:
    """Rows of an existing benchmark store (0 when there is none or it is unreadable); the first
    n are the generated vectors, any later ones the benchmark's own single adds."""
    if not store.exists():
        return 0
    try:
        with ExecutionLog(store, embedder=no_embedder, read_only=True) as log:
            return len(log)
    except Exception:
        return 0


def _open(args: argparse.Namespace, store: Path) -> ExecutionLog:
    return ExecutionLog(store, embedder=no_embedder, ann_threshold=args.ann_threshold, nprobe=args.nprobe[0])


def bench_store(args: argparse.Namespace, queries: np.ndarray, truth: np.ndarray) -> dict:
    out: dict = {}
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="memtopk-"))
    store = workdir / "bench.sqlite"
    index_file = store.with_name(store.name + ".index.npz")
    task = "Lift the cube."
    reuse = args.reuse and _store_rows(store) >= args.n
    out["reused_store"] = reuse
    if not reuse:
        for p in workdir.glob("bench.sqlite*"):
            p.unlink()
        t = time.perf_counter()
        with ExecutionLog(store, embedder=no_embedder, dedup_threshold=None, ann_threshold=args.ann_threshold,
                          nprobe=args.nprobe[0]) as log:
            for start0, x0 in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed):
                for off in range(0, len(x0), 20_000):  # one transaction per 20k rows
                    start, x = start0 + off, x0[off : off + 20_000]
                    log.add_many(task, [(f"condition {start + i}", f"action {start + i}") for i in range(len(x))],
                                 run_id="bench", steps=list(range(start, start + len(x))), embeddings=x)
        out["insert_s"] = time.perf_counter() - t
        out["insert_per_s"] = args.n / out["insert_s"]
        index_file.unlink(missing_ok=True)  # measure a reopen that rebuilds the index from the store
    out["store_bytes"] = sum(p.stat().st_size for p in workdir.glob("bench.sqlite*") if p != index_file)
    while True:  # a reopen without a (current) saved index rebuilds it; close() saves it; then reopen again
        t = time.perf_counter()
        log = _open(args, store)
        log.search(queries[0], k=args.k, task=task)
        loaded = log._saved_id > 0  # the saved index was current and loaded
        out[f"reopen_{'saved' if loaded else 'rebuild'}_index_first_query_s"] = time.perf_counter() - t
        if loaded:
            break
        log.close()
    out["index_file_bytes"] = index_file.stat().st_size
    out["search"] = {}
    for nprobe in args.nprobe:
        log.set_nprobe(nprobe)
        out["search"][f"nprobe={nprobe}"] = {
            **latency(lambda q: log.search(q, k=args.k, task=task), queries, warm=True),
            "recall_at_k": recall([[r.id - 1 for r in log.search(q, k=args.k, task=task)] for q in queries], truth)}
    log.set_nprobe(args.nprobe[0])
    if args.pause_ms:
        out[f"search_paced_{args.pause_ms:g}ms"] = latency(lambda q: log.search(q, k=args.k, task=task), queries,
                                                            pause_s=args.pause_ms / 1e3)
    out["search_any_task"] = latency(lambda q: log.search(q, k=args.k), queries[:50])
    # One live write at scale (dedup search included). Its vector is random, so it is in no query's
    # top-k (cosine ~0 against ~0.8 for a query's neighbours) and a reused store stays valid.
    extra = np.random.default_rng(time.time_ns()).normal(size=args.dim).astype(np.float32)
    t = time.perf_counter()
    log.add(task, f"one more condition {time.time_ns()}", "one more action", embedding=extra)
    out["add_one_at_scale_ms"] = (time.perf_counter() - t) * 1e3
    out["search_after_own_add"] = latency(lambda q: log.search(q, k=args.k, task=task), queries[:50])
    log.close()
    if not (args.keep or args.reuse):
        for p in workdir.glob("bench.sqlite*"):
            p.unlink()
    return out


def bruteforce_baseline(args: argparse.Namespace, queries: np.ndarray) -> dict:
    """numpy exact top-k over every vector in RAM, a handful of queries: the speed-up baseline."""
    allv = np.concatenate([x for _, x in chunks(args.n, args.dim, args.clusters, args.sigma, args.seed)])
    return latency(lambda q: np.argpartition(-(allv @ q), args.k)[: args.k], queries[:20])


def table(result: dict) -> str:
    """The human-readable summary: latency per query, CPU, recall, speed-up vs brute force."""
    rows = []
    base = result.get("bruteforce")
    if "store" in result:
        for name, r in result["store"]["search"].items():
            rows.append((f"store.search, task, {name}", r))
        rows.append(("store.search, any task", result["store"]["search_any_task"]))
        for name, r in result["store"].items():
            if name.startswith("search_paced_"):
                rows.append((f"store.search, task, {name[13:-2]} ms apart", r))
        rows.append(("store.search after own add", result["store"]["search_after_own_add"]))
    if "index" in result:
        for name, r in result["index"]["ivf"].items():
            rows.append((f"index only (IVF), {name}", r))
    if base:
        rows.append(("numpy brute force (baseline)", base))
    head = f"{'path':40s} {'p50 ms':>8s} {'p95 ms':>8s} {'p99 ms':>8s} {'CPU ms':>8s} {'recall@k':>9s} {'p50 vs brute':>13s}"
    lines = [f"n={result['n']} k={result['k']} queries={result['queries']} nlist={result['nlist']} threads={result['threads']} "
             f"loadavg {result['loadavg_at_start']:.2f} -> {result['loadavg_at_end']:.2f} ({result['cpus']} CPUs)", head]
    for name, r in rows:
        rec = f"{r['recall_at_k']:.3f}" if "recall_at_k" in r else "-"
        ratio = f"{base['p50_ms'] / r['p50_ms']:.1f}x" if base else "-"
        lines.append(f"{name:40s} {r['p50_ms']:8.2f} {r['p95_ms']:8.2f} {r['p99_ms']:8.2f} {r['cpu_mean_ms']:8.2f} {rec:>9s} {ratio:>13s}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1_000_000)
    p.add_argument("--dim", type=int, default=384)
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--queries", type=int, default=200)
    p.add_argument("--clusters", type=int, default=2000)
    p.add_argument("--sigma", type=float, default=0.5, help="per-dim spread around N(0, I) centres (0.5: cos ~0.9 to the centre)")
    p.add_argument("--query-noise", type=float, default=0.01, help="per-dim noise added to a stored vector to make a query")
    p.add_argument("--nprobe", type=lambda v: [int(x) for x in v.split(",")], default=None,
                   help="IVF lists probed per query; a comma list sweeps (default: the store's default)")
    p.add_argument("--ann-threshold", type=int, default=50_000)
    p.add_argument("--mode", choices=("store", "index", "both"), default="store")
    p.add_argument("--workdir", default=None, help="where the SQLite store goes (default: a temp dir)")
    p.add_argument("--keep", action="store_true", help="keep the store")
    p.add_argument("--reuse", action="store_true", help="reuse the store in --workdir when it holds --n rows (kept)")
    p.add_argument("--pause-ms", type=float, default=20.0,
                   help="also time queries this far apart (first nprobe; 0: back to back only)")
    p.add_argument("--no-bruteforce", action="store_true", help="skip the numpy brute-force baseline")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.nprobe is None:
        args.nprobe = [inspect.signature(ExecutionLog).parameters["nprobe"].default]
    import faiss

    faiss.omp_set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    queries, _ = make_queries(args)
    truth = exact_topk(args, queries, args.k)
    result: dict = {"loadavg_at_start": os.getloadavg()[0], "cpus": os.cpu_count(), "n": args.n, "dim": args.dim,
                    "k": args.k, "queries": args.queries, "nprobe": args.nprobe, "nlist": VectorIndex.nlist_for(args.n),
                    "threads": args.threads, "faiss": faiss.__version__}
    if args.mode in ("index", "both"):
        result["index"] = bench_index(args, queries, truth)
    if args.mode in ("store", "both"):
        result["store"] = bench_store(args, queries, truth)
    if not args.no_bruteforce:
        result["bruteforce"] = bruteforce_baseline(args, queries)
    result["loadavg_at_end"] = os.getloadavg()[0]
    text = json.dumps(result, indent=2)
    print(text)
    print(table(result))
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
