"""The Diffusion Policy peer: LeRobot's port of real-stanford/diffusion_policy's ConditionalUnet1D.

real-stanford/diffusion_policy is not on PyPI; LeRobot ships a port of its CNN UNet
(`lerobot.policies.diffusion.modeling_diffusion.DiffusionConditionalUnet1d`, without the local
conditioning this benchmark does not use) and of its sampling loop (`DiffusionModel.conditional_sample`).
LeRobot itself is not installed here (its dataset stack would move the pinned environment), so
it is put in a directory of its own, outside the environment, with pip's own client:

    pip download lerobot==0.4.4 einops==0.8.2 --no-deps -d /tmp/lr
    pip install --no-deps --target /tmp/lrpeer /tmp/lr/lerobot-0.4.4-py3-none-any.whl /tmp/lr/einops-0.8.2-py3-none-any.whl

`load_peer(path)` puts that directory on `sys.path` of this process only and then:

1. imports `lerobot.policies.diffusion.modeling_diffusion` if it can (a full LeRobot install);
2. otherwise (the import needs draccus, datasets, pandas, ... which `--no-deps` leaves out) it
   reads that same installed file and executes, unchanged, only the definitions the sampler
   needs: `DiffusionSinusoidalPosEmb`, `DiffusionConv1dBlock`, `DiffusionConditionalUnet1d`,
   `DiffusionConditionalResidualBlock1d`, `_make_noise_scheduler` and the method
   `DiffusionModel.conditional_sample`, plus `get_device_from_parameters` /
   `get_dtype_from_parameters` from `lerobot/policies/utils.py`. The source text is compiled
   with its own file name and line numbers (tracebacks point into LeRobot's file); the only
   things supplied are the module's own imports (math, torch, nn, Tensor, einops, diffusers'
   schedulers) and, for `DiffusionConfig`, a plain namespace carrying the fields those
   definitions read. No layer is edited.
"""

from __future__ import annotations

import ast
import importlib
import importlib.metadata
import importlib.util
import math
import re
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import torch
from torch import Tensor, nn

UNET_NAMES = ("DiffusionSinusoidalPosEmb", "DiffusionConv1dBlock", "DiffusionConditionalUnet1d",
              "DiffusionConditionalResidualBlock1d", "_make_noise_scheduler")
UTIL_NAMES = ("get_device_from_parameters", "get_dtype_from_parameters")


class PeerUnavailable(RuntimeError):
    """LeRobot (or einops, which its UNet imports) cannot be found: the peer is skipped."""


def _definitions(path: Path, names: tuple[str, ...], ns: dict[str, Any], methods: dict[str, str] | None = None) -> None:
    """Execute the named top-level definitions (and `Class.method` functions) of `path` in `ns`, verbatim."""
    tree = ast.parse(path.read_text(), filename=str(path))
    body: list[ast.stmt] = [n for n in tree.body if getattr(n, "name", None) in names]
    for cls, meth in (methods or {}).items():
        for n in tree.body:
            if isinstance(n, ast.ClassDef) and n.name == cls:
                body += [m for m in n.body if isinstance(m, ast.FunctionDef) and m.name == meth]
    found = {n.name for n in body}  # type: ignore[attr-defined]
    missing = set(names) - found | {m for m in (methods or {}).values() if m not in found}
    if missing:
        raise PeerUnavailable(f"{path}: no definition of {sorted(missing)} (another LeRobot version?)")
    exec(compile(ast.Module(body=body, type_ignores=[]), str(path), "exec"), ns)


