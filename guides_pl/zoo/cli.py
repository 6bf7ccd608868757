"""`guides-pl zoo list | info NAME | download NAME | verify [NAME]`."""

from __future__ import annotations

import argparse
import sys

from guides_pl.zoo.download import ZooError, cache_dir, download_file, get_entry, verify
from guides_pl.zoo.manifest import MANIFEST_ENV, ManifestError, load_zoo


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl zoo", description="Model zoo: pretrained GUIDES models, verified.")
    p.add_argument("--manifest", action="append", default=[], help="Extra manifest file (repeatable); also $GUIDES_PL_MANIFEST.")
    sub = p.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="List entries.")
    info = sub.add_parser("info", help="Show an entry's metrics, files and model card.")
    info.add_argument("name")
    dl = sub.add_parser("download", help="Download and verify an entry's files into the cache.")
    dl.add_argument("name")
    dl.add_argument("--timeout", type=float, default=30.0)
    ver = sub.add_parser("verify", help="Check cached files against their sha256 (all entries by default).")
    ver.add_argument("name", nargs="?")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.action == "list":
            entries = load_zoo(args.manifest)
            if not entries:
                print("guides-pl zoo: no entries: this installation ships no model_zoo/manifest.yaml and "
                      f"--manifest / ${MANIFEST_ENV} name none", file=sys.stderr)
                return 1
            print(f"{'name':<28}{'kind':<14}{'architecture':<20}{'tasks':<22}{'epochs':>7}  metric")
            for e in entries.values():
                m = e.metrics[0] if e.metrics else None
                metric = f"{m.name}={m.value:.2f} (n={m.episodes})" if m else "-"
                print(f"{e.name:<28}{e.kind:<14}{e.architecture:<20}{','.join(e.tasks):<22}{e.epochs or '-':>7}  {metric}")
        elif args.action == "info":
            e = get_entry(args.name, args.manifest)
            print(f"{e.name}: {e.kind}, {e.architecture}, tasks {', '.join(e.tasks)}, epochs {e.epochs}")
            for m in e.metrics:
                ci = f" [{m.ci95[0]:.2f}, {m.ci95[1]:.2f}]" if m.ci95 else ""
                print(f"  {m.name} = {m.value:.3f}{ci} over {m.episodes} episodes (seed {m.seed})\n    measured by: {m.command}")
            for f in e.files:
                print(f"  file {f.name}: {f.size} bytes, sha256 {f.sha256}\n    from {f.url}")
            card = e.card_text()
            if card:
                print("\n" + card)
        elif args.action == "download":
            e = get_entry(args.name, args.manifest)
            for f in e.files:
                path = download_file(e, f, timeout=args.timeout)
                print(f"{e.name}/{f.name}: verified -> {path}")
        elif args.action == "verify":
            entries = [get_entry(args.name, args.manifest)] if args.name else list(load_zoo(args.manifest).values())
            bad = 0
            for e in entries:
                for f, status in verify(e):
                    print(f"{e.name}/{f.name}: {status}")
                    bad += status == "corrupt" or (args.name is not None and status == "missing")
            print(f"cache: {cache_dir()}")
            return 1 if bad else 0
    except (ZooError, ManifestError) as err:
        print(f"guides-pl zoo: {err}", file=sys.stderr)
        return 1
    return 0
