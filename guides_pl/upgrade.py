"""`guides-pl upgrade`: your robomimic policy, fine-tuned with GUIDES, before / after in one table.

    guides-pl upgrade --base-ckpt model_epoch_300.pth --data lift.hdf5 --labels --out runs/upgrade
    guides-pl upgrade --base-ckpt zoo:lift-bct-base --data lift.hdf5 --instructor zoo:lift-instructor-tiny

Every input is checked first (the checkpoint loads and says how many epochs it trained, the data
file has the checkpoint's observation keys and what labelling / rendering needs, the checkpoint
has the env metadata rollouts need, the Instructor exists): a problem is one line naming the file
and field, exit code 2, and nothing is written. Then, each step the public `guides-pl` command a
user would type, printed before it runs:

1. the data file is copied into `--out` (your file is never modified);
2. `guides-pl label` labels the demos that have no labels (`--directions` when the file has the
   object's pose);
3. with `--labels`: `guides-pl render` renders the Instructor's camera when the file has no
   images, and `guides-pl fit` trains the tiny offline Instructor on the labels;
4. `guides-pl experiment` runs a generated YAML (`<out>/upgrade_experiment.yaml`): the seed's
   control and GUIDES, fine-tuned from the checkpoint with the headline's recipe for +10% of the
   base's own epochs (its epoch unit, e.g. a robomimic run's `epoch_every_n_steps`), then base /
   control / GUIDES rolled out on the same episode seeds; the table is printed and written as
   `<out>/experiments/upgrade/results.{json,md,png}`.

Rerunning resumes: the copy, labels, images and Instructor are kept, and the experiment reuses
every arm whose inputs are unchanged (cached by content).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from guides_pl.atomic import atomic_output, atomic_write_bytes
from guides_pl.quickstart import CONFIGS, RECIPE_KEYS, StepLog, print_steps, run_step

#: the headline's fine-tune length: E_eta = 10% of the base's epochs (its own epoch unit)
FRACTION = 0.1
#: the headline's arms this command runs (configs/experiments/headline_lift.yaml)
ARMS = ("base", "control", "guides")
META_FILE = "guides_pl_instructor.json"  # guides_pl.instructor.inference.META_FILE (no torch import here)
STAMP = ".upgrade_source.json"  # beside the copy: which source file (size, mtime) it was copied from


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (through guides_pl.cli's handler)
        hint = " (see --help)"
        raise argparse.ArgumentError(None, message if message.endswith(hint) else message + hint)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="guides-pl upgrade", description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--base-ckpt", required=True, help="base policy: robomimic model_epoch_N.pth, a guides-pl .ckpt or zoo:NAME")
    p.add_argument("--data", required=True, help="robomimic HDF5 (states, actions, the checkpoint's observations)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--instructor", default=None, help="saved Instructor folder (or archive) or zoo:NAME")
    src.add_argument("--labels", action="store_true", help="train the tiny offline Instructor on the file's kinematic labels")
    p.add_argument("--out", default="runs/upgrade", help="folder for the data copy, the Instructor, checkpoints and results")
    p.add_argument("--episodes", type=int, default=50, help="rollouts per arm (the same episode seeds for every arm)")
    p.add_argument("--horizon", type=int, default=400, help="max steps per episode (robomimic's rollout default)")
    p.add_argument("--seed", type=int, default=7000, help="first episode seed (7000+: the test range, selection.py)")
    p.add_argument("--workers", type=int, default=2, help="rollout worker processes")
    p.add_argument("--train-seed", type=int, default=0, help="training seed of the fine-tunes")
    p.add_argument("--fraction", type=float, default=FRACTION, help="E_eta = fraction * the base's epochs")
    p.add_argument("--base-epochs", type=int, default=None,
                   help="E, when the checkpoint does not say (default: read from it)")
    p.add_argument("--batch-size", type=int, default=100, help="fine-tune batch size")
    p.add_argument("--camera", default="agentview", help="the camera the Instructor sees")
    p.add_argument("--image-size", type=int, default=32, help="the Instructor's camera size (rendered and at rollout)")
    p.add_argument("--instructor-epochs", type=int, default=None,
                   help="--labels: Instructor epochs (default: configs/instructor/tiny_lift.yaml's)")
    return p


@dataclass
class Plan:
    """What the checks found: the base's windows and epochs, and what the data needs."""

    base_ckpt: str
    architecture: str
    obs_keys: list[str]
    frame_stack: int
    seq_length: int
    epochs: int
    epoch_steps: int | None
    instructor: str | None


