"""How much a GUIDES checkpoint's predictions depend on its instruction (a diagnostic, not a speed test).

On the validation demos of the experiment's data, the policy's own loss (NLL for the
BC-Transformer, noise MSE for the Diffusion Policy) is computed with g from

* the true labels (what the fine-tune trained on),
* the labels shuffled across the batch (a real instruction, but for another state),
* one fixed label for every step (the most common one), and
* g = 0 (the base policy's decoder input with the fine-tuned decoder).

If the loss with shuffled labels is no worse than with the true ones, the decoder ignores g and
the GUIDES arm can only match the control arm. `|g| / |phi(x)|` says how large the guidance
is next to the latent it is added to. Same batches and seeds for every variant.

    python benchmarks/guidance_use.py --ckpt runs/experiments/lift_guides_vs_control/guides/seed_0/final.ckpt \
        --data data/lift_img.hdf5 [--frame-stack 10 --seq-length 1] [--batches 20]
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, help="GuidanceFinetune checkpoint (guidance: aem)")
    p.add_argument("--data", required=True, nargs="+", help="labeled HDF5 the arm was trained on")
    p.add_argument("--obs-keys", nargs="+", default=["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"])
    p.add_argument("--frame-stack", type=int, default=10)
    p.add_argument("--seq-length", type=int, default=1)
    p.add_argument("--batches", type=int, default=20, help="validation batches of 100 windows")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    import torch

    from guides_pl.data import RobomimicDataModule
    from guides_pl.guidance.loading import load_guidance_module

    module = load_guidance_module(args.ckpt).eval()
    if module.aem is None:
        print(f"{args.ckpt}: a control-arm checkpoint (no AEM); nothing to measure", file=sys.stderr)
        return 2
    field = module.hparams["instruction_field"]
    dm = RobomimicDataModule(paths=args.data, obs_keys=args.obs_keys, frame_stack=args.frame_stack,
                             seq_length=args.seq_length, batch_size=100, with_instructions=True, seed=args.seed)
    dm.setup("fit")
    loader = dm.val_dataloader()
    losses: dict[str, list[float]] = collections.defaultdict(list)
    ratios: list[float] = []
    rng = random.Random(args.seed)
    counts = collections.Counter()
    for batch in loader:
        counts.update(batch[field])
    common = counts.most_common(1)[0][0]
    with torch.no_grad():
        for i, batch in enumerate(loader):
            if i >= args.batches:
                break
            labels = list(batch[field])
            shuffled = labels[:]
            rng.shuffle(shuffled)
            variants = {"true labels": labels, "shuffled labels": shuffled, f"fixed: {common!r}": [common] * len(labels)}
            for name, instr in variants.items():
                g = module.guidance_for(batch["task"], instr)
                torch.manual_seed(args.seed + i)  # the diffusion loss samples noise: same draws per variant
                losses[name].append(float(module.policy.compute_loss(batch, guidance=g)["loss"]))
                if name == "true labels":
                    z = module.policy.encode(batch["obs"])  # (B, T, D): the latent g is added to
                    z_last = z[:, -1] if z.dim() == 3 else z
                    ratios.append(float(g.norm(dim=-1).mean() / z_last.norm(dim=-1).mean()))
            torch.manual_seed(args.seed + i)
            losses["g = 0"].append(float(module.policy.compute_loss(batch, guidance=None)["loss"]))
    n = len(losses["true labels"])
    print(f"{args.ckpt}: {n} validation batches of {args.data}")
    print("| guidance | mean loss | vs true labels |\n|---|---|---|")
    ref = sum(losses["true labels"]) / n
    for name, xs in losses.items():
        m = sum(xs) / len(xs)
        print(f"| {name} | {m:.4f} | {m - ref:+.4f} |")
    if ratios:
        print(f"\n|g| / |phi(x)| (last frame): {sum(ratios) / len(ratios):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
