"""Action-sampling latency of Diffusion Policy: DDIM (10 steps) vs DDPM (100 steps), same model.

One `policy.act()` call = encode the observation history and run the reverse diffusion chain;
both samplers run on the same weights and inputs in one process, interleaved, so machine load
affects both alike. Prints a table (median / p90 ms per call) and the DDPM/DDIM ratio (goal ≥ 8x).

    python benchmarks/diffusion_sampling.py                     # paper-size UNet, low-dim Lift shapes
    python benchmarks/diffusion_sampling.py --preset cpu --batch-size 1 --repeats 20
    python benchmarks/diffusion_sampling.py --ckpt runs/.../last.ckpt --device cuda
    python benchmarks/diffusion_sampling.py --quick             # CPU preset, 5 calls (run_all.py --quick)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

LIFT_LOW_DIM = {"robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2], "object": [10]}


def _build(args: argparse.Namespace):
    from guides_pl.policies.configuration_diffusion import DiffusionConfig
    from guides_pl.policies.modeling_diffusion import DiffusionPolicy

    if args.ckpt:
        from guides_pl.policies.checkpoint import load_policy_module

        return load_policy_module(args.ckpt).policy
    config = DiffusionConfig() if args.preset == "full" else DiffusionConfig.cpu()
    torch.manual_seed(0)
    return DiffusionPolicy(config, {"obs": LIFT_LOW_DIM, "action_dim": 7})


def _time_call(fn, device: torch.device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return (time.perf_counter() - t0) * 1e3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", choices=("full", "cpu"), default="full", help="model size when no --ckpt")
    p.add_argument("--ckpt", default=None, help="benchmark a trained DiffusionPolicyModule checkpoint instead")
    p.add_argument("--batch-size", type=int, default=1, help="environments sampled at once (1 = one rollout)")
    p.add_argument("--repeats", type=int, default=10, help="timed calls per sampler")
    p.add_argument("--warmup", type=int, default=2, help="untimed calls per sampler first")
    p.add_argument("--ddim-steps", type=int, default=10)
    p.add_argument("--ddpm-steps", type=int, default=100)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads on CPU")
    p.add_argument("--quick", action="store_true", help="CPU preset, 5 calls each (benchmarks/run_all.py --quick)")
    args = p.parse_args(argv)
    if args.quick:
        args.preset, args.repeats, args.warmup = "cpu", 5, 1
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    policy = _build(args).to(device).eval()
    shapes = {k: tuple(v) for k, v in policy.shape_meta["obs"].items() if k in policy.phi.shapes}
    g = torch.Generator().manual_seed(0)
    obs = {k: torch.rand(args.batch_size, policy.obs_horizon, *s, generator=g).to(device) for k, s in shapes.items()}
    samplers = {"DDIM": args.ddim_steps, "DDPM": args.ddpm_steps}

    def call(name: str) -> None:
        policy.act(obs, scheduler=name, num_inference_steps=samplers[name])

    for name in samplers:
        for _ in range(args.warmup):
            call(name)
    times: dict[str, list[float]] = {name: [] for name in samplers}
    for _ in range(args.repeats):  # interleaved: load drift hits both samplers alike
        for name in samplers:
            times[name].append(_time_call(lambda name=name: call(name), device))

    med = {n: statistics.median(t) for n, t in times.items()}
    p90 = {n: sorted(t)[max(0, int(round(0.9 * len(t))) - 1)] for n, t in times.items()}
    print(f"Diffusion Policy action sampling: {policy.num_parameters() / 1e6:.2f} M parameters, "
          f"UNet down_dims {policy.config.down_dims}, batch {args.batch_size}, horizon {policy.horizon}, "
          f"device {device}, threads {torch.get_num_threads()}, {args.repeats} calls each")
    print(f"{'sampler':<10}{'steps':>7}{'median ms':>12}{'p90 ms':>10}{'ms/step':>10}")
    for name, steps in samplers.items():
        print(f"{name:<10}{steps:>7}{med[name]:>12.1f}{p90[name]:>10.1f}{med[name] / steps:>10.2f}")
    ratio = med["DDPM"] / med["DDIM"]
    print(f"speed-up DDPM-{args.ddpm_steps} / DDIM-{args.ddim_steps}: {ratio:.2f}x (goal >= 8x)")
    from result_line import report

    # The peer, the reference UNet of real-stanford/diffusion_policy, is not installed
    # here: the figure compares our two samplers on our UNet.
    report(f"DP action chunk, {policy.num_parameters() / 1e6:.1f}M UNet, DDIM-{args.ddim_steps}",
           f"{med['DDIM']:.0f} ms", f"our DDPM-{args.ddpm_steps} {med['DDPM']:.0f} ms", med["DDIM"] / med["DDPM"],
           "<= 0.125x (DDIM/DDPM)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