# ------------------------------------------------------------------------------------ the checks
def _image_key(camera: str) -> str:
    return f"{camera}_image"


def check_inputs(args: argparse.Namespace) -> Plan:
    """Every input checked before anything runs or is written.

    Raises:
        CheckpointError, MissingEnvMetadata, DatasetError, ZooError, FileNotFoundError: naming
        the file and the field (one line and exit code 2 through `guides_pl.cli`).
    """
    from guides_pl.data import schema
    from guides_pl.data.validate import DatasetError, open_readonly, validate_file
    from guides_pl.evaluation.specs import MissingEnvMetadata, env_args_from_checkpoint
    from guides_pl.policies.checkpoint import CheckpointError, load_policy

    if args.episodes < 1 or args.horizon < 1 or args.workers < 1 or args.batch_size < 1:
        raise argparse.ArgumentError(None, "--episodes, --horizon, --workers and --batch-size must be >= 1")
    if not 0 < args.fraction <= 1:
        raise argparse.ArgumentError(None, f"--fraction must be in (0, 1], got {args.fraction}")
    open_readonly(args.data).close()  # a missing / non-HDF5 --data named before --out is compared with it
    check_out(Path(args.out), Path(args.data))
    # the checkpoint: it loads as a base policy, says its epochs and the env to roll out in
    loaded = load_policy(args.base_ckpt)
    epochs = args.base_epochs or loaded.epochs_trained
    if not epochs:
        raise CheckpointError(args.base_ckpt, "does not say how many epochs it trained (field epochs_trained, "
                              "or a robomimic model_epoch_N.pth name): pass --base-epochs E")
    try:
        env_args_from_checkpoint(loaded.path)
    except MissingEnvMetadata as err:  # its advice names evaluate's options; here the checkpoint must say
        raise MissingEnvMetadata(str(err).split("; pass ")[0] + "; the arms are rolled out in the env the base "
                                 "checkpoint names (robomimic writes it with the run's dataset)") from None
    shapes = loaded.shape_meta.get("obs") or {}
    obs_keys = list(shapes)
    rgb = [k for k in obs_keys if len(shapes[k]) == 3]
    low_dim = [k for k in obs_keys if k not in rgb]
    # the data: the checkpoint's observations (finite, lengths), then what labelling / rendering need
    validate_file(args.data, obs_keys=low_dim, rgb_keys=rgb)
    needs = data_needs(args.data, _image_key(args.camera))
    if needs.unlabelled:
        from guides_pl.instructor.label_cli import validate_before_labeling

        validate_before_labeling(Path(args.data))  # the EEF keys the kinematic labels are computed from
    if args.labels and needs.no_camera and needs.no_states:
        raise DatasetError(f"has no camera images {_image_key(args.camera)!r} and no states to render them from "
                           "(--labels trains the Instructor on camera frames)", file=args.data, demo=needs.no_states[0],
                           key=schema.KEY_STATES)
    policy = loaded.policy
    epoch_def = dict(loaded.metadata.get("epoch_definition") or {})
    return Plan(
        base_ckpt=args.base_ckpt if args.base_ckpt.startswith("zoo:") else str(Path(loaded.path).resolve()),
        architecture=loaded.architecture, obs_keys=obs_keys,
        frame_stack=int(getattr(policy, "obs_horizon", 1)),
        seq_length=int(getattr(getattr(policy, "config", None), "seq_length", 1)),
        epochs=int(epochs), epoch_steps=int(epoch_def["steps"]) if epoch_def.get("kind") == "gradient_steps" else None,
        instructor=None if args.labels else check_instructor(args.instructor))


@dataclass
class DataNeeds:
    """What a data file lacks for the steps: labels, the Instructor's camera, states to render it."""

    demos: list[str]
    unlabelled: list[str]
    has_object: bool  # every demo has obs/object (the object's pose: `label --directions`)
    no_camera: bool  # some demo lacks the camera key
    no_states: list[str]


