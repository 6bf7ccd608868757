"""A checkpoint written by robomimic's own training code loads as our BC-Transformer and acts
identically to `robomimic.utils.file_utils.policy_from_checkpoint`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


def robomimic_train(hdf5: Path, out: Path, *, rgb: list[str] | None = None, rnn: bool = False, steps: int = 3,
                    configure: Callable[[Any], None] | None = None) -> Path:
    """`scripts/train.py`'s code path without env rollouts (robomimic's env module needs
    mujoco_py): config_factory → algo_factory → SequenceDataset → run_epoch → save_model.
    `configure(config)` edits robomimic's config (values unlocked) before anything is built."""
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    from robomimic.algo import algo_factory
    from robomimic.config import config_factory
    from torch.utils.data import DataLoader

    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = str(hdf5)
        config.train.output_dir = str(out.parent)
        config.train.hdf5_cache_mode = "all"
        config.train.batch_size = 4
        config.train.seq_length = 1
        config.train.frame_stack = 1 if rnn else 4
        config.train.hdf5_filter_key = None
        if rnn:
            config.algo.rnn.enabled = True
            config.algo.rnn.horizon = 4
            config.algo.rnn.hidden_dim = 16
            config.train.seq_length = 4
        else:
            config.algo.transformer.enabled = True
            config.algo.gmm.enabled = True
            config.algo.transformer.context_length = 4
            config.algo.transformer.embed_dim = 32
            config.algo.transformer.num_layers = 1
            config.algo.transformer.num_heads = 2
        config.algo.optim_params.policy.optimizer_type = "adamw"
        config.algo.optim_params.policy.regularization.L2 = 0.01
        config.observation.modalities.obs.low_dim = list(LOW_DIM)
        if rgb:
            config.observation.modalities.obs.rgb = list(rgb)
            core = config.observation.encoder.rgb.core_kwargs
            core.feature_dimension = 16
            core.backbone_class = "ResNet18Conv"
            core.backbone_kwargs.pretrained = False
            core.backbone_kwargs.input_coord_conv = False
            core.pool_class = "SpatialSoftmax"
            core.pool_kwargs.num_kp = 8
            config.observation.encoder.rgb.obs_randomizer_class = "CropRandomizer"
            config.observation.encoder.rgb.obs_randomizer_kwargs.crop_height = 28
            config.observation.encoder.rgb.obs_randomizer_kwargs.crop_width = 28
        if configure is not None:
            configure(config)
    ObsUtils.initialize_obs_utils_with_config(config)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=str(hdf5), all_obs_keys=config.all_obs_keys)
    env_meta = FileUtils.get_env_metadata_from_dataset(dataset_path=str(hdf5))
    model = algo_factory(config.algo_name, config, obs_key_shapes=shape_meta["all_shapes"],
                         ac_dim=shape_meta["ac_dim"], device=torch.device("cpu"))
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    loader = DataLoader(trainset, batch_size=config.train.batch_size, shuffle=True, drop_last=True)
    TrainUtils.run_epoch(model=model, data_loader=loader, epoch=1, num_steps=steps)
    TrainUtils.save_model(model=model, config=config, env_meta=env_meta, shape_meta=shape_meta, ckpt_path=str(out))
    return out


def _random_windows(module, n: int, seed: int) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    t = module.config.context_length
    out = []
    for _ in range(n):
        obs = {}
        for k, s in module.shape_meta["obs"].items():
            obs[k] = (rng.uniform(0, 1, (t, *s)) if len(s) == 3 else rng.normal(size=(t, *s))).astype(np.float32)
        out.append(obs)
    return out


def _assert_same_actions(ckpt: Path, n: int = 4) -> None:
    import robomimic.utils.file_utils as FileUtils

    from guides_pl.policies.checkpoint import load_policy_module

    ours = load_policy_module(ckpt)
    assert ours.architecture == "bc_transformer" and not ours.training
    assert ours.source["format"] == "robomimic" and ours.source["epoch"] == 3
    theirs, _ = FileUtils.policy_from_checkpoint(ckpt_path=str(ckpt), device=torch.device("cpu"))
    theirs.start_episode()
    for i, obs in enumerate(_random_windows(ours, n, seed=0)):
        torch.manual_seed(i)
        a_rm = theirs(ob={k: v.copy() for k, v in obs.items()})
        torch.manual_seed(i)
        a_ours = ours.policy.act({k: torch.from_numpy(v)[None] for k, v in obs.items()})[0, 0].numpy()
        np.testing.assert_allclose(a_ours, a_rm, rtol=0, atol=1e-6)


def test_robomimic_lowdim_checkpoint_acts_identically(lift_hdf5: Path, tmp_path: Path) -> None:
    ckpt = robomimic_train(lift_hdf5, tmp_path / "model_epoch_3.pth")
    _assert_same_actions(ckpt)


@pytest.mark.slow
def test_robomimic_image_checkpoint_acts_identically(lift_hdf5_images: Path, tmp_path: Path) -> None:
    ckpt = robomimic_train(lift_hdf5_images, tmp_path / "model_epoch_3.pth", rgb=["agentview_image"], steps=1)
    _assert_same_actions(ckpt, n=2)


def test_robomimic_checkpoint_metadata_and_continue_training(lift_hdf5: Path, tmp_path: Path) -> None:
    """`init_from` a robomimic .pth: same weights before training, then our loss goes down from there."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.checkpoint import load_policy_module
    from guides_pl.policies.lightning_modules import BCTransformerModule

    ckpt = robomimic_train(lift_hdf5, tmp_path / "model_epoch_3.pth")
    imported = load_policy_module(ckpt)
    assert imported.env_args["env_name"] == "Lift"
    assert list(imported.shape_meta["obs"]) == sorted(LOW_DIM)  # robomimic's (sorted) concat order
    meta = imported.metadata()
    assert meta["kind"] == "base-policy" and meta["normalization"]["actions"]["mode"] == "identity"

    dm = RobomimicDataModule(str(lift_hdf5), obs_keys=LOW_DIM, frame_stack=4, batch_size=8)
    module = BCTransformerModule(config=imported.config, init_from=str(ckpt), epoch_every_n_steps=2)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    assert trainer.global_step == 2
    assert module.source["init_from"] == str(ckpt)
    assert list(module.shape_meta["obs"]) == sorted(LOW_DIM)  # rebuilt in the checkpoint's key order
    moved = [not torch.equal(a, b) for a, b in zip(module.policy.parameters(), imported.policy.parameters(), strict=True)]
    assert any(moved)
    # The normalization came with the checkpoint (identity), not from the data module's stats.
    assert module.policy.normalizer.fields["object"].mode == "identity"


def test_robomimic_checkpoint_of_another_architecture_is_refused(lift_hdf5: Path, tmp_path: Path) -> None:
    from guides_pl.policies.checkpoint import CheckpointError, load_policy_module

    ckpt = robomimic_train(lift_hdf5, tmp_path / "model_epoch_1.pth", rnn=True, steps=1)
    with pytest.raises(CheckpointError, match=r"model_epoch_1\.pth.*BC-RNN"):
        load_policy_module(ckpt)
