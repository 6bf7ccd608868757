"""Per-step `act()` time of a guided policy vs the same policy without guidance (goal: ≤ 5%).

Three variants of one BC-Transformer (random init, batch 1, the rollout's shapes), timed
interleaved in one process so machine drift hits all of them alike:

* base: `policy.act(obs)`;
* cached: `policy.act(obs, guidance=g)` with g computed once — what a rollout does while the
  similarity gate keeps the instruction (the common case);
* aem: ψ_η recomputed every step from cached text embeddings, then `act` — the cost of a step
  that changed instruction (text encoder excluded: its embeddings are cached by text).

    python benchmarks/guidance_overhead.py [--preset full|cpu] [--steps 300] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def _build(preset: str):
    import torch

    from guides_pl.guidance.finetune import GuidanceFinetune
    from guides_pl.policies.base_checkpoint import BaseCheckpoint
    from guides_pl.policies.configuration_bc_transformer import BCTransformerConfig, cpu_small
    from guides_pl.policies.lightning_modules import BCTransformerModule

    config = BCTransformerConfig() if preset == "full" else cpu_small()
    shape_meta = {"obs": {"robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2], "object": [10]},
                  "action_dim": 7}
    torch.manual_seed(0)
    module = BCTransformerModule(config=config)
    module.build(shape_meta, None, env_args={"env_name": "Lift", "type": 1, "env_kwargs": {}},
                 task_descriptions=["lift the cube"])
    base = BaseCheckpoint(module=module, metadata=module.metadata(), hparams=dict(module.hparams), epochs_trained=900)
    aem = {"d_aem": 64, "n_heads": 4} if preset == "full" else {"d_aem": 8, "n_heads": 2}
    guided = GuidanceFinetune("<in memory>", aem=aem, _base=base, eta_budget=None).eval()
    for p in guided.aem.parameters():  # trained-looking ψ (zero-init would make g = 0)
        torch.nn.init.normal_(p, std=0.02)
    obs = {k: torch.randn(1, config.context_length, *s) for k, s in shape_meta["obs"].items()}
    return guided, obs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=("full", "cpu"), default="full")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="100 steps")
    args = p.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    steps = 100 if args.quick else args.steps
    guided, obs = _build(args.preset)
    policy, enc = guided.policy, guided.text_encoder
    task, instruction = ["lift the cube"], ["Lift the cube vertically."]
    enc.precompute(task + instruction, tokens=True)
    with torch.no_grad():
        g = guided.guidance_for(task, instruction)

    def base() -> None:
        policy.act(obs)

    def cached() -> None:
        policy.act(obs, guidance=g)

    def aem() -> None:
        policy.act(obs, guidance=guided.guidance_for(task, instruction))

    variants = {"base": base, "cached": cached, "aem": aem}
    times: dict[str, list[float]] = {k: [] for k in variants}
    with torch.no_grad():
        for fn in variants.values():  # warm-up
            for _ in range(10):
                fn()
        for _ in range(steps):
            for name, fn in variants.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
    s = guided.schedule
    print(f"BC-Transformer preset {args.preset}: |theta| = {s.theta_params:,}, |eta| = {s.eta_params:,} "
          f"({100 * s.ratio:.2f}%), {steps} steps, {args.threads} thread(s), median ms/step")
    print("| variant | ms/step | overhead vs base |\n|---|---|---|")
    for k in variants:
        print(f"| {k} | {med[k]:.3f} | {100 * (med[k] / med['base'] - 1):+.1f}% |")
    ok = med["cached"] <= 1.05 * med["base"]
    print(f"cached-guidance overhead {'within' if ok else 'ABOVE'} the 5% goal")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
