"""Wall clock of the GUIDES fine-tune (and of the control arm) vs training the base policy.

What GUIDES costs a user who already has a base policy: the base is trained for E epochs, then
the GUIDES arm trains the decoder D and ψ_η for the PAC-scaled E_η = |η|/|θ|·E epochs (clamped
by `min_epochs`) and the control arm trains D alone for the same E_η. All three run here, in
one process, on the same labeled HDF5 and the same robomimic epoch definition
(`epoch_every_n_steps` gradient steps per epoch), each timed end to end by `Trainer.fit`:

* base: `BCTransformerModule` (CPU preset) for E epochs;
* GUIDES: `GuidanceFinetune(guidance="aem")` from that base, E_η epochs;
* control: `GuidanceFinetune(guidance="none")` from the same base, E_η epochs.

Prints epochs, gradient steps, wall seconds, ms per step, and each fine-tune's wall clock as a
fraction of the base's. The per-step ratio (GUIDES step / base step) shows what the frozen φ
saves and what the AEM and the text encoder (cached per text) cost.

    python benchmarks/finetune_cost.py --data data/lift_img.hdf5 --epochs 20 --steps-per-epoch 50
    python benchmarks/finetune_cost.py --quick        # collects and labels 4 Lift demos first
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
CPU_PRESET = dict(context_length=10, embed_dim=64, num_layers=2, num_heads=4)


def _datamodule(data: Path, batch_size: int):
    from guides_pl.data import RobomimicDataModule

    return RobomimicDataModule(str(data), obs_keys=LOW_DIM, frame_stack=CPU_PRESET["context_length"], seq_length=1,
                               batch_size=batch_size, with_instructions=True, train_filter_key=None,
                               valid_filter_key=None)


def _fit(module, data: Path, batch_size: int, max_epochs: int, root: Path) -> tuple[float, int, object]:
    import lightning.pytorch as pl

    trainer = pl.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                         num_sanity_val_steps=0, max_epochs=max_epochs, default_root_dir=str(root))
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=_datamodule(data, batch_size))
    return time.perf_counter() - t0, trainer.global_step, trainer


def labeled_demos(data: str | None, tmp: Path, n_demos: int) -> Path:
    """The labeled HDF5 to train on: `data` when it has labels, else a labeled copy / fresh demos."""
    from guides_pl.instructor.label_cli import main as label_main

    out = tmp / "labeled.hdf5"
    if data:
        shutil.copy(data, out)
    else:
        from guides_pl.envs.collect import collect

        collect(task="Lift", n_episodes=n_demos, out_path=out, seed=0, workers=1, progress=False)
    if label_main(["--data", str(out)]) != 0:
        raise SystemExit(f"labeling {out} failed")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="Lift demos (labeled or not; a labeled copy is made). Default: collect some now")
    p.add_argument("--demos", type=int, default=6, help="without --data: how many demos to collect")
    p.add_argument("--epochs", type=int, default=20, help="base epochs E")
    p.add_argument("--steps-per-epoch", type=int, default=50, help="robomimic epoch_every_n_steps")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--eta-budget", type=float, default=0.05, help="as in configs/experiments (|η| ≤ budget·|θ|)")
    p.add_argument("--min-epochs", type=int, default=5, help="clamp on E_η, as in configs/experiments")
    p.add_argument("--quick", action="store_true", help="4 demos, E = 6 epochs of 20 steps")
    p.add_argument("--json", help="write the measurements here")
    args = p.parse_args(argv)
    if args.quick:
        args.demos, args.epochs, args.steps_per_epoch, args.min_epochs = 4, 6, 20, 2

    import lightning.pytorch as pl
    import torch

    torch.set_num_threads(1)
    from guides_pl.guidance.finetune import GuidanceFinetune
    from guides_pl.policies.lightning_modules import BCTransformerModule

    tmp = Path(tempfile.mkdtemp(prefix="bench_finetune_"))
    data = labeled_demos(args.data, tmp, args.demos)
    print(f"data {args.data or f'{args.demos} fresh Lift demos'}; base E = {args.epochs} epochs x {args.steps_per_epoch} "
          f"steps, batch {args.batch_size}; load average {os.getloadavg()[0]:.1f}", flush=True)

    rows: dict[str, dict] = {}
    pl.seed_everything(0)
    base = BCTransformerModule(config=CPU_PRESET, epoch_every_n_steps=args.steps_per_epoch)
    wall, steps, trainer = _fit(base, data, args.batch_size, args.epochs, tmp)
    base_ckpt = tmp / "base.ckpt"
    trainer.save_checkpoint(str(base_ckpt))
    rows["base (BC-Transformer)"] = {"epochs": args.epochs, "steps": steps, "wall_s": wall,
                                     "trainable": sum(q.numel() for q in base.parameters() if q.requires_grad)}
    for name, guidance in (("GUIDES (D + ψ_η, φ frozen)", "aem"), ("control (D, φ frozen)", "none")):
        pl.seed_everything(0)
        module = GuidanceFinetune(str(base_ckpt), guidance=guidance, aem={"d_aem": 8, "n_heads": 2}, lr=1e-4,
                                  min_epochs=args.min_epochs, eta_budget=args.eta_budget)
        epochs = module.schedule.epochs
        wall, steps, _ = _fit(module, data, args.batch_size, epochs, tmp)
        rows[name] = {"epochs": epochs, "steps": steps, "wall_s": wall, "eta_params": module.eta_params,
                      "theta_params": module.theta_params, "schedule": module.schedule.to_dict(),
                      "trainable": sum(q.numel() for q in module.parameters() if q.requires_grad)}

    b = rows["base (BC-Transformer)"]
    print("\n| run | epochs | steps | trainable params | wall s | ms/step | step vs base | wall vs base |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        ms = 1e3 * r["wall_s"] / max(r["steps"], 1)
        ms_b = 1e3 * b["wall_s"] / max(b["steps"], 1)
        print(f"| {name} | {r['epochs']} | {r['steps']} | {r['trainable']:,} | {r['wall_s']:.1f} | {ms:.1f} "
              f"| {ms / ms_b:.2f}x | {r['wall_s'] / b['wall_s']:.2f}x |")
    g = rows["GUIDES (D + ψ_η, φ frozen)"]
    print(f"\nE_η = |η|/|θ|·E = {g['eta_params']:,}/{g['theta_params']:,} x {args.epochs} = "
          f"{g['eta_params'] / g['theta_params'] * args.epochs:.2f} -> {g['epochs']} epochs after the clamps "
          f"({g['schedule']})")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=2, default=str))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
