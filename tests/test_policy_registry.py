"""The one policy registry and loader (issue 32): a new policy added by one `register_policy`
call plus its two files trains, checkpoints, loads (with and without Lightning), rolls out and
is fine-tuned; the constants and loaders exist once."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from guides_pl.policies.guidable import GuidablePolicy, add_guidance
from guides_pl.policies.module import BasePolicyModule

ROOT = Path(__file__).resolve().parents[1]
LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


# --- the two files of a new policy (docs/architecture.md, "a new policy") ----------------------
@dataclass
class ToyConfig:
    hidden: int = 8


class ToyPolicy(GuidablePolicy):
    """φ = one linear layer over the current frame's low-dim obs; D = one linear layer."""

    def __init__(self, config: ToyConfig, shape_meta: dict, normalizer: nn.Module) -> None:
        super().__init__()
        self.config, self.normalizer = config, normalizer
        self.keys = list(shape_meta["obs"])
        self.latent_dim, self.obs_horizon = config.hidden, 1
        self.phi = nn.Linear(sum(math.prod(s) for s in shape_meta["obs"].values()), config.hidden)
        self.head = nn.Linear(config.hidden, int(shape_meta["action_dim"]))

    def encode(self, obs: dict) -> torch.Tensor:  # (B, T, *shape) -> (B, 1, D)
        obs = self.normalizer.normalize_obs(obs)
        return self.phi(torch.cat([obs[k][:, -1:].flatten(2) for k in self.keys], dim=-1))

    def decode(self, latent: torch.Tensor, **kwargs) -> torch.Tensor:
        return self.head(latent)

    def compute_loss(self, batch: dict, guidance: torch.Tensor | None = None) -> dict:
        pred = self.decode(add_guidance(self.encode({k: v[:, :1] for k, v in batch["obs"].items()}), guidance))
        return {"loss": F.mse_loss(pred[:, 0], self.normalizer.normalize_actions(batch["actions"][:, 0].float()))}

    def act(self, obs_history: dict, guidance: torch.Tensor | None = None) -> torch.Tensor:
        return self.normalizer.unnormalize_actions(self.decode(add_guidance(self.encode(obs_history), guidance)))

    def encoder_parameters(self) -> Iterator[nn.Parameter]:
        return self.phi.parameters()


class ToyModule(BasePolicyModule):
    architecture = "toy_mlp"
    config_class = ToyConfig

    def make_policy(self, shape_meta: dict, normalizer: nn.Module) -> ToyPolicy:
        return ToyPolicy(self.config, shape_meta, normalizer)


@pytest.fixture
def toy_registered() -> Iterator[None]:
    from guides_pl.policies.registry import POLICIES, register_policy

    register_policy("toy_mlp", policy=ToyPolicy, config=ToyConfig, module=ToyModule)  # the one registration
    yield
    POLICIES.pop("toy_mlp")


def test_a_toy_policy_registered_once_works_at_every_entry_point(toy_registered, lift_hdf5: Path,
                                                                  tmp_path: Path) -> None:
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.evaluation.rollout_policy import from_checkpoint
    from guides_pl.guidance.finetune import GuidanceFinetune
    from guides_pl.policies.base_checkpoint import read_base_checkpoint
    from guides_pl.policies.checkpoint import load_policy, load_policy_module
    from guides_pl.policies.lightning_modules import BCTransformerModule

    torch.manual_seed(0)
    module = ToyModule(config={"hidden": 8}, epoch_every_n_steps=3)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=RobomimicDataModule(str(lift_hdf5), obs_keys=LOW_DIM, frame_stack=1,
                                                       batch_size=8))
    path = tmp_path / "toy.ckpt"
    trainer.save_checkpoint(str(path))

    loaded = load_policy(path)  # no Lightning module built
    assert type(loaded.policy) is ToyPolicy and not loaded.policy.training
    wrapped = load_policy_module(path)
    assert type(wrapped) is ToyModule and wrapped.policy is not None and wrapped.hparams["epoch_every_n_steps"] == 3
    obs = {k: torch.randn(2, 1, *s) for k, s in loaded.shape_meta["obs"].items()}
    module.eval()
    with torch.no_grad():
        want = module.policy.act(obs)
        assert torch.equal(loaded.policy.act(obs), want) and torch.equal(wrapped.policy.act(obs), want)

    base = read_base_checkpoint(str(path))  # what GUIDES fine-tunes (base_ckpt)
    assert base.epochs_trained == 1 and base.epoch_definition == {"kind": "gradient_steps", "steps": 3}
    finetune = GuidanceFinetune(base_ckpt=str(path), guidance="none", schedule_fraction=1.0)
    assert finetune.schedule.epochs == 1 and finetune.steps_per_epoch() == 3
    assert [p.requires_grad for p in finetune.policy.parameters()] == [False, False, True, True]  # φ frozen

    rollout = from_checkpoint(str(path))  # evaluate's builder
    rollout.reset()
    assert rollout(
        {k: torch.zeros(*s).numpy() for k, s in loaded.shape_meta["obs"].items()}).shape == (7,)

    from guides_pl.policies.checkpoint import CheckpointError, load_weights_into

    with pytest.raises(CheckpointError, match="init_from is a 'toy_mlp' checkpoint; this module is 'bc_transformer'"):
        load_weights_into(BCTransformerModule(config={"embed_dim": 16}), str(path))