def data_needs(path: str | Path, image_key: str) -> DataNeeds:
    """What `path` (a robomimic HDF5) needs before the fine-tunes."""
    import h5py

    from guides_pl.data import schema
    from guides_pl.data.validate import open_readonly, read_file_meta

    with open_readonly(path) as f:
        meta = read_file_meta(f, path)
        groups = [(d, f[schema.DATA_GROUP][d]) for d in meta.demos]
        obs = [g.get(schema.KEY_OBS) for _, g in groups]
        keys = [set(o) if isinstance(o, h5py.Group) else set() for o in obs]
        return DataNeeds(
            demos=list(meta.demos), unlabelled=[d for d, g in groups if schema.INSTRUCTIONS_GROUP not in g],
            has_object=all(schema.OBJECT in k for k in keys), no_camera=any(image_key not in k for k in keys),
            no_states=[d for d, g in groups if schema.KEY_STATES not in g or g[schema.KEY_STATES].ndim != 2])


def check_instructor(ref: str) -> str:
    """A saved Instructor folder, an archive of one, or a zoo entry of kind `instructor`."""
    from guides_pl.zoo.resolve import is_zoo_ref

    if is_zoo_ref(ref):
        from guides_pl.zoo.download import ZooError, get_entry

        entry = get_entry(ref[len("zoo:"):])
        if entry.kind != "instructor":
            raise ZooError(f"--instructor {ref}: a {entry.kind} entry, not an instructor")
        return ref
    path = Path(ref)
    if path.is_dir() and not (path / META_FILE).is_file():
        raise FileNotFoundError(errno.ENOENT, f"no {META_FILE}: not a saved guides-pl Instructor (--instructor)", ref)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "no such Instructor folder or archive (--instructor)", ref)
    return str(path.resolve())


