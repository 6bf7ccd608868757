"""`guides-pl quickstart`: the README's main job on the embedded default.

collect (scripted expert, robosuite) → label (kinematic δM^t labels) → fit the base BC-Transformer
→ fit the tiny Instructor → `experiment` (base, control, GUIDES from the same base checkpoint,
rolled out on the same seeds) → printed table + PNG.

Every step is the public `guides-pl` command a user would type; they are printed before they
run, so the quickstart doubles as a tutorial. A step whose output already exists is skipped, so
an interrupted quickstart resumes where it stopped (`--force` redoes everything).
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import yaml

from guides_pl.atomic import atomic_write_bytes
from guides_pl.shipped import shipped_dir

# the shipped configs: package data of an installed wheel, or a checkout's top-level configs/
CONFIGS = shipped_dir("configs") or Path("configs")


# --- the recipe's steps: public commands, each in its own process (a MuJoCo EGL context left
# current by an in-process collection makes a later `import torch` segfault, stack-facts.md);
# `guides-pl upgrade` runs its steps the same way
StepLog = list[tuple[str, float]]


def run_step(recipe: str, cmd: list[str], log: StepLog) -> None:
    """Run `guides-pl <cmd>` (printed first); a failed step ends the recipe with its exit code."""
    print(f"\n$ guides-pl {shlex.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    rc = subprocess.call([sys.executable, "-m", "guides_pl.cli", *cmd])
    log.append((cmd[0], time.perf_counter() - t0))
    if rc != 0:
        raise SystemExit(f"guides-pl {recipe}: step `guides-pl {cmd[0]}` failed with exit code {rc}")


def print_steps(recipe: str, log: StepLog, t_start: float) -> None:
    """The wall clock of every step and of the whole recipe."""
    print(f"\n{recipe} steps (wall clock):")
    for name, secs in log:
        print(f"  {name:<12}{secs:8.1f} s")
    print(f"  {'total':<12}{time.perf_counter() - t_start:8.1f} s")


#: the GUIDES fine-tune settings the quickstart takes from configs/guidance/guides_bc_transformer_cpu.yaml
RECIPE_KEYS = ("inject_at", "aem_lr", "aem_weight_decay")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl quickstart", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/quickstart", help="folder for data, checkpoints and results")
    p.add_argument("--task", default="Lift", help="robosuite task with a scripted expert")
    p.add_argument("--demos", type=int, default=20, help="demos to collect")
    p.add_argument("--base-epochs", type=int, default=8,
                   help="E: base-policy epochs (robomimic epochs of 100 steps); small so the base lands mid-range")
    p.add_argument("--instructor-epochs", type=int, default=4)
    p.add_argument("--episodes", type=int, default=20, help="rollouts per arm (same seeds for every arm)")
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--workers", type=int, default=2, help="rollout / collection worker processes")
    p.add_argument("--image-size", type=int, default=32, help="Instructor camera size")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="redo steps whose outputs exist")
    return p


def _write_yaml(path: Path, doc: dict) -> Path:
    return atomic_write_bytes(path, yaml.safe_dump(doc, sort_keys=False).encode())


def _trainer_config(out: Path, base_dir: Path) -> Path:
    """The shipped CPU trainer with its checkpoints and logs under the quickstart folder."""
    cfg = yaml.safe_load((CONFIGS / "trainer" / "cpu.yaml").read_text())
    trainer = cfg["trainer"]
    trainer["default_root_dir"] = str(base_dir)
    trainer["logger"]["init_args"]["save_dir"] = str(out / "logs")
    for cb in trainer["callbacks"]:
        if cb["class_path"].endswith("ModelCheckpoint"):
            cb["init_args"]["dirpath"] = str(base_dir / "checkpoints")
    return _write_yaml(out / "quickstart_trainer.yaml", cfg)


def _experiment_config(args: argparse.Namespace, out: Path, data: Path, base_ckpt: Path, instructor: Path) -> Path:
    """The shipped Lift experiment, scaled to the quickstart and pointed at its files."""
    cfg = yaml.safe_load((CONFIGS / "experiments" / "lift_guides_vs_control.yaml").read_text())
    cfg["name"] = "quickstart"
    cfg["base_ckpt"] = str(base_ckpt)
    cfg["output_dir"] = str(out / "experiments")
    cfg["data"]["init_args"]["paths"] = str(data)
    cfg["rollout"].update(n_episodes=args.episodes, horizon=args.horizon, n_workers=args.workers)
    cfg["rollout_policy"]["instructor"]["checkpoint"] = str(instructor)
    cfg["rollout_policy"]["image_size"] = args.image_size
    cfg["seeds"] = [args.seed]
    cfg["arms"] = [a for a in cfg["arms"] if a["name"] in ("base", "control", "guides")]
    # GUIDES with the headline's recipe, read from the shipped guidance config (where g enters,
    # psi's rate): one recipe for the README's job, the Lift headline and `fit`
    recipe = yaml.safe_load((CONFIGS / "guidance" / "guides_bc_transformer_cpu.yaml").read_text())["model"]["init_args"]
    for arm in cfg["arms"]:
        if arm["name"] == "guides":
            arm["finetune"] = {**arm.get("finetune", {}), **{k: recipe[k] for k in RECIPE_KEYS}}
            arm["description"] = (f"GUIDES (the shipped recipe: frozen phi, g at {recipe['inject_at'] or 'the transformer output'}, "
                                  f"psi lr {recipe['aem_lr'] or 'as D'})")
    return _write_yaml(out / "quickstart_experiment.yaml", cfg)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("WANDB_MODE", "offline")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / f"{args.task.lower()}.hdf5"
    base_dir = out / "base"
    base_ckpt = base_dir / "checkpoints" / "last.ckpt"
    instructor = out / "instructor"
    log: StepLog = []
    t_start = time.perf_counter()

    if args.force or not data.exists():
        run_step("quickstart", ["collect", "--task", args.task, "--episodes", str(args.demos), "--out", str(data),
              "--cameras", "agentview", "--image-size", str(args.image_size), "--seed", str(args.seed),
              "--workers", str(args.workers)], log)
        run_step("quickstart", ["label", "--data", str(data), "--labeler", "kinematic"], log)
    if args.force or not base_ckpt.exists():
        run_step("quickstart", ["fit", "--config", str(CONFIGS / "data" / "lift_lowdim.yaml"),
              "--config", str(CONFIGS / "policy" / "bc_transformer_cpu.yaml"),
              "--config", str(_trainer_config(out, base_dir)),
              f"--data.init_args.paths={data}", f"--trainer.max_epochs={args.base_epochs}",
              f"--seed_everything={args.seed}"], log)
    if args.force or not (instructor / "guides_pl_instructor.json").exists():
        run_step("quickstart", ["fit", "--config", str(CONFIGS / "instructor" / "tiny_lift.yaml"),
              f"--data.init_args.data_path={data}", f"--model.init_args.save_dir={instructor}",
              f"--trainer.max_epochs={args.instructor_epochs}", f"--trainer.default_root_dir={instructor}"], log)
    exp_cfg = _experiment_config(args, out, data, base_ckpt, instructor)
    run_step("quickstart", ["experiment", "--config", str(exp_cfg)], log)

    print_steps("quickstart", log, t_start)
    print(f"results: {out / 'experiments' / 'quickstart'}/results.{{json,md,png}}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
