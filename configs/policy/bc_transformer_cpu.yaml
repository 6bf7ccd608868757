# BC-Transformer-GMM, small enough to train on 2 CPU cores (embed 64, 2 layers, 4 heads).
# Same architecture family as configs/policy/bc_transformer.yaml (robomimic's modules).
#
# EPOCH DEFINITION IN FORCE: robomimic's. One epoch = `epoch_every_n_steps` gradient steps
# (here 100), so `trainer.max_epochs` counts robomimic epochs. `null`: one pass over the data.
#
# The data module must give `frame_stack: 10`, `seq_length: 1`.
model:
  class_path: guides_pl.policies.lightning_modules.BCTransformerModule
  init_args:
    config:
      context_length: 10
      embed_dim: 64
      num_layers: 2
      num_heads: 4
      emb_dropout: 0.1
      attn_dropout: 0.1
      block_output_dropout: 0.1
      gmm_num_modes: 5
      gmm_min_std: 0.0001
      rgb_feature_dimension: 32
      rgb_backbone: ResNet18Conv
      rgb_pool: SpatialSoftmax
      rgb_crop_randomizer: true
      obs_normalization: gaussian
      action_normalization: identity
    lr: 1.0e-4
    weight_decay: 0.01
    epoch_every_n_steps: 100      # robomimic epochs (see above)
    init_from: null
