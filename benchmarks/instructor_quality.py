"""Quality of the fine-tuned tiny Instructor on held-out demos (issue 6).

Labels a copy of a dataset with the kinematic labeler, fine-tunes the Instructor with the recipe
of an Instructor config (`--config`, default `configs/instructor/tiny_lift.yaml`: its model
init_args, batch size, stride, epochs and gradient clipping) on all but the last `--test-demos`
demos, then decodes every step of the held-out demos and reports:

* verb accuracy: how often the generated Next Action has the kinematic label's phase verb
  (`guides_pl.instructor.labelers.action_verb`), overall and per verb, and the confusion matrix;
* Conf(a) (mean max-softmax over the Next Action tokens) on right vs wrong answers.

    python benchmarks/instructor_quality.py --data data/lift_img.hdf5 --test-demos 5
    python benchmarks/instructor_quality.py --data data/can_img.hdf5 --config configs/instructor/tiny_can.yaml
    python benchmarks/instructor_quality.py --collect 20 --task Lift --image-size 32

Flags given explicitly (--epochs, --lr, ...) override the config. Writes a JSON summary (`--out`)
and prints a table. CPU only; set `--threads`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


def _quantiles(xs: list[float]) -> dict[str, float]:
    import numpy as np

    if not xs:
        return {"n": 0}
    a = np.asarray(xs)
    return {"n": int(a.size), "mean": float(a.mean()), "p10": float(np.quantile(a, 0.1)),
            "p50": float(np.median(a)), "p90": float(np.quantile(a, 0.9))}


DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "instructor" / "tiny_lift.yaml"


def load_recipe(path: str | Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(model init_args, data init_args, trainer args) of an Instructor `guides-pl fit` config."""
    import yaml

    path = Path(path)
    try:
        cfg = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise SystemExit(f"{path}: cannot read Instructor config ({err})") from err
    model = dict((cfg.get("model") or {}).get("init_args") or {})
    if not model and "model" in cfg:
        raise SystemExit(f"{path}: field 'model.init_args' is missing")
    return model, dict((cfg.get("data") or {}).get("init_args") or {}), dict(cfg.get("trainer") or {})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=None, help="HDF5 with camera obs (copied; labels written to the copy)")
    p.add_argument("--collect", type=int, default=0, help="collect this many demos instead of --data")
    p.add_argument("--task", default="Lift")
    p.add_argument("--image-size", type=int, default=None, help="default: the config's image_size (32)")
    p.add_argument("--image-key", default="agentview_image", help="'none' for text-only prompts")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="Instructor fit config giving the recipe")
    p.add_argument("--test-demos", type=int, default=5)
    p.add_argument("--epochs", type=int, default=None, help="default: the config's trainer.max_epochs")
    p.add_argument("--batch-size", type=int, default=None, help="default: the config's data batch_size")
    p.add_argument("--stride", type=int, default=None, help="training step stride (evaluation uses every step)")
    p.add_argument("--lr", type=float, default=None, help="default: the config's model lr")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save-dir", default=None, help="save the fine-tuned Instructor here")
    p.add_argument("--out", default="instructor_quality.json")
    args = p.parse_args(argv)
    model_args, data_args, trainer_args = load_recipe(args.config)
    image_size = args.image_size or int(model_args.get("image_size", 32))
    model_args.update(image_size=image_size, val_generate_batches=0, save_dir=args.save_dir)
    if args.lr is not None:
        model_args["lr"] = args.lr
    epochs = args.epochs if args.epochs is not None else int(trainer_args.get("max_epochs", 8))
    batch_size = args.batch_size if args.batch_size is not None else int(data_args.get("batch_size", 32))
    stride = args.stride if args.stride is not None else int(data_args.get("stride", 1))

    import torch

    torch.set_num_threads(args.threads)
    import lightning.pytorch as pl

    from guides_pl.instructor.dataset import InstructionDataset, InstructorDataModule
    from guides_pl.instructor.demo_io import demo_names, env_name_and_task
    from guides_pl.instructor.label_cli import main as label_main
    from guides_pl.instructor.labelers import action_verb
    from guides_pl.instructor.module import InstructorModule

    work = Path(tempfile.mkdtemp(prefix="instructor_quality_"))
    image_key = None if args.image_key.lower() == "none" else args.image_key
    t0 = time.time()
    if args.collect:
        from guides_pl.envs.collect import collect

        cams = (image_key[: -len("_image")],) if image_key else ()
        data = collect(task=args.task, n_episodes=args.collect, out_path=work / "data.hdf5", seed=args.seed,
                       cameras=cams, image_size=image_size)
    elif args.data:
        data = work / "data.hdf5"
        shutil.copy(args.data, data)
    else:
        p.error("give --data or --collect N")
    t_collect = time.time() - t0
    if label_main(["--data", str(data), "--labeler", "kinematic"]) != 0:
        return 1
    import h5py

    with h5py.File(data, "r") as f:
        names = demo_names(f)
        task = env_name_and_task(f)[0] or args.task  # the file's env, not the --collect default
    if len(names) <= args.test_demos:
        p.error(f"{len(names)} demos; need more than --test-demos {args.test_demos}")
    train, test = names[: -args.test_demos], names[-args.test_demos :]

    pl.seed_everything(args.seed, workers=True)
    dm = InstructorDataModule(str(data), image_key=image_key, batch_size=batch_size, stride=stride,
                              train_demos=train, val_demos=[])
    model = InstructorModule(**model_args)
    trainer = pl.Trainer(accelerator="cpu", devices=1, max_epochs=epochs, logger=False, enable_checkpointing=False,
                         gradient_clip_val=trainer_args.get("gradient_clip_val"), log_every_n_steps=10,
                         enable_progress_bar=sys.stderr.isatty(), num_sanity_val_steps=0)
    t1 = time.time()
    trainer.fit(model, datamodule=dm)
    t_train = time.time() - t1

    test_set = InstructionDataset(data, demos=test, image_key=image_key, stride=1)
    ins = model.instructor(cache_size=0)
    t2 = time.time()
    rows = []
    bs = 32
    for i in range(0, len(test_set), bs):
        chunk = [test_set[j] for j in range(i, min(i + bs, len(test_set)))]
        outs = ins.generate([s["image"] for s in chunk], [s["state"] for s in chunk], [s["task"] for s in chunk])
        for s, o in zip(chunk, outs, strict=True):
            rows.append({"label": action_verb(s["next_action"]), "pred": action_verb(o.next_action),
                         "confidence": o.confidence, "parsed": o.parsed, "exact": o.next_action == s["next_action"]})
    t_eval = time.time() - t2

    right = [r["confidence"] for r in rows if r["pred"] == r["label"]]
    wrong = [r["confidence"] for r in rows if r["pred"] != r["label"]]
    per_verb = {}
    for v, n in Counter(r["label"] for r in rows).most_common():
        hit = sum(1 for r in rows if r["label"] == v and r["pred"] == v)
        per_verb[v] = {"n": n, "acc": hit / n}
    confusion = Counter(f"{r['label']}->{r['pred']}" for r in rows if r["pred"] != r["label"])
    matrix: dict[str, dict[str, int]] = {}
    for r in rows:  # label verb -> predicted verb -> steps
        row = matrix.setdefault(str(r["label"]), {})
        row[str(r["pred"])] = row.get(str(r["pred"]), 0) + 1
    summary = {
        "task": task, "train_demos": len(train), "test_demos": len(test), "test_steps": len(rows),
        "config": str(args.config), "recipe": {k: v for k, v in model_args.items() if k != "save_dir"},
        "batch_size": batch_size, "stride": stride, "test_demo_names": list(test),
        "train_samples": len(dm.train_set), "epochs": epochs, "image_key": image_key,
        "image_size": image_size, "trainable_fraction": model.trainable_fraction,
        "verb_accuracy": len(right) / max(len(rows), 1),
        "exact_next_action": sum(r["exact"] for r in rows) / max(len(rows), 1),
        "parsed_rate": sum(r["parsed"] for r in rows) / max(len(rows), 1),
        "confidence_right": _quantiles(right), "confidence_wrong": _quantiles(wrong),
        "per_verb": per_verb, "top_confusions": dict(confusion.most_common(6)), "confusion": matrix,
        "seconds": {"collect": round(t_collect, 1), "train": round(t_train, 1), "eval": round(t_eval, 1)},
        "torch_threads": args.threads,
    }
    Path(args.out).write_text(json.dumps(summary, indent=2))
    print(f"\n{task}: {len(train)} train / {len(test)} held-out demos, {len(rows)} held-out steps")
    print(f"verb accuracy {100 * summary['verb_accuracy']:.1f}%  exact {100 * summary['exact_next_action']:.1f}%  "
          f"parsed {100 * summary['parsed_rate']:.1f}%")
    print(f"{'verb':<10}{'n':>6}{'acc':>8}")
    for v, d in per_verb.items():
        print(f"{v!s:<10}{d['n']:>6}{100 * d['acc']:>7.1f}%")
    verbs = list(per_verb) + sorted({p for row in matrix.values() for p in row} - set(per_verb))
    print("confusion (rows: label verb, columns: predicted verb)")
    print(f"{'':<10}" + "".join(f"{v[:7]!s:>8}" for v in verbs))
    for v in per_verb:
        print(f"{v!s:<10}" + "".join(f"{matrix[str(v)].get(str(c), 0):>8}" for c in verbs))
    for name, q in (("right", summary["confidence_right"]), ("wrong", summary["confidence_wrong"])):
        if q["n"]:
            print(f"Conf(a) on {name:<5} n={q['n']:<5} mean {q['mean']:.3f}  p10 {q['p10']:.3f}  "
                  f"p50 {q['p50']:.3f}  p90 {q['p90']:.3f}")
    print(f"train {t_train:.0f}s, eval {t_eval:.0f}s; summary in {args.out}")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
