# Diffusion Policy (Chi et al. 2023, CNN/UNet variant), small enough to train on 2 CPU cores
# (UNet down_dims 32/64/128, ~1.1 M parameters on low-dim Lift). Same architecture as
# configs/policy/diffusion.yaml; only widths differ.
# phi = per-frame observation encoder (low-dim concat; robomimic VisualCore + crop randomizer per
# camera): latent (B, T_o=2, D). D = conditional 1-D UNet denoiser on the flattened phi(x) + g.
# Training: DDPM, 100 steps, squaredcos_cap_v2, epsilon prediction, actions min/max -> [-1, 1].
# Inference: DDIM, 10 steps; predicts 16 actions, executes 8 starting at the current step.
# EMA (warm-up power 0.75, max 0.9999): validation, end of fit and checkpoints' state_dict hold
# the EMA weights; checkpoints also carry the raw weights for exact resume.
#
# EPOCH DEFINITION IN FORCE: robomimic's. One epoch = `epoch_every_n_steps` (100) gradient steps,
# so `trainer.max_epochs` counts robomimic epochs. `null`: one pass over the training set.
#
# Data: frame_stack 2 and seq_length >= 15 (T >= 16 frames; the first 2 are the observation,
# the first 16 actions the target), e.g. configs/data/lift_diffusion.yaml (batch 64).
#
# Measured on Lift (30 scripted demos, low-dim obs, batch 64, lr 1e-3, max_epochs 25 = 2,500
# steps, one thread on a shared, overloaded 2-core machine), EMA checkpoints rolled out with
# `guides-pl evaluate --ckpt ... --workers 1 --horizon 200 --seed 1000`: after 500 steps 0/6
# episodes (val loss 0.115); after 1,000 steps 20/20 (val loss 0.079; 19 min wall). A run of a
# few hundred steps (what 5 minutes gave before) does not learn Lift yet.
model:
  class_path: guides_pl.policies.lightning_modules.DiffusionPolicyModule
  init_args:
    config:
      obs_horizon: 2
      horizon: 16
      n_action_steps: 8
      obs_keys: null                  # every key the data module provides
      obs_normalization: minmax
      action_normalization: minmax
      image_backbone: ShallowConv
      image_feature_dim: 32
      spatial_softmax_num_kp: 16
      crop_fraction: 0.9047619        # 76/84
      image_group_norm: true
      latent_dim: null                # D = concatenated feature width
      down_dims: [32, 64, 128]
      kernel_size: 5
      n_groups: 8
      diffusion_step_embed_dim: 32
      film_scale: true
      num_train_timesteps: 100
      beta_schedule: squaredcos_cap_v2
      clip_sample: true
      prediction_type: epsilon
      inference_scheduler: DDIM
      num_inference_steps: 10
    lr: 1.0e-3
    weight_decay: 1.0e-6
    betas: [0.95, 0.999]
    lr_scheduler: cosine
    lr_warmup_steps: 100
    epoch_every_n_steps: 100          # robomimic epochs (see above)
    ema: true
    ema_power: 0.75
    ema_max_decay: 0.9999
    init_from: null
