"""Action-sampling latency of Diffusion Policy: ours vs the reference UNet, and DDIM-10 vs DDPM-100.

Two figures, each from calls interleaved in one process so that machine load hits both sides alike:

1. Peer (issue #21): one DDIM-10 action chunk, i.e. 10 UNet forwards + diffusers' DDIMScheduler
   steps from a given conditioning and initial noise. Ours: `DiffusionPolicy.sample_actions`.
   Peer: LeRobot's port of real-stanford/diffusion_policy's ConditionalUnet1D
   (`DiffusionConditionalUnet1d`) driven by LeRobot's own `DiffusionModel.conditional_sample`,
   built with our UNet's sizes (down_dims, kernel size, n_groups, step-embed dim, global cond dim,
   horizon, action dim) and noise schedule. Our weights are copied into it name by name (the
   layouts map one-to-one) and the two chunks are checked to agree before timing, so the same
   function is timed. How LeRobot is loaded without its dependencies (and the two pip commands
   that set it up in /tmp/lrpeer) is in `benchmarks/lerobot_peer.py`: it is imported when
   possible, else its UNet classes and `conditional_sample` are executed verbatim from the
   installed `modeling_diffusion.py`. Without LeRobot the benchmark says why and skips this figure.
   Ratio ours/peer, goal <= 1.0x.
2. One `policy.act()` call (encode the observation history + the reverse chain), DDIM-10 vs
   DDPM-100 on the same weights and inputs. Ratio DDIM/DDPM, goal <= 0.125x.

    python benchmarks/diffusion_sampling.py --peer-path /tmp/lrpeer   # paper-size UNet, low-dim Lift shapes
    python benchmarks/diffusion_sampling.py --preset cpu --batch-size 1 --repeats 20
    python benchmarks/diffusion_sampling.py --ckpt runs/.../last.ckpt --device cuda
    python benchmarks/diffusion_sampling.py --quick             # CPU preset, 5 calls (run_all.py --quick)

Prints two RESULT lines for `run_all.py` (peer figure first, when LeRobot is found).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch
from lerobot_peer import PeerUnavailable, build_peer, copy_weights, load_peer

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


def _stats(t: list[float]) -> tuple[float, float]:
    """(median, p90) of call times in ms."""
    return statistics.median(t), sorted(t)[max(0, int(round(0.9 * len(t))) - 1)]


def peer_figure(policy, args: argparse.Namespace, device: torch.device) -> None:
    """Ours vs LeRobot's reference-UNet port, one DDIM chunk each, interleaved; prints a RESULT line."""
    from result_line import report

    try:
        ns, how = load_peer(args.peer_path)
    except (PeerUnavailable, ImportError, SyntaxError) as e:
        print(f"peer skipped: {e}")
        return
    print(f"peer: {how}")
    steps = args.ddim_steps
    peer = build_peer(ns, policy, steps).to(device).eval()
    n_ours = sum(p.numel() for p in policy.unet.parameters())
    n_peer = sum(p.numel() for p in peer.unet.parameters())
    print(f"UNet parameters: ours {n_ours:,}, peer {n_peer:,}")
    if n_ours != n_peer:
        raise SystemExit("parameter counts differ: the peer is not built with our sizes")
    if policy.unet.guidance_film is not None:
        raise SystemExit("the checkpoint's UNet has guidance FiLM inputs the peer lacks; use a base checkpoint")
    print(f"weights copied into the peer: {copy_weights(policy.unet, peer.unet)} tensors")

    g = torch.Generator().manual_seed(1)
    cond = torch.randn(args.batch_size, policy.unet.global_cond_dim, generator=g).to(device)
    latent = cond.view(args.batch_size, policy.obs_horizon, policy.latent_dim)
    noise = torch.randn(args.batch_size, policy.horizon, policy.action_dim, generator=g).to(device)
    t = torch.full((args.batch_size,), 7, dtype=torch.long, device=device)
    with torch.no_grad():
        eps = (policy.unet(noise, t, cond) - peer.unet(noise, t, global_cond=cond)).abs().max().item()
    calls = {
        "ours": lambda: policy.sample_actions(latent, scheduler="DDIM", num_inference_steps=steps, noise=noise),
        "peer": lambda: peer.conditional_sample(args.batch_size, cond, noise),
    }
    chunk = (calls["ours"]() - calls["peer"]()).abs().max().item()
    print(f"agreement, max |ours - peer|: one UNet forward {eps:.2e}, DDIM-{steps} chunk {chunk:.2e} (tol 1e-4)")
    if max(eps, chunk) > 1e-4:
        raise SystemExit("ours and the peer compute different functions: not timing them against each other")

    for name in calls:
        for _ in range(args.warmup):
            calls[name]()
    times: dict[str, list[float]] = {n: [] for n in calls}
    for i in range(args.peer_repeats):  # interleaved, and the order alternates: neither side always goes first
        for name in (("ours", "peer") if i % 2 == 0 else ("peer", "ours")):
            times[name].append(_time_call(calls[name], device))
    print(f"{'UNet + DDIM-' + str(steps):<24}{'median ms':>12}{'p90 ms':>10}   ({args.peer_repeats} calls each)")
    for name in calls:
        med, p90 = _stats(times[name])
        print(f"{name:<24}{med:>12.1f}{p90:>10.1f}")
    ours, theirs = statistics.median(times["ours"]), statistics.median(times["peer"])
    print(f"ratio ours / peer: {ours / theirs:.3f}x (goal <= 1.0x)")
    report(f"DP action chunk, {n_ours / 1e6:.1f}M UNet, DDIM-{steps}", f"{ours:.0f} ms",
           f"LeRobot port of reference ConditionalUnet1D {theirs:.0f} ms", ours / theirs, "<= 1.0x")


