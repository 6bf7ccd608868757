"""`guides-pl analyze tsne --ckpt guided.ckpt --data lift.hdf5 [--data can.hdf5 ...] --out tsne.png`;
`guides-pl analyze headline runs/experiments/*/results.json --out docs/results/headline [--pair guides:control]`;
`guides-pl analyze sweep runs/experiments/<name>/results.json --out docs/results/<name>_sweep`;
`guides-pl analyze agreement runs/experiments/<name>/<arm>/seed_*/rollouts.json --out F`."""

from __future__ import annotations

import argparse
import errno
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl analyze", description="Analyses of guidance embeddings.")
    sub = p.add_subparsers(dest="analysis", required=True)
    t = sub.add_parser("tsne", help="t-SNE of g_t colored by task and by instruction verb (PNG + JSON)")
    t.add_argument("--ckpt", required=True, help="GuidanceFinetune checkpoint (or zoo:NAME)")
    t.add_argument("--data", required=True, action="append", help="labeled HDF5 (repeat for several tasks)")
    t.add_argument("--out", default="tsne_guidance.png", help="output PNG (a .json of the points is written beside it)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--perplexity", type=float, default=None, help="default min(30, (N-1)/3)")
    h = sub.add_parser("headline", help="GUIDES vs control across experiments: table with mean gains (JSON, MD, PNG)")
    h.add_argument("results", nargs="+", help="results.json of `guides-pl experiment` runs (files of one "
                   "experiment are combined: guides_pl/experiments/combine.py)")
    h.add_argument("--out", default="headline", help="output prefix (writes .json, .md, .png)")
    h.add_argument("--pair", action="append", default=None, metavar="A:B",
                   help="arms to compare paired (A − B; repeat). Default: every arm vs control and vs guides")
    w = sub.add_parser("sweep", help="success vs instruction accuracy (the corrupt_p arms) with Wilson intervals (PNG, JSON, MD)")
    w.add_argument("results", nargs="+", help="results.json of a `guides-pl experiment` run with corrupt_p arms "
                   "(several files of that one experiment are combined)")
    w.add_argument("--source", default="expert_oracle", help="the rollout source of the sweep's arms")
    w.add_argument("--reference", default="control", help="arm drawn as a horizontal band")
    w.add_argument("--out", default="sweep", help="output prefix (writes .png, .json, .md)")
    a = sub.add_parser("agreement", help="where the instruction and the expert oracle disagree on-policy: "
                                         "confusion of phase verbs (JSON, MD)")
    a.add_argument("rollouts", nargs="+", help="rollouts.json of guided arms run with record_oracle_agreement")
    a.add_argument("--out", default="agreement", help="output prefix (writes .json, .md)")
    return p


def _pair(text: str) -> tuple[str, str]:
    a, sep, b = text.partition(":")
    if not sep or not a or not b:
        raise ValueError(f"--pair {text!r}: expected ARM_A:ARM_B")
    return a, b


def _table(name: str, build: Callable[[], Any], write: Callable[[Any, str], dict[str, Any]],
           fmt: Callable[[Any], str], out: str) -> int:
    """Build an analysis (a ValueError is a bad input: one line, exit 2), write it, print it.

    Every output is written into a hidden staging folder beside `out` first and the files are
    renamed into place together once all of them were written: a writer that fails (a figure, a
    table) leaves none of them new, never a `.json` without its `.md`."""
    try:
        result = build()
        text = fmt(result)
    except ValueError as err:
        print(f"guides-pl analyze {name}: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    paths = write_together(lambda prefix: write(result, prefix), out)
    print(text)
    print("written: " + ", ".join(str(p) for p in paths.values()))
    return 0


def write_together(write: Callable[[str], dict[str, Any]], out: str | Path) -> dict[str, Path]:
    """`write(prefix)` into a staging folder beside `out`, then each file it wrote renamed to
    `out`'s folder (synced renames); the staging folder is removed whatever happens."""
    import shutil

    from guides_pl.atomic import replace_synced, temp_path

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = temp_path(out, "staging")
    staging.mkdir()
    try:
        written = write(str(staging / out.name))
        staged = sorted(staging.iterdir())  # all of them: a writer may write more than it returns
        for p in staged:  # what would stop a rename half-way stops all of them before the first
            if (out.parent / p.name).is_dir():
                raise IsADirectoryError(errno.EISDIR, "is a folder; cannot write the analysis there", str(out.parent / p.name))
        for p in staged:
            replace_synced(p, out.parent / p.name)
        return {k: out.parent / Path(p).name for k, p in written.items()}
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    if args.analysis == "tsne":
        from guides_pl.experiments.tsne import run_tsne

        try:
            rec = run_tsne(args.ckpt, args.data, args.out, seed=args.seed, perplexity=args.perplexity)
        except (FileNotFoundError, ValueError) as err:
            print(f"guides-pl analyze tsne: {err}", file=sys.stderr)
            return 2
        print(f"wrote {rec['png']} ({len(rec['points'])} (task, instruction) pairs)")
    elif args.analysis == "headline":
        from guides_pl.experiments import headline
        from guides_pl.experiments.combine import combine_reports
        from guides_pl.experiments.inputs import load_results

        def build() -> Any:  # a malformed --pair is a bad input too
            pairs = None if args.pair is None else [_pair(x) for x in args.pair]
            return headline.summarize(combine_reports(load_results(args.results)), pairs=pairs)

        return _table("headline", build, headline.write_summary, headline.format_markdown, args.out)
    elif args.analysis == "sweep":
        from guides_pl.experiments import sweep_figure
        from guides_pl.experiments.combine import combine_one
        from guides_pl.experiments.inputs import load_results

        return _table("sweep", lambda: sweep_figure.build_sweep(combine_one(load_results(args.results)), source=args.source,
                                                                 reference=args.reference),
                      sweep_figure.write_sweep, sweep_figure.format_sweep, args.out)
    elif args.analysis == "agreement":
        from guides_pl.experiments import agreement

        return _table("agreement", lambda: agreement.agreement_table(agreement.load_steps(args.rollouts)),
                      agreement.write_agreement, agreement.format_agreement, args.out)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
