"""robomimic 0.3.0 built the way its own training script builds it: the peer of our benchmarks.

`robomimic/scripts/train.py` does, in order: `torch.set_num_threads(2)`,
`ObsUtils.initialize_obs_utils_with_config(config)`, `FileUtils.get_shape_metadata_from_dataset`,
`algo_factory(...)`, `TrainUtils.load_data_for_training(config, obs_keys=all_obs_keys)` (→
`dataset_factory`: `SequenceDataset(..., dataset_keys=config.train.dataset_keys,
get_pad_mask=False, hdf5_cache_mode=..., hdf5_use_swmr=..., hdf5_normalize_obs=...)`), then
`DataLoader(trainset, sampler=trainset.get_dataset_sampler(), batch_size, shuffle=(sampler is
None), num_workers=config.train.num_data_workers, drop_last=True)` and `TrainUtils.run_epoch`.
These helpers repeat exactly those calls, with the config fields a BC-Transformer-GMM run sets
(`bc` config, `algo.transformer.enabled`, `algo.gmm.enabled`, AdamW with L2 0.01); every other
field keeps robomimic's default (e.g. `train.dataset_keys = ("actions", "rewards", "dones")`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def bc_transformer_config(data: Path, model_cfg: dict[str, Any], batch_size: int, low_dim: list[str],
                          rgb: list[str] | None = None, filter_key: str | None = "train",
                          num_workers: int = 0) -> Any:
    """robomimic `bc` config for a Transformer-GMM on `data` (model_cfg: context_length, embed_dim,
    num_layers, num_heads); obs modalities are registered as train.py does."""
    import robomimic.algo  # noqa: F401  (train.py imports it first: it registers the encoder cores)
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.config import config_factory

    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = str(data)
        config.train.hdf5_cache_mode = "all"
        config.train.hdf5_filter_key = filter_key
        config.train.batch_size = batch_size
        config.train.num_data_workers = num_workers
        config.train.frame_stack = model_cfg["context_length"]
        config.train.seq_length = 1
        config.algo.transformer.enabled = True
        config.algo.gmm.enabled = True
        config.algo.gmm.num_modes = 5
        for k in ("context_length", "embed_dim", "num_layers", "num_heads"):
            config.algo.transformer[k] = model_cfg[k]
        config.algo.optim_params.policy.optimizer_type = "adamw"
        config.algo.optim_params.policy.regularization.L2 = 0.01
        config.observation.modalities.obs.low_dim = list(low_dim)
        config.observation.modalities.obs.rgb = list(rgb or [])
    ObsUtils.initialize_obs_utils_with_config(config)
    return config


def train_loader(config: Any) -> Any:
    """train.py's training `DataLoader`: `TrainUtils.load_data_for_training` + its DataLoader call."""
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.train_utils as TrainUtils
    from torch.utils.data import DataLoader

    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=config.train.data,
                                                           all_obs_keys=config.all_obs_keys)
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    sampler = trainset.get_dataset_sampler()
    return DataLoader(dataset=trainset, sampler=sampler, batch_size=config.train.batch_size,
                      shuffle=(sampler is None), num_workers=config.train.num_data_workers, drop_last=True)


def make_algo(config: Any, device: str = "cpu") -> Any:
    """train.py's model: `algo_factory(config.algo_name, config, obs_key_shapes, ac_dim, device)`."""
    import robomimic.utils.file_utils as FileUtils
    import torch
    from robomimic.algo import algo_factory

    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=config.train.data,
                                                           all_obs_keys=config.all_obs_keys)
    return algo_factory(config.algo_name, config, obs_key_shapes=shape_meta["all_shapes"],
                        ac_dim=shape_meta["ac_dim"], device=torch.device(device))