def sampler_figure(policy, args: argparse.Namespace, device: torch.device) -> None:
    """Our DDIM vs our DDPM, one act() call each, interleaved; prints a RESULT line."""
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

    med = {n: _stats(t)[0] for n, t in times.items()}
    p90 = {n: _stats(t)[1] for n, t in times.items()}
    print(f"policy.act(), {args.repeats} calls each")
    print(f"{'sampler':<10}{'steps':>7}{'median ms':>12}{'p90 ms':>10}{'ms/step':>10}")
    for name, steps in samplers.items():
        print(f"{name:<10}{steps:>7}{med[name]:>12.1f}{p90[name]:>10.1f}{med[name] / steps:>10.2f}")
    ratio = med["DDPM"] / med["DDIM"]
    print(f"speed-up DDPM-{args.ddpm_steps} / DDIM-{args.ddim_steps}: {ratio:.2f}x (goal >= 8x)")
    from result_line import report

    report(f"DP act(), {policy.num_parameters() / 1e6:.1f}M, DDIM-{args.ddim_steps} vs DDPM-{args.ddpm_steps}",
           f"{med['DDIM']:.0f} ms", f"our DDPM-{args.ddpm_steps} {med['DDPM']:.0f} ms", med["DDIM"] / med["DDPM"],
           "<= 0.125x (DDIM/DDPM)")



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", choices=("full", "cpu"), default="full", help="model size when no --ckpt")
    p.add_argument("--ckpt", default=None, help="benchmark a trained DiffusionPolicyModule checkpoint instead")
    p.add_argument("--batch-size", type=int, default=1, help="environments sampled at once (1 = one rollout)")
    p.add_argument("--repeats", type=int, default=10, help="timed act() calls per sampler (DDIM vs DDPM)")
    p.add_argument("--peer-repeats", type=int, default=20, help="timed DDIM chunks each for ours vs the peer")
    p.add_argument("--warmup", type=int, default=2, help="untimed calls per sampler first")
    p.add_argument("--ddim-steps", type=int, default=10)
    p.add_argument("--ddpm-steps", type=int, default=100)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads on CPU")
    p.add_argument("--peer-path", default=os.environ.get("DP_PEER_PATH"),
                   help="directory LeRobot was pip-installed into with --target (see benchmarks/lerobot_peer.py; "
                        "default $DP_PEER_PATH, else whatever `import lerobot` finds, else the peer is skipped)")
    p.add_argument("--no-peer", action="store_true", help="only the DDIM vs DDPM figure")
    p.add_argument("--quick", action="store_true", help="CPU preset, 5 calls each (benchmarks/run_all.py --quick)")
    args = p.parse_args(argv)
    if args.quick:
        args.preset, args.repeats, args.peer_repeats, args.warmup = "cpu", 5, 5, 1
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    policy = _build(args).to(device).eval()
    print(f"Diffusion Policy: {policy.num_parameters() / 1e6:.2f} M parameters, UNet down_dims "
          f"{policy.config.down_dims}, kernel {policy.config.kernel_size}, n_groups {policy.config.n_groups}, "
          f"step embed {policy.config.diffusion_step_embed_dim}, global cond {policy.unet.global_cond_dim}, "
          f"horizon {policy.horizon}, action dim {policy.action_dim}, batch {args.batch_size}, device {device}, "
          f"threads {torch.get_num_threads()}")
    if not args.no_peer:
        peer_figure(policy, args, device)
    sampler_figure(policy, args, device)
    return 0

if __name__ == "__main__":
    sys.exit(main())
