"""Bad checkpoints fail with an error that names the file and the problem; no pickle code runs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from guides_pl.policies.checkpoint import CheckpointError, load_policy_module

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


@pytest.fixture(scope="module")
def ours_ckpt(tiny_base_ckpt: Path) -> Path:
    """A real checkpoint written by Lightning after one gradient step (tests/conftest.py)."""
    return tiny_base_ckpt


def test_truncated_file(ours_ckpt: Path, tmp_path: Path) -> None:
    bad = tmp_path / "truncated.ckpt"
    data = ours_ckpt.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"truncated\.ckpt.*truncated or not a torch checkpoint"):
        load_policy_module(bad)


def test_missing_file_and_foreign_dict(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        load_policy_module(tmp_path / "nope.ckpt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"other\.pt.*neither a guides-pl checkpoint"):
        load_policy_module(tmp_path / "other.pt")


class _Payload:
    def __reduce__(self):  # what a malicious checkpoint would carry
        return (os.system, (f"touch {os.environ['GUIDES_PL_TEST_MARKER']}",))


def test_untrusted_pickle_is_not_executed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    marker = tmp_path / "pwned"
    monkeypatch.setenv("GUIDES_PL_TEST_MARKER", str(marker))
    torch.save({"guides_pl": {"kind": "base-policy"}, "state_dict": {}, "x": _Payload()}, tmp_path / "evil.ckpt")
    with pytest.raises(CheckpointError, match=r"evil\.ckpt.*allow-list"):
        load_policy_module(tmp_path / "evil.ckpt")
    assert not marker.exists()


def test_wrong_architecture_kind_and_unknown_obs_key(ours_ckpt: Path, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="expected 'diffusion_policy'"):
        load_policy_module(ours_ckpt, architecture="diffusion_policy")
    with pytest.raises(CheckpointError, match=r"\['cube_pos'\] are unknown to this checkpoint"):
        load_policy_module(ours_ckpt, obs_keys=[*LOW_DIM, "cube_pos"])
    with pytest.raises(CheckpointError, match=r"needs \['object'\]"):
        load_policy_module(ours_ckpt, obs_keys=LOW_DIM[:3])
    ckpt = torch.load(ours_ckpt, weights_only=True)
    ckpt["guides_pl"]["architecture"] = "bc_rnn"
    torch.save(ckpt, tmp_path / "rnn.ckpt")
    with pytest.raises(CheckpointError, match="unknown architecture 'bc_rnn'"):
        load_policy_module(tmp_path / "rnn.ckpt")
    ckpt["guides_pl"]["kind"] = "guides-finetune"
    torch.save(ckpt, tmp_path / "ft.ckpt")
    with pytest.raises(CheckpointError, match="not a base policy"):
        load_policy_module(tmp_path / "ft.ckpt")


def test_init_from_with_other_obs_keys_is_refused(ours_ckpt: Path, lift_hdf5: Path) -> None:
    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    dm = RobomimicDataModule(str(lift_hdf5), obs_keys=LOW_DIM[:3], frame_stack=4, batch_size=4)
    dm.setup("fit")
    module = BCTransformerModule(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2),
                                 init_from=str(ours_ckpt))
    module.build(dm.shape_meta, dm.stats)
    from guides_pl.policies.checkpoint import load_weights_into

    with pytest.raises(CheckpointError, match=r"model\.ckpt.*needs \['object'\]"):
        load_weights_into(module, str(ours_ckpt))