# ------------------------------------------------------------------------------------ the steps
def _source_id(src: Path) -> dict[str, Any]:
    st = src.stat()
    return {"source": str(src.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def check_out(out: Path, data: Path) -> None:
    """`out` is new, or holds the upgrade of this very data file: its Instructor and arms were made
    from its copy, and a rerun on another file (or a changed one) would reuse them."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(errno.EEXIST, "--out exists and is not a folder", str(out))
    stamp = out / "data" / STAMP
    source = json.loads(stamp.read_text()) if stamp.is_file() else None
    if source is not None and source != _source_id(data):
        raise FileExistsError(errno.EEXIST, f"--out holds the upgrade of {source['source']} as it was (size "
                              f"{source['size']}, mtime_ns {source['mtime_ns']}), not of --data {data} as it is now: "
                              "give another --out, or delete this one to start over", str(out))


def copy_data(src: Path, dst: Path) -> bool:
    """Copy `src` to `dst` (through a temp file) unless `dst` is the copy of this very `src`
    (same path, size and mtime): the copy keeps the labels and images added to it. True if copied."""
    source = _source_id(src)
    stamp = dst.with_name(STAMP)
    if dst.is_file() and stamp.is_file() and json.loads(stamp.read_text()) == source:
        return False
    print(f"\ncopying {src} -> {dst} (your file is not modified)", flush=True)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(dst) as tmp:
        shutil.copyfile(src, tmp)
    atomic_write_bytes(stamp, json.dumps(source).encode())
    return True


def _read_config(*parts: str) -> dict[str, Any]:
    return yaml.safe_load((CONFIGS.joinpath(*parts)).read_text())


def experiment_config(args: argparse.Namespace, plan: Plan, data: Path, instructor: str, out: Path) -> dict[str, Any]:
    """The experiment YAML: the headline's shared settings (configs/experiments/headline_base.yaml),
    its base / control / GUIDES arms (headline_lift.yaml) with GUIDES at the shipped recipe
    (configs/guidance/guides_bc_transformer_cpu.yaml), for `fraction` of the base's epochs, and
    the data windows the base was trained on."""
    cfg = _read_config("experiments", "headline_base.yaml")
    headline = _read_config("experiments", "headline_lift.yaml")
    recipe = _read_config("guidance", "guides_bc_transformer_cpu.yaml")["model"]["init_args"]
    cfg.pop("__base__", None)
    cfg = {"name": "upgrade", "base_ckpt": plan.base_ckpt, "output_dir": str(out / "experiments"),
           "description": f"{Path(args.base_ckpt).name} (E = {plan.epochs}) + {100 * args.fraction:g}%: base, seed's "
           "control, GUIDES", **{k: v for k, v in cfg.items() if k not in ("name", "base_ckpt", "output_dir")},
           "seeds": [args.train_seed]}
    cfg["data"]["init_args"] = {**cfg["data"]["init_args"], "paths": str(data), "obs_keys": plan.obs_keys,
                                "frame_stack": plan.frame_stack, "seq_length": plan.seq_length,
                                "batch_size": args.batch_size, "with_instructions": True}
    # +10% of the base's own epochs: no min_epochs clamp (it made "+10%" 3.3x on a short base)
    cfg["finetune"].update(schedule_fraction=args.fraction, min_epochs=1, epoch_every_n_steps="base")
    if args.base_epochs is not None:
        cfg["finetune"]["base_epochs"] = args.base_epochs
    cfg["rollout"].update(n_episodes=args.episodes, seed=args.seed, horizon=args.horizon, n_workers=args.workers)
    cfg["rollout_policy"].update(instructor={"checkpoint": instructor, "camera": args.camera}, image_size=args.image_size,
                                 record_oracle_agreement=False)  # the oracle's look-ahead: a research metric, not the table
    arms = []
    for arm in (a for a in headline["arms"] if a["name"] in ARMS):
        arm = dict(arm)
        if arm["name"] == "guides":
            arm["finetune"] = {**arm.get("finetune", {}), **{k: recipe[k] for k in RECIPE_KEYS}}
            arm["description"] = (f"GUIDES (the shipped recipe: phi frozen, g at {recipe['inject_at'] or 'the transformer output'}, "
                                  f"psi lr {recipe['aem_lr'] or 'as D'}), the Instructor")
        elif arm["name"] == "control":
            arm["description"] = "seed's control: the base trains as long as GUIDES (all parameters, its own optimizer)"
        else:
            arm["description"] = "the checkpoint as given"
        arms.append(arm)
    cfg["arms"] = arms
    return cfg


def fit_instructor(args: argparse.Namespace, data: Path, folder: Path, log: StepLog) -> None:
    """`guides-pl fit` of the tiny Instructor, unless `folder` holds the one this command trains
    (the same command line: the camera, size and epochs)."""
    cmd = ["fit", "--config", str(CONFIGS / "instructor" / "tiny_lift.yaml"),
           f"--data.init_args.data_path={data}", f"--data.init_args.image_key={_image_key(args.camera)}",
           f"--model.init_args.image_size={args.image_size}", f"--model.init_args.save_dir={folder}",
           f"--trainer.default_root_dir={folder}", f"--seed_everything={args.train_seed}"]
    if args.instructor_epochs is not None:
        cmd.append(f"--trainer.max_epochs={args.instructor_epochs}")
    stamp = folder / ".upgrade_fit.json"
    if (folder / META_FILE).is_file() and stamp.is_file() and json.loads(stamp.read_text()) == cmd:
        return
    run_step("upgrade", cmd, log)
    atomic_write_bytes(stamp, json.dumps(cmd).encode())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    plan = check_inputs(args)  # before anything is written
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("WANDB_MODE", "offline")
    out = Path(args.out)
    data = out / "data" / Path(args.data).name
    log: StepLog = []
    t_start = time.perf_counter()
    steps = f"{plan.epoch_steps} gradient steps" if plan.epoch_steps else "one pass over the data"
    e_eta = math.ceil(args.fraction * plan.epochs - 1e-9)
    print(f"base: {plan.base_ckpt} ({plan.architecture}, E = {plan.epochs} epochs of {steps}); control and GUIDES "
          f"train {100 * args.fraction:g}% more: {e_eta} epoch{'s' if e_eta != 1 else ''}", flush=True)

    copy_data(Path(args.data), data)
    needs = data_needs(data, _image_key(args.camera))  # the copy's: a rerun finds its labels and images
    if needs.unlabelled:  # only those: labels the file came with are kept
        run_step("upgrade", ["label", "--data", str(data), "--labeler", "kinematic", *(["--directions"] if needs.has_object else []),
              *([] if needs.unlabelled == needs.demos else ["--demos", *needs.unlabelled])], log)
    if args.labels:
        if needs.no_camera:
            run_step("upgrade", ["render", "--data", str(data), "--cameras", args.camera, "--image-size", str(args.image_size)], log)
        folder = out / "instructor"
        fit_instructor(args, data, folder, log)
        instructor = str(folder.resolve())
    else:
        instructor = str(plan.instructor)
    exp = atomic_write_bytes(out / "upgrade_experiment.yaml", yaml.safe_dump(
        experiment_config(args, plan, data.resolve(), instructor, out.resolve()), sort_keys=False).encode())
    run_step("upgrade", ["experiment", "--config", str(exp)], log)

    print_steps("upgrade", log, t_start)
    print(f"results: {out / 'experiments' / 'upgrade'}/results.{{json,md,png}}; the experiment: {exp}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
