"""Guidance leverage: how much a GUIDES checkpoint's *action* moves when its instruction changes.

For a set of states (validation windows; rollout states), the fine-tuned policy acts with g from

* the true instruction (validation: the window's stored label; rollout: the expert oracle's
  label at that state, `guides_pl.guidance.oracle`),
* a shuffled instruction (the true instructions permuted across the states: real text, wrong
  state), and
* g = 0 (no guidance: the base seam `decode(encode(obs))` with the fine-tuned decoder),

with the same torch seed for every variant (the BC-Transformer samples its GMM, the Diffusion
Policy its noise), and reports mean |Δaction| against the true-instruction action: translation
(action dims 0-2) and rotation (3-5) norms, next to the mean |a| of the true action, and the
fraction of gripper sign flips (dim 6). On validation windows it also reports the policy's
validation loss (NLL for the BC-Transformer, noise MSE for the Diffusion Policy) per variant, on
all windows and on the windows whose label changes within the window (phase boundaries: where an
instruction should matter most).

`guidance_leverage(ckpt, data, rollouts=N)` is the entry point (the experiment report's per-arm
numbers, `benchmarks/guidance_leverage.py`); `format_leverage` prints its result as markdown.
`cached_guidance_leverage` keeps a result in a JSON file keyed by what it was computed from (the
checkpoint's and data files' sha256 and the options), never by path: an arm retrained in place
(another learning rate, the same `final.ckpt` path) is measured again.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

VARIANTS = ("true", "shuffled", "zero")


def _act(module: Any, obs: dict[str, Tensor], g: Tensor | None, seed: int) -> np.ndarray:
    """First action (B, A) of `policy.act` on windows obs {key: (B, T, ...)}, torch seed fixed."""
    policy = module.policy
    t_o = int(getattr(policy, "obs_horizon", 1))
    hist = {k: v[:, :t_o] for k, v in obs.items()}  # the window's history frames, up to the current step
    torch.manual_seed(seed)
    with torch.no_grad():
        return policy.act(hist, guidance=g)[:, 0].detach().cpu().numpy().astype(np.float64)


def _variant_guidance(module: Any, tasks: Sequence[str], instructions: Sequence[str], perm: np.ndarray) -> dict[str, Tensor | None]:
    shuffled = [instructions[i] for i in perm]
    with torch.no_grad():
        return {"true": module.guidance_for(list(tasks), list(instructions)),
                "shuffled": module.guidance_for(list(tasks), shuffled), "zero": None}


def _summarize(actions: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """{n, action_norm, shuffled / zero: {translation, rotation (+ _rel), gripper_flips}} from
    per-state actions {variant: (N, A)}."""
    a = actions["true"]
    n = int(a.shape[0])
    out: dict[str, Any] = {"n": n}
    if n == 0:
        return out
    norm_t = float(np.linalg.norm(a[:, :3], axis=1).mean())
    norm_r = float(np.linalg.norm(a[:, 3:6], axis=1).mean()) if a.shape[1] >= 6 else float("nan")
    out["action_norm"] = {"translation": norm_t, "rotation": norm_r}
    for v in ("shuffled", "zero"):
        d = actions[v] - a
        dt = float(np.linalg.norm(d[:, :3], axis=1).mean())
        dr = float(np.linalg.norm(d[:, 3:6], axis=1).mean()) if a.shape[1] >= 6 else float("nan")
        flips = float(np.mean(np.sign(actions[v][:, -1]) != np.sign(a[:, -1]))) if a.shape[1] >= 7 else float("nan")
        out[v] = {"translation": dt, "translation_rel": dt / norm_t if norm_t > 0 else float("nan"),
                  "rotation": dr, "rotation_rel": dr / norm_r if norm_r > 0 else float("nan"), "gripper_flips": flips}
    return out


def _subset(batch: dict[str, Any], idx: np.ndarray) -> dict[str, Any]:
    t = torch.as_tensor(idx, dtype=torch.long)
    out: dict[str, Any] = {}
    for k, v in batch.items():
        if k == "obs":
            out[k] = {kk: vv[t] for kk, vv in v.items()}
        elif isinstance(v, Tensor):
            out[k] = v[t]
        elif isinstance(v, list):
            out[k] = [v[i] for i in idx]
        else:
            out[k] = v
    return out


def validation_leverage(module: Any, dataset: Any, field: str, max_windows: int = 2000, batch_size: int = 100,
                        seed: int = 0) -> dict[str, Any]:
    """Leverage and validation loss per variant on the windows of `dataset` (a labelled
    `WindowDataset`), all of them and those whose label changes within the window.

    Returns {"all": summary, "changed": summary}, each summary with "loss": {variant: mean}."""
    from guides_pl.data.dataset import collate_windows

    labels = getattr(dataset.store, field, None)
    if labels is None:
        raise ValueError(f"the dataset has no per-step labels 'instructions/{field}' (run `guides-pl label`)")
    rng = np.random.default_rng(seed)
    n = min(len(dataset), max_windows)
    order = np.sort(rng.choice(len(dataset), size=n, replace=False)) if n < len(dataset) else np.arange(n)
    acts: dict[str, dict[str, list[np.ndarray]]] = {s: {v: [] for v in VARIANTS} for s in ("all", "changed")}
    losses: dict[str, dict[str, list[tuple[float, int]]]] = {s: {v: [] for v in VARIANTS} for s in ("all", "changed")}
    for b, start in enumerate(range(0, n, batch_size)):
        idx = order[start:start + batch_size]
        frames = dataset.frames[idx][:, :dataset.frame_stack]  # history up to the current step
        current = labels[frames[:, -1]]
        changed = np.nonzero((labels[frames] != current[:, None]).any(axis=1))[0]
        batch = collate_windows(dataset.__getitems__(idx))
        gs = _variant_guidance(module, batch["task"], batch[field], rng.permutation(len(idx)))
        for v, g in gs.items():
            a = _act(module, batch["obs"], g, seed + b)
            acts["all"][v].append(a)
            acts["changed"][v].append(a[changed])
            with torch.no_grad():
                torch.manual_seed(seed + b)
                losses["all"][v].append((float(module.policy.compute_loss(batch, guidance=g)["loss"]), len(idx)))
                if len(changed):
                    sub = _subset(batch, changed)
                    g_sub = None if g is None else g[torch.as_tensor(changed, dtype=torch.long)]
                    torch.manual_seed(seed + b)
                    losses["changed"][v].append((float(module.policy.compute_loss(sub, guidance=g_sub)["loss"]),
                                                 len(changed)))
    out = {}
    for scope in ("all", "changed"):
        summary = _summarize({v: np.concatenate(acts[scope][v]) if acts[scope][v] else np.zeros((0, 7))
                              for v in VARIANTS})
        summary["loss"] = {v: (sum(x * k for x, k in losses[scope][v]) / sum(k for _, k in losses[scope][v]))
                           if losses[scope][v] else float("nan") for v in VARIANTS}
        out[scope] = summary
    return out


def rollout_states(ckpt: str, n_episodes: int, horizon: int = 200, seed: int = 1000,
                   device: str = "cpu") -> tuple[Any, list[dict[str, Tensor]], list[str], list[str]]:
    """Roll the GUIDES checkpoint out, steered by the expert oracle, in-process; returns (module,
    per-planning-step obs windows {key: (1, T_o, ...)}, the oracle's instruction at each, tasks)."""
    from guides_pl.envs.factory import make_env
    from guides_pl.guidance.rollout_policy import from_spec

    policy = from_spec(ckpt, source="expert_oracle", device=device)
    env_args = policy.model.metadata.get("env_args")
    if not env_args:
        raise ValueError(f"{ckpt}: no env_args in the checkpoint metadata: cannot roll it out")
    states: list[dict[str, Tensor]] = []
    instructions: list[str] = []
    plan = policy.stepper.plan

    def capture(window: dict[str, Tensor], guidance: Tensor | None = None) -> None:
        # each planning step's window, with the instruction the gate/source just gave
        states.append({k: v.detach().clone() for k, v in window.items()})
        instructions.append(str(policy.instruction))
        plan(window, guidance=guidance)

    policy.stepper.plan = capture  # type: ignore[method-assign]
    env = make_env(env_args, camera=list(policy.cameras), image_size=policy.image_size)
    try:
        policy.bind_env(env)
        for i in range(n_episodes):
            torch.manual_seed(seed + i)
            obs = env.reset(seed=seed + i)
            policy.reset()
            for _ in range(horizon):
                obs, _, _, info = env.step(policy(obs))
                if info.get("success"):
                    break
    finally:
        env.close()
    return policy.model, states, instructions, [policy.task] * len(states)


def states_leverage(module: Any, states: list[dict[str, Tensor]], instructions: list[str], tasks: list[str],
                    seed: int = 0, batch_size: int = 100) -> dict[str, Any]:
    """Leverage summary on given observation windows with their true instructions."""
    rng = np.random.default_rng(seed)
    acts: dict[str, list[np.ndarray]] = {v: [] for v in VARIANTS}
    for b, start in enumerate(range(0, len(states), batch_size)):
        chunk = states[start:start + batch_size]
        obs = {k: torch.cat([s[k] for s in chunk]) for k in chunk[0]}
        gs = _variant_guidance(module, tasks[start:start + batch_size], instructions[start:start + batch_size],
                               rng.permutation(len(chunk)))
        for v, g in gs.items():
            acts[v].append(_act(module, obs, g, seed + b))
    return _summarize({v: np.concatenate(x) if x else np.zeros((0, 7)) for v, x in acts.items()})


def guidance_leverage(ckpt: str, data: str | Sequence[str], rollouts: int = 0, horizon: int = 200,
                      max_windows: int = 2000, seed: int = 0, rollout_seed: int = 1000,
                      device: str = "cpu") -> dict[str, Any]:
    """The leverage numbers of one GUIDES checkpoint.

    Args:
        ckpt: a `GuidanceFinetune` checkpoint with an AEM (a control arm has no g to swap).
        data: the labelled HDF5(s) it was fine-tuned on (its validation split is used).
        rollouts: episodes rolled out (steered by the expert oracle) for the rollout-state numbers; 0: none.
        horizon, rollout_seed: those episodes' step limit and first seed.
        max_windows: validation windows used at most (a seeded sample).

    Returns:
        {"ckpt", "validation": {"all": S, "changed": S}, "rollout": S (with rollouts > 0)}, where S
        = {"n", "action_norm": {translation, rotation}, "shuffled" / "zero": {translation,
        translation_rel, rotation, rotation_rel, gripper_flips}} and validation S also has
        "loss": {true, shuffled, zero}.
    """
    from guides_pl.data import RobomimicDataModule
    from guides_pl.guidance.loading import load_guidance_module

    module = load_guidance_module(ckpt, map_location=device).eval()
    if module.aem is None:
        raise ValueError(f"{ckpt}: a control-arm checkpoint (no AEM): there is no instruction to swap")
    field = module.hparams["instruction_field"]
    policy = module.policy
    # the windows the policy trained on: BC-T frame_stack = context, seq 1; DP obs_horizon, horizon - obs_horizon + 1
    seq_length = int(getattr(getattr(policy, "config", None), "seq_length", 1))
    obs_keys = list((module.base.metadata.get("shape_meta") or {}).get("obs") or [])
    dm = RobomimicDataModule(paths=[data] if isinstance(data, str) else list(data), obs_keys=obs_keys or None,
                             frame_stack=int(getattr(policy, "obs_horizon", 1)), seq_length=seq_length,
                             batch_size=100, with_instructions=True, seed=seed)
    dm.setup("fit")
    dataset = dm.val_dataset if dm.val_dataset is not None and len(dm.val_dataset) else dm.train_dataset
    out: dict[str, Any] = {"ckpt": str(ckpt), "field": field,
                           "split": "valid" if dataset is dm.val_dataset else "train (no validation demos)",
                           "validation": validation_leverage(module, dataset, field, max_windows=max_windows, seed=seed)}
    if rollouts > 0:
        _, states, instructions, tasks = rollout_states(ckpt, rollouts, horizon=horizon, seed=rollout_seed, device=device)
        out["rollout"] = states_leverage(module, states, instructions, tasks, seed=seed)
    return out


LEVERAGE_DIGEST_KEY = "inputs_digest"


def leverage_inputs(ckpt: str, data: str | Sequence[str], **options: Any) -> dict[str, Any]:
    """What a leverage result is computed from: the checkpoint's and data files' sha256 (content,
    not path) and the options of `guidance_leverage`."""
    from guides_pl.zoo.download import sha256_of

    paths = [data] if isinstance(data, str) else list(data)
    return {"ckpt_sha256": sha256_of(Path(ckpt)), "data_sha256": [sha256_of(Path(p)) for p in paths],
            "options": {k: options[k] for k in sorted(options)}}


def cached_guidance_leverage(cache: str | Path, ckpt: str, data: str | Sequence[str], **options: Any) -> dict[str, Any]:
    """`guidance_leverage(ckpt, data, **options)`, reused from the JSON file `cache` only when it
    was computed from the same content (:func:`leverage_inputs`); else computed and written there
    (atomically) with its `inputs` and `inputs_digest`."""
    from guides_pl.atomic import atomic_write_bytes

    cache = Path(cache)
    inputs = leverage_inputs(ckpt, data, **options)
    digest = hashlib.sha256(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()
    if cache.is_file():
        try:
            cached = json.loads(cache.read_text())
        except (OSError, ValueError):
            cached = None
        if isinstance(cached, dict) and cached.get(LEVERAGE_DIGEST_KEY) == digest:
            return cached
    result = {**guidance_leverage(str(ckpt), data, **options), "inputs": inputs, LEVERAGE_DIGEST_KEY: digest}
    atomic_write_bytes(cache, json.dumps(result, indent=2).encode())
    return result


def format_leverage(result: Mapping[str, Any]) -> str:
    """Markdown tables of a `guidance_leverage` result."""
    lines = [f"{result['ckpt']} ({result['field']}; {result.get('split', 'valid')} windows)", "",
             "| states | n | ‖a‖ transl. | ‖a‖ rot. | ‖Δa‖ transl. shuffled | ‖Δa‖ transl. g=0 | ‖Δa‖ rot. shuffled "
             "| ‖Δa‖ rot. g=0 | gripper flips shuffled | gripper flips g=0 |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    scopes = [("validation, all", result["validation"]["all"]), ("validation, label changes", result["validation"]["changed"])]
    if "rollout" in result:
        scopes.append(("rollout states", result["rollout"]))
    for name, s in scopes:
        if not s.get("n"):
            lines.append(f"| {name} | 0 | | | | | | | | |")
            continue
        sh, z, a = s["shuffled"], s["zero"], s["action_norm"]
        lines.append(f"| {name} | {s['n']} | {a['translation']:.4f} | {a['rotation']:.4f} "
                     f"| {sh['translation']:.4f} ({100 * sh['translation_rel']:.1f}%) | {z['translation']:.4f} "
                     f"({100 * z['translation_rel']:.1f}%) | {sh['rotation']:.4f} | {z['rotation']:.4f} "
                     f"| {100 * sh['gripper_flips']:.1f}% | {100 * z['gripper_flips']:.1f}% |")
    lines += ["", "| validation loss | true | shuffled | g = 0 |", "|---|---|---|---|"]
    for name, key in (("all windows", "all"), ("label changes", "changed")):
        loss = result["validation"][key].get("loss", {})
        lines.append(f"| {name} | {loss.get('true', float('nan')):.4f} | {loss.get('shuffled', float('nan')):.4f} "
                     f"| {loss.get('zero', float('nan')):.4f} |")
    return "\n".join(lines)
