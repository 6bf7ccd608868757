"""One GUIDES fine-tune variant, trained and probed (issue #17 items 2 and 6; a diagnostic, not a speed test).

Fine-tunes `--base` on `--data` (BC-Transformer, low-dim Lift keys, frame_stack 10, batch 100, d_aem 8,
lr 1e-4, weight decay 0.01, min_epochs 5: the shipped CPU experiment settings) with the extra
`GuidanceFinetune` arguments of `--kw` (JSON: `{"inject_at": "tokens"}`, `{"aem_lr": 1e-3,
"aem_weight_decay": 0}`, ...), then on the validation windows prints, as one JSON line:

* `nll`: the policy's validation loss with g from the true label, a shuffled label, and g = 0;
* `dtrans_*_rel`: mean |Δ translation| of the most likely GMM component's mean when the true
  instruction is shuffled / replaced by g = 0, over the mean |translation|; `grip_flip_shuffled`;
* `g_phi_ratio_per_epoch`: the `guidance/g_phi_ratio` metric (|g| / |φ(x)| at each epoch's end).

    python benchmarks/finetune_arms.py --data data/lift.hdf5 --base model_zoo/files/lift-bct-base.ckpt \
        --name tokens --kw '{"inject_at": "tokens"}' --out /tmp/finetune_arms
"""

import argparse
import csv
import json
import time
from pathlib import Path

import lightning.pytorch as pl
import torch
from lightning.pytorch.loggers import CSVLogger

from guides_pl.data import RobomimicDataModule
from guides_pl.guidance.finetune import GuidanceFinetune

ap = argparse.ArgumentParser()
ap.add_argument("--data", required=True)
ap.add_argument("--base", required=True)
ap.add_argument("--name", required=True)
ap.add_argument("--kw", default="{}")
ap.add_argument("--out", default="/tmp/finetune_arms")
args = ap.parse_args()
torch.set_num_threads(1)
DATA, BASE, name, kw = args.data, args.base, args.name, json.loads(args.kw)
out = Path(args.out) / name
pl.seed_everything(0, workers=True)


def _tr(x: torch.Tensor) -> torch.Tensor:
    return x[:, :3]


def dm() -> RobomimicDataModule:
    return RobomimicDataModule(DATA, obs_keys=["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"],
                               frame_stack=10, seq_length=1, batch_size=100, with_instructions=True)


module = GuidanceFinetune(BASE, aem={"d_aem": 8, "n_heads": 2}, lr=1e-4, weight_decay=0.01, min_epochs=5,
                          eta_budget=None, **kw)
t = pl.Trainer(accelerator="cpu", devices=1, max_epochs=module.schedule.epochs, enable_checkpointing=False,
               enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0, log_every_n_steps=50,
               logger=CSVLogger(str(out), name="logs", version=0))
t0 = time.perf_counter()
d = dm()
t.fit(module, d)
train_s = time.perf_counter() - t0
module.eval()
# leverage on validation windows: true / shuffled / zero g
d.setup("validate")
batches = list(d.val_dataloader())
res = {"true": [], "shuffled": [], "zero": []}
acts = {k: [] for k in res}
gen = torch.Generator().manual_seed(0)
with torch.no_grad():
    for b in batches:
        g_true = module.guidance_for(b["task"], b["next_action"])
        perm = torch.randperm(len(b["next_action"]), generator=gen)
        g_shuf = module.guidance_for(b["task"], [b["next_action"][i] for i in perm])
        h = module.policy.obs_horizon
        obs = {k: v[:, :h] for k, v in b["obs"].items()}
        for k, g in (("true", g_true), ("shuffled", g_shuf), ("zero", torch.zeros_like(g_true))):
            res[k].append(float(module.policy.compute_loss(b, guidance=g)["loss"]) * len(b["task"]))
            # GMM mode-ish action: mean of the most likely component
            lat = module.policy.encode(obs)
            dist = module.policy.decode(lat + g.unsqueeze(1), low_noise=True)
            comp = dist.mixture_distribution.logits.argmax(-1)[:, -1]
            means = dist.component_distribution.base_dist.loc[:, -1]
            a = means[torch.arange(len(comp)), comp]
            acts[k].append(module.policy.normalizer.unnormalize_actions(a))
n = sum(len(b["task"]) for b in batches)
A = {k: torch.cat(v) for k, v in acts.items()}
mag = _tr(A["true"]).norm(dim=-1).mean()
report = {"name": name, "kw": kw, "train_s": round(train_s, 1), "val_windows": n,
          "nll": {k: sum(v) / n for k, v in res.items()},
          "dtrans_shuffled_rel": float((_tr(A["shuffled"]) - _tr(A["true"])).norm(dim=-1).mean() / mag),
          "dtrans_zero_rel": float((_tr(A["zero"]) - _tr(A["true"])).norm(dim=-1).mean() / mag),
          "grip_flip_shuffled": float(((A["shuffled"][:, -1] > 0) != (A["true"][:, -1] > 0)).float().mean()),
          "trainable": sum(p.numel() for p in module.parameters() if p.requires_grad)}
rows = list(csv.DictReader(open(out / "logs" / "version_0" / "metrics.csv")))
report["g_phi_ratio_per_epoch"] = [round(float(r["guidance/g_phi_ratio"]), 4) for r in rows if r.get("guidance/g_phi_ratio")]
print(json.dumps(report))
(out / "report.json").write_text(json.dumps(report, indent=1))
