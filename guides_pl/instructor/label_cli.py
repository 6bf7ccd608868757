"""`guides-pl label`: write per-step Condition / Next Action labels into a robomimic HDF5.

    guides-pl label --data data/lift.hdf5 --labeler kinematic
    guides-pl label --data data/lift.hdf5 --labeler vlm --endpoint http://127.0.0.1:8000/v1 \
        --model Qwen/Qwen2-VL-7B-Instruct --image-key agentview_image --concurrency 16
    guides-pl label --data data/lift.hdf5 --labeler vlm --local-model path/or/zoo:instructor-tiny

Labels are written atomically (a copy of the file is written and renamed over it) and replace
earlier ones. VLM labeling resumes: demos already labeled by the same labeler id are skipped
(unless --overwrite), and finished demos are journaled in `<data>.label-journal.jsonl`, so an
interrupted run continues where it stopped. Prints label counts per verb and the unparsed count.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import Counter
from pathlib import Path

import h5py

from guides_pl.data import schema
from guides_pl.data.validate import FileMeta
from guides_pl.instructor.demo_io import (
    REQUIRED_KEYS,
    existing_labeler,
    iter_demos,
    write_labels_atomic,
)
from guides_pl.instructor.labelers import KinematicLabeler, Labeler, label_counts
from guides_pl.instructor.parser import ParsedInstruction


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl label", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="robomimic HDF5 to label (modified in place, atomically)")
    p.add_argument("--labeler", choices=("kinematic", "vlm"), default="kinematic")
    p.add_argument("--demos", nargs="*", default=None, help="only these demos (default: all)")
    p.add_argument("--overwrite", action="store_true", help="relabel demos this labeler already labeled")
    p.add_argument("--window", type=int, default=5, help="kinematic: look-ahead smoothing steps")
    p.add_argument("--directions", action="store_true",
                   help="kinematic: name the direction to the object in approach/align instructions")
    g = p.add_argument_group("vlm labeler")
    g.add_argument("--endpoint", default=None, help="OpenAI-compatible base URL, e.g. http://127.0.0.1:8000/v1")
    g.add_argument("--model", default=None, help="model name served by --endpoint")
    g.add_argument("--api-key-env", default=None, help="environment variable holding the API key (none sent otherwise)")
    g.add_argument("--local-model", default=None, help="saved Instructor folder / zoo:NAME run locally instead")
    g.add_argument("--image-key", default=None, help="camera obs key sent as the RGB observation")
    g.add_argument("--concurrency", type=int, default=8, help="requests in flight at once")
    g.add_argument("--max-retries", type=int, default=3, help="HTTP retries per request")
    g.add_argument("--timeout", type=float, default=60.0, help="seconds per HTTP request")
    g.add_argument("--every", type=int, default=1, help="query every N-th step, hold the label in between")
    g.add_argument("--max-tokens", type=int, default=128)
    return p


def make_labeler(args: argparse.Namespace) -> Labeler:
    if args.labeler == "kinematic":
        return KinematicLabeler(window=args.window, directions=args.directions)
    from guides_pl.instructor.vlm_labeler import VLMLabeler

    if args.endpoint:
        from guides_pl.openai_client import OpenAIChatClient

        if not args.model:
            raise SystemExit("guides-pl label: --endpoint needs --model (the served model name)")
        backend = OpenAIChatClient(args.endpoint, args.model, api_key_env=args.api_key_env,
                                   concurrency=args.concurrency, max_retries=args.max_retries,
                                   timeout=args.timeout, max_tokens=args.max_tokens)
        name = f"vlm:{args.model}"
    elif args.local_model:
        from guides_pl.instructor.inference import Instructor

        backend = Instructor.from_pretrained(args.local_model, max_new_tokens=args.max_tokens)
        name = f"vlm:{args.local_model}"
    else:
        raise SystemExit("guides-pl label: --labeler vlm needs --endpoint URL --model NAME or --local-model PATH")
    return VLMLabeler(backend, name=name, every=args.every)


def _image_key(data: Path, requested: str | None, names: list[str]) -> str | None:
    """--image-key, or the file's only camera when it has exactly one (None for low-dim files)."""
    if requested:
        return requested
    from guides_pl.data.validate import open_readonly

    with open_readonly(data) as f:
        keys = sorted(k for k in f["data"][names[0]]["obs"] if k.endswith("_image")) if names else []
    if len(keys) > 1:
        raise ValueError(f"{data}: several cameras {keys}; choose one with --image-key")
    return keys[0] if keys else None


def _journal_path(data: Path) -> Path:
    return data.with_name(data.name + ".label-journal.jsonl")


