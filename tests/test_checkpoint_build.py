"""The checkpoint floors of policies/ (issue 19): a base checkpoint is read from disk once, and
`init_from` warm-starts through `checkpoint_build` (which imports no module above it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


@pytest.fixture(scope="module")
def base_ckpt(tiny_base_ckpt: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real base checkpoint written by Lightning after one gradient step (tests/conftest.py),
    linked as `base.ckpt`."""
    out = tmp_path_factory.mktemp("base") / "base.ckpt"
    os.link(tiny_base_ckpt, out)
    return out


def _count_loads(monkeypatch: pytest.MonkeyPatch, path: Path) -> list[str]:
    """Record every `torch.load` of `path` (torch's function is wrapped, ours run as they are)."""
    calls: list[str] = []
    real = torch.load

    def counting(f, *args, **kwargs):
        if Path(f).resolve() == path.resolve():
            calls.append(str(f))
        return real(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting)
    return calls


def test_read_base_checkpoint_reads_the_file_once(base_ckpt: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from guides_pl.policies.base_checkpoint import read_base_checkpoint
    from guides_pl.policies.checkpoint import load_policy_module

    calls = _count_loads(monkeypatch, base_ckpt)
    base = read_base_checkpoint(str(base_ckpt))
    assert len(calls) == 1, f"read {len(calls)} times"
    ref = load_policy_module(base_ckpt)
    assert base.metadata["architecture"] == "bc_transformer" and base.epochs_trained == 1
    for (k, a), (_, b) in zip(base.module.state_dict().items(), ref.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_init_from_copies_the_weights_and_names_the_source(base_ckpt: Path, lift_hdf5: Path) -> None:
    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.checkpoint import load_policy_module
    from guides_pl.policies.lightning_modules import BCTransformerModule

    dm = RobomimicDataModule(str(lift_hdf5), obs_keys=LOW_DIM, frame_stack=4, batch_size=4)
    dm.setup("fit")
    torch.manual_seed(1)  # other initial weights than the checkpoint's
    module = BCTransformerModule(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2),
                                 init_from=str(base_ckpt))
    module.build(dm.shape_meta, dm.stats)
    module.configure_model()  # what Lightning calls before fit: the warm start happens here
    src = load_policy_module(base_ckpt)
    assert module.source is not None and module.source["init_from"] == str(base_ckpt)
    for (k, a), (_, b) in zip(module.policy.state_dict().items(), src.policy.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_init_from_of_another_architecture_is_refused(base_ckpt: Path) -> None:
    from guides_pl.policies.checkpoint import CheckpointError
    from guides_pl.policies.checkpoint_build import load_weights_into
    from guides_pl.policies.lightning_modules import DiffusionPolicyModule

    module = DiffusionPolicyModule()
    with pytest.raises(CheckpointError, match=r"base\.ckpt.*init_from is a 'bc_transformer' checkpoint; "
                                              r"this module is 'diffusion_policy'"):
        load_weights_into(module, str(base_ckpt))
