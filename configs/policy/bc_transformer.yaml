# BC-Transformer-GMM, robomimic 0.3.0's `bc_transformer` template at full size (meant for a GPU).
# phi = observation encoder + GPT backbone (latent (B, T, 512)); D = GMM head (5 modes).
#
# EPOCH DEFINITION IN FORCE: robomimic's. One epoch = `epoch_every_n_steps` (100) gradient steps,
# drawn from a training set that is reshuffled and restarted whenever it runs out, so
# `trainer.max_epochs: 900` means what robomimic users mean by "900 epochs". Set
# `epoch_every_n_steps: null` for Lightning's definition (one pass over the training set).
#
# The data module must give `context_length` frames ending at the current step:
# `frame_stack: 10`, `seq_length: 1` (configs/data/*.yaml).
model:
  class_path: guides_pl.policies.lightning_modules.BCTransformerModule
  init_args:
    config:
      context_length: 10
      embed_dim: 512
      num_layers: 6
      num_heads: 8
      emb_dropout: 0.1
      attn_dropout: 0.1
      block_output_dropout: 0.1
      supervise_all_steps: false
      gmm_num_modes: 5
      gmm_min_std: 0.0001
      rgb_feature_dimension: 64
      rgb_backbone: ResNet18Conv
      rgb_pool: SpatialSoftmax
      rgb_crop_randomizer: true
      rgb_crop_shape: null        # null: ~90% of the image side (76 for 84x84)
      obs_normalization: gaussian
      action_normalization: identity
    lr: 1.0e-4
    weight_decay: 0.01
    lr_scheduler: null
    epoch_every_n_steps: 100      # robomimic epochs (see above)
    init_from: null               # our .ckpt, a robomimic model_epoch_*.pth, or zoo:NAME
