"""`guides-pl memory stats|export|import|prune|seed --store PATH`: inspect, maintain and seed an execution log.

`seed` adds the distinct (condition, action) labels of robomimic demo files
(:mod:`~guides_pl.reflector.memory.seed`), e.g.
`guides-pl memory seed --store runs/memory/x.sqlite --data data/a.hdf5 --filter-key train --max-demos 15`."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from guides_pl.reflector.memory.schema import SOURCES

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl memory", description="Inspect and maintain the Reflector's execution log.")
    sub = p.add_subparsers(dest="action", required=True)

    def add(name: str, help_: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_)
        sp.add_argument("--store", required=True, help="execution log SQLite file")
        sp.add_argument("--embedder", choices=("minilm", "hashing"), default="minilm",
                        help="embedder the store was written with (import re-embeds with it)")
        return sp

    s = add("stats", "Counts per task and source, embedder, size.")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    e = add("export", "Write the log as JSONL.")
    e.add_argument("--out", required=True, help="output .jsonl path")
    e.add_argument("--task", default=None, help="only this task")
    e.add_argument("--no-embeddings", action="store_true", help="leave the vectors out (smaller; re-embedded on import)")
    i = add("import", "Add the records of a JSONL file (deduplicated).")
    i.add_argument("--in", dest="inp", required=True, help="input .jsonl path")
    r = add("prune", "Delete records by age, count, task or source.")
    r.add_argument("--max-records", type=int, default=None, help="keep only the N most recently seen")
    r.add_argument("--older-than-days", type=float, default=None, help="drop records not seen for D days")
    r.add_argument("--task", default=None)
    r.add_argument("--source", choices=SOURCES, default=None)
    r.add_argument("--dry-run", action="store_true", help="only count what would be deleted")
    r.add_argument("--all", action="store_true", help="required to delete with no age/size limit")
    d = add("seed", "Add the distinct (condition, action) labels of labeled demo files (idempotent).")
    d.add_argument("--data", action="append", required=True, metavar="HDF5",
                   help="labeled robomimic file (`guides-pl label` output); repeat for several")
    d.add_argument("--filter-key", default=None, help="only the demos of mask/<key> (e.g. train); default all demos")
    d.add_argument("--max-demos", type=int, default=None,
                   help="only the first N demos of each file's selection (as the policy's max_train_demos)")
    d.add_argument("--task", default=None, help="task text to store under; default each file's task description "
                   "(what a rollout's Reflector retrieves with)")
    d.add_argument("--dedup-threshold", type=_threshold, default=0.95,
                   help="cosine at which a pair folds into a stored one of the task (the store's default 0.95); "
                        "'none': exact text only (keeps pairs that differ in a direction word)")
    return p


def _threshold(text: str) -> float | None:
    if text.lower() == "none":
        return None
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1] or be 'none', got {text}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    from guides_pl.reflector.embed import HashingEmbedder, SentenceEncoder
    from guides_pl.reflector.memory.store import ExecutionLog, ExecutionLogError

    plan = None
    if args.action == "seed":  # every input is read and checked before the store is opened
        from guides_pl.data.validate import DatasetError
        from guides_pl.reflector.memory.seed import plan_seed

        try:
            plan = plan_seed(args.data, filter_key=args.filter_key, max_demos=args.max_demos, task=args.task)
        except (DatasetError, ValueError) as err:
            print(f"guides-pl memory seed: error: {err}", file=sys.stderr)
            return 2
    embedder = SentenceEncoder() if args.embedder == "minilm" else HashingEmbedder()
    # An unusable store raises ExecutionLogError naming it: one line and exit 2 (guides_pl.cli).
    extra = {"dedup_threshold": args.dedup_threshold} if args.action == "seed" else {}
    log = ExecutionLog(args.store, embedder=embedder, read_only=args.action in ("stats", "export"), **extra)
    try:
        if args.action == "stats":
            st = log.stats()
            if args.json:
                print(json.dumps(st, indent=2))
            else:
                print(f"store           {st['path']}  ({st['bytes'] / 1e6:.1f} MB)")
                print(f"records         {st['records']}  (pairs seen {st['pairs_seen']})")
                print(f"embedder        {st['embedding_model']}  dim {st['dim']}")
                for name, n in sorted(st["tasks"].items()):
                    print(f"  task          {n:>8}  {name}")
                for name, n in sorted(st["sources"].items()):
                    print(f"  source        {n:>8}  {name}")
        elif args.action == "export":
            n = log.export_jsonl(args.out, task=args.task, embeddings=not args.no_embeddings)
            print(f"exported {n} records to {args.out}")
        elif args.action == "import":
            rep = log.import_jsonl(args.inp)
            print(f"imported {args.inp}: {rep.added} added, {rep.merged} merged into existing records; store has {len(log)}")
        elif args.action == "prune":
            older = None if args.older_than_days is None else args.older_than_days * 86400.0
            if older is None and args.max_records is None and not args.all:
                print("guides-pl memory prune: give --max-records, --older-than-days, or --all", file=sys.stderr)
                return 2
            n = log.prune(max_records=args.max_records, older_than_s=older, task=args.task, source=args.source,
                          dry_run=args.dry_run)
            print(f"{'would delete' if args.dry_run else 'deleted'} {n} records; store has {len(log)}")
        elif args.action == "seed":
            from guides_pl.reflector.memory.seed import seed_log

            print(seed_log(log, plan).line())
    except (ExecutionLogError, ValueError, FileNotFoundError) as err:  # a bad JSONL, a missing --in file
        print(f"guides-pl memory: error: {err}", file=sys.stderr)
        return 2
    finally:
        log.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