def _load_journal(path: Path, labeler: str) -> dict[str, list[ParsedInstruction]]:
    done: dict[str, list[ParsedInstruction]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue  # a torn last line from an interrupted run
        if rec.get("labeler") == labeler:
            done[rec["demo"]] = [ParsedInstruction(*s) for s in rec["steps"]]
    return done


def validate_before_labeling(data: Path, image_key: str | None = None) -> FileMeta:
    """Run the validator `fit` uses before anything is written: a file `label` writes into is one
    `fit` accepts. The default low-dim keys of `fit` the file has are checked (finite, lengths),
    the EEF keys the motion deltas need, the camera the VLM sees, and the actions' width against
    the env (`guides_pl.envs.action_width`, as `fit` checks it).

    Returns:
        the file's metadata; its `demos` are the demos to label (the validator's list and order).

    Raises:
        DatasetError: naming the file, demo and key (a non-HDF5 file included).
    """
    from guides_pl.data.validate import open_readonly, read_file_meta, validate_file

    with open_readonly(data) as f:
        meta = read_file_meta(f, data)
        present: set[str] = set()
        for demo in meta.demos:
            obs = f[schema.DATA_GROUP][demo].get(schema.KEY_OBS)
            present |= set(obs) if isinstance(obs, h5py.Group) else set()
    low_dim = list(dict.fromkeys([*REQUIRED_KEYS, *(k for k in schema.DEFAULT_LOW_DIM_KEYS if k in present)]))
    checked = validate_file(data, obs_keys=low_dim, rgb_keys=[image_key] if image_key else [])
    from guides_pl.envs.action_width import check_file_action_width

    check_file_action_width(data)  # `fit`'s check of the actions against the env
    return checked


def run(args: argparse.Namespace) -> dict[str, int]:
    from guides_pl.data.validate import DatasetError, open_readonly

    data = Path(args.data)
    meta = validate_before_labeling(data, args.image_key if args.labeler == "vlm" else None)
    from guides_pl.progress import ProgressBar

    labeler = make_labeler(args)
    with open_readonly(data) as f:
        names = list(args.demos) if args.demos else list(meta.demos)
        unknown = [n for n in names if n not in meta.demos]
        if unknown:
            raise DatasetError(f"no demos {unknown} (--demos)", file=data)
        skip = set()
        if labeler.resumable and not args.overwrite:
            skip = {n for n in names if existing_labeler(f, n) == labeler.name}
    journal = _journal_path(data)
    done = _load_journal(journal, labeler.name) if labeler.resumable and not args.overwrite else {}
    todo = [n for n in names if n not in skip]
    if skip:
        print(f"skipping {len(skip)} demos already labeled by {labeler.name}")
    labels: dict[str, list[ParsedInstruction]] = {}
    image_key = _image_key(data, args.image_key, meta.demos) if args.labeler == "vlm" else None
    pending = [n for n in todo if n not in done]
    labels.update({n: done[n] for n in todo if n in done})
    with (open(journal, "a") if labeler.resumable else open(os.devnull, "w") as jf,
          ProgressBar(f"label ({labeler.name})", len(pending), unit="demos", enabled=None) as bar):  # terminal only
        for demo in iter_demos(data, image_key=image_key, demos=pending):
            steps = labeler.label_demo(demo)
            labels[demo.name] = steps
            jf.write(json.dumps({"labeler": labeler.name, "demo": demo.name,
                                 "steps": [[s.condition, s.next_action, s.chain_of_thought, s.parsed, s.raw] for s in steps]}) + "\n")
            jf.flush()
            bar.advance()
    if labels:
        write_labels_atomic(data, labels, labeler.name)
    if labeler.resumable and journal.exists():
        journal.unlink()  # everything is in the HDF5 now
    counts: Counter[str] = Counter()
    for steps in labels.values():
        counts += label_counts(steps)
    total = sum(counts.values())
    print(f"{data}: labeled {len(labels)} demos, {total} steps with {labeler.name}")
    for verb, c in sorted(counts.items(), key=lambda kv: (kv[0] == "unparsed", -kv[1])):
        if verb != "unparsed":
            print(f"  {verb:<10}{c:>7}  ({100 * c / max(total, 1):5.1f}%)")
    print(f"  unparsed  {counts.get('unparsed', 0):>7}")
    return dict(counts)


def main(argv: list[str] | None = None) -> int:
    """`guides-pl label`; input errors propagate to the CLI's one handler (`guides_pl.cli`)."""
    run(build_parser().parse_args(argv))
    return 0