def load_peer(path: str | None) -> tuple[dict[str, Any], str]:
    """(namespace with the peer's definitions, how they were loaded); raises PeerUnavailable."""
    if path:
        if not Path(path).is_dir():
            raise PeerUnavailable(f"--peer-path {path}: no such directory")
        sys.path.insert(0, str(Path(path).resolve()))
    spec = importlib.util.find_spec("lerobot")
    if spec is None or not spec.submodule_search_locations:
        raise PeerUnavailable(f"lerobot not importable (sys.path{' + ' + path if path else ''}); set it up with "
                              "the two pip commands in benchmarks/lerobot_peer.py and pass --peer-path")
    if importlib.util.find_spec("einops") is None:
        raise PeerUnavailable("einops (imported by LeRobot's UNet) not found; install it with --target as well")
    root = Path(next(iter(spec.submodule_search_locations)))
    try:
        version = importlib.metadata.version("lerobot")
    except importlib.metadata.PackageNotFoundError:
        version = "(no dist-info)"
    try:
        mod = importlib.import_module("lerobot.policies.diffusion.modeling_diffusion")
        utils = importlib.import_module("lerobot.policies.utils")
        ns = {n: getattr(mod, n) for n in UNET_NAMES} | {n: getattr(utils, n) for n in UTIL_NAMES}
        ns["conditional_sample"] = mod.DiffusionModel.conditional_sample
        return ns, f"lerobot {version} imported from {Path(mod.__file__).parent}"
    except ImportError as e:
        why = f"{type(e).__name__}: {e}"
    import einops
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    # The module's own imports; one namespace, so conditional_sample finds the utils by name.
    ns = {"__name__": "lerobot_peer_source", "math": math, "torch": torch, "nn": nn, "Tensor": Tensor,
          "einops": einops, "DDIMScheduler": DDIMScheduler, "DDPMScheduler": DDPMScheduler,
          "DiffusionConfig": SimpleNamespace}
    src = root / "policies" / "diffusion" / "modeling_diffusion.py"
    _definitions(root / "policies" / "utils.py", UTIL_NAMES, ns)
    _definitions(src, UNET_NAMES, ns, {"DiffusionModel": "conditional_sample"})
    return ns, (f"lerobot {version}: the full module does not import here ({why}), so the UNet classes and "
                f"DiffusionModel.conditional_sample were executed verbatim from {src}")


class PeerSampler(nn.Module):
    """Holds what LeRobot's `DiffusionModel.conditional_sample` reads off `self`:
    `unet`, `config.horizon`, `config.action_feature.shape`, `noise_scheduler`, `num_inference_steps`."""

    def __init__(self, ns: dict[str, Any], config: SimpleNamespace, global_cond_dim: int, scheduler_kwargs: dict,
                 num_inference_steps: int) -> None:
        super().__init__()
        self.config = config
        self.unet = ns["DiffusionConditionalUnet1d"](config, global_cond_dim=global_cond_dim)
        self.noise_scheduler = ns["_make_noise_scheduler"](config.noise_scheduler_type, **scheduler_kwargs)
        self.num_inference_steps = num_inference_steps
        self._conditional_sample = ns["conditional_sample"]

    @torch.no_grad()
    def conditional_sample(self, batch_size: int, global_cond: Tensor, noise: Tensor) -> Tensor:
        """LeRobot's loop: global_cond (B, C), noise (B, H, A) → denoised actions (B, H, A)."""
        return self._conditional_sample(self, batch_size, global_cond=global_cond, noise=noise)


def build_peer(ns: dict[str, Any], policy: Any, num_inference_steps: int) -> PeerSampler:
    """The peer with our policy's UNet sizes and noise schedule (DDIM, as our DDIM sampler)."""
    c, unet = policy.config, policy.unet
    config = SimpleNamespace(
        diffusion_step_embed_dim=c.diffusion_step_embed_dim, down_dims=list(c.down_dims), kernel_size=c.kernel_size,
        n_groups=c.n_groups, use_film_scale_modulation=c.film_scale, horizon=policy.horizon,
        action_feature=SimpleNamespace(shape=(policy.action_dim,)), noise_scheduler_type="DDIM",
    )
    sched = policy.make_scheduler("DDIM").config  # our noise schedule, the peer's own factory
    kwargs = {k: sched[k] for k in ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule",
                                    "clip_sample", "clip_sample_range", "prediction_type")}
    return PeerSampler(ns, config, unet.global_cond_dim, kwargs, num_inference_steps)


def _peer_key(ours: str) -> str:
    """Our UNet's parameter name → the peer's (Conv1dBlock is an nn.Sequential here, `.block` there)."""
    k = re.sub(r"\b(conv1|conv2)\.(\d)\.", r"\1.block.\2.", ours)
    k = re.sub(r"^final_conv\.0\.(\d)\.", r"final_conv.0.block.\1.", k)
    return k.replace(".residual.", ".residual_conv.")


def copy_weights(ours: nn.Module, peer: nn.Module) -> int:
    """Load our UNet's weights into the peer's, name by name; raise if the layouts differ. → tensors copied."""
    src = {_peer_key(k): v for k, v in ours.state_dict().items()}
    dst = peer.state_dict()
    if set(src) != set(dst):
        raise ValueError(f"layouts differ: only ours {sorted(set(src) - set(dst))[:5]}, "
                         f"only peer {sorted(set(dst) - set(src))[:5]}")
    bad = [k for k in dst if dst[k].shape != src[k].shape]
    if bad:
        raise ValueError(f"shapes differ at {bad[:5]}")
    peer.load_state_dict(src, strict=True)
    return len(src)
