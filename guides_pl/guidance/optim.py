"""Optimizers of the fine-tune arms (`GuidanceFinetune.configure_optimizers`).

* `optimizer: finetune` (GUIDES, `control_frozen`): AdamW with the fine-tune's own `lr`,
  `weight_decay`, `betas`, no LR schedule; ψ_η gets its own group (`aem_lr`, `aem_weight_decay`).
* `optimizer: base` (the seed's `control`): the base run's AdamW settings and LR schedule,
  continued where the base stopped — the seed's control "continues training" a base of E epochs
  for E_η more. A per-epoch `multistep` schedule keeps its absolute milestones (those the base
  passed already decayed the rate); a per-step diffusers schedule (`cosine`, `linear`, ...) is the
  one a base run of E + E_η epochs would have had, entered at the base's last step (the seed
  branches at epoch 900 of a 1000-epoch run). `constant` / None stays constant.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import nn

from guides_pl.policies.module import ADAMW_DEFAULTS, adamw, linear_epochs_factor


def finetune_optimizer(module: Any) -> Any:
    """`GuidanceFinetune.configure_optimizers`: its `optimizer` arm over D's trainable parameters
    (those with requires_grad: every policy parameter with `trainable="all"`) and ψ_η's."""
    hp = module.hparams
    decoder = [p for p in module.policy.parameters() if p.requires_grad]
    aem = list(module.aem.parameters()) if module.aem is not None else []
    if hp["optimizer"] == "base":
        base = module.base
        base_steps = int(base.metadata.get("global_step") or 0)
        # FollowGuidanceSchedule sets max_epochs only after this: count E_η's steps ourselves.
        n = module.steps_per_epoch()
        run_steps = module.schedule.epochs * n if n else int(module.trainer.estimated_stepping_batches)
        return base_optimizer(decoder + aem, base.hparams, int(base.epochs_trained or 0), base_steps, run_steps)
    groups = param_groups(decoder, aem, hp["lr"], hp["weight_decay"], hp["aem_lr"], hp["aem_weight_decay"])
    return adamw(groups, hp["lr"], hp["weight_decay"], hp["betas"])


def param_groups(decoder: Sequence[nn.Parameter], aem: Sequence[nn.Parameter] | None, lr: float,
                 weight_decay: float, aem_lr: float | None = None,
                 aem_weight_decay: float | None = None) -> list[dict[str, Any]]:
    """AdamW groups: D (or every trainable policy parameter) and, when present, ψ_η."""
    groups = [{"params": list(decoder), "lr": lr, "weight_decay": weight_decay}]
    if aem:
        groups.append({"params": list(aem), "lr": aem_lr if aem_lr is not None else lr,
                       "weight_decay": aem_weight_decay if aem_weight_decay is not None else weight_decay})
    return groups


def _lambda_of(name: str, warmup: int, total: int) -> Any:
    """The multiplier function of diffusers' schedule `name` over `total` steps (built on a
    throw-away optimizer: building it on the real one would overwrite its learning rates)."""
    from diffusers.optimization import get_scheduler

    dummy = torch.optim.SGD([nn.Parameter(torch.zeros(1))], lr=1.0)
    return get_scheduler(name, dummy, num_warmup_steps=warmup, num_training_steps=total).lr_lambdas[0]


def base_optimizer(params: Sequence[nn.Parameter], base_hparams: Mapping[str, Any], base_epochs: int,
                   base_steps: int, run_steps: int) -> Any:
    """AdamW + LR schedule of the base run, continued after its `base_epochs` / `base_steps`.

    Args:
        base_hparams: the base module's hyper-parameters (`optimizer`, `lr`, `weight_decay`,
            `betas`, `lr_scheduler`, `lr_warmup_steps`, `lr_milestones`, `lr_decay_factor`; a
            robomimic import's are its run's); missing ones take `BasePolicyModule`'s defaults.
        base_epochs, base_steps: where the base run stopped (epochs_trained, global_step).
        run_steps: gradient steps of this fine-tune.

    Returns:
        what Lightning's `configure_optimizers` returns.
    """
    hp = {**ADAMW_DEFAULTS, **base_hparams}
    lr = float(hp["lr"])
    opt = adamw(list(params), lr, float(hp["weight_decay"]), hp["betas"], kind=str(hp.get("optimizer", "adamw")))
    name = hp.get("lr_scheduler")
    if name is None or name == "constant":
        return opt
    if name == "linear_epochs":  # robomimic's per-epoch linear decay, entered at the base's epoch
        decay, milestones = float(hp.get("lr_decay_factor", 0.1)), list(hp.get("lr_milestones") or ())
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda e: linear_epochs_factor(e + base_epochs, decay, milestones))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
    if name == "multistep":
        gamma = float(hp.get("lr_decay_factor", 0.1))
        milestones = [int(m) for m in hp.get("lr_milestones") or ()]
        for group in opt.param_groups:
            group["lr"] = lr * gamma ** sum(m <= base_epochs for m in milestones)
        sched = torch.optim.lr_scheduler.MultiStepLR(opt, [m - base_epochs for m in milestones if m > base_epochs],
                                                     gamma=gamma)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
    f = _lambda_of(str(name), int(hp.get("lr_warmup_steps", 0)), base_steps + run_steps)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: f(step + base_steps))
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