def test_an_unregistered_architecture_names_the_file_and_field(tmp_path: Path, tiny_base_ckpt: Path) -> None:
    from guides_pl.policies.checkpoint import CheckpointError, load_policy

    ckpt = torch.load(tiny_base_ckpt, weights_only=True)
    ckpt["guides_pl"]["architecture"] = "toy_mlp"
    torch.save(ckpt, tmp_path / "toy.ckpt")
    with pytest.raises(CheckpointError, match=r"toy\.ckpt: unknown architecture 'toy_mlp' in field "
                                              r"'guides_pl.architecture'; known: \['bc_transformer'"):
        load_policy(tmp_path / "toy.ckpt")


def test_old_class_paths_read_as_the_current_ones() -> None:
    from guides_pl.policies.checkpoint import load_policy
    from guides_pl.policies.registry import current_class_path

    old = "guides_pl.policies.modeling_bc_transformer.BCTransformerModule"
    assert current_class_path(old) == "guides_pl.policies.lightning_modules.BCTransformerModule"
    assert current_class_path("my_pkg.MyModule") == "my_pkg.MyModule"
    shipped = load_policy(ROOT / "model_zoo/files/lift-bct-base.ckpt")  # written before the module moved
    assert shipped.metadata["class_path"] == "guides_pl.policies.lightning_modules.BCTransformerModule"


def test_registering_another_policy_under_a_taken_name_is_refused() -> None:
    from guides_pl.policies.registry import register_policy

    with pytest.raises(ValueError, match="'bc_transformer' is registered already"):
        register_policy("bc_transformer", policy=ToyPolicy, config=ToyConfig, module=ToyModule)


def test_the_rollout_loader_imports_no_lightning() -> None:
    code = ("import sys; from guides_pl.policies.checkpoint import load_policy; "
            "from guides_pl.guidance.guided_model import load_guided_model; "
            f"load_policy({str(ROOT / 'model_zoo/files/lift-bct-base.ckpt')!r}); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('lightning', 'pytorch_lightning')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]"


def _definitions(pattern: str) -> list[str]:
    rx = re.compile(pattern, re.M)
    return sorted(str(p.relative_to(ROOT)) for p in (ROOT / "guides_pl").rglob("*.py") if rx.search(p.read_text()))


def test_each_registry_constant_and_loader_is_defined_once() -> None:
    assert _definitions(r"^ZOO_PREFIX\s*=") == ["guides_pl/zoo/resolve.py"]
    assert _definitions(r"^METADATA_KEY\s*=") == ["guides_pl/policies/checkpoint_io.py"]
    assert _definitions(r"""^\w*KIND\s*=\s*["']""") == ["guides_pl/policies/checkpoint_io.py"]
    assert _definitions(r"^(ARCHITECTURES|POLICY_CLASSES)\b") == []
    assert _definitions(r"^register_policy\(") == ["guides_pl/policies/registry.py"]
    assert _definitions(r"""\.get\(["']guides_pl["']\)|\[["']guides_pl["']\]\s*(=|$)""") == []
