# Diffusion Policy (Chi et al. 2023, CNN/UNet variant) at the paper's size (meant for a GPU):
# UNet down_dims 256/512/1024, kernel 5, GroupNorm 8, diffusion-step embedding 256, FiLM scale
# and bias; ResNet-18 (GroupNorm) + spatial softmax (32 keypoints) + 76/84 random crop per camera.
# phi = per-frame observation encoder: latent (B, T_o=2, D). D = the UNet denoiser conditioned on
# the flattened phi(x) + g. DDPM (100 steps, squaredcos_cap_v2) for training, DDIM (10 steps) for
# inference; 16 actions predicted, 8 executed. Paper optimizer: AdamW 1e-4, wd 1e-6, betas
# (0.95, 0.999), cosine with 500 warm-up steps. EMA weights in validation and checkpoints.
#
# EPOCH DEFINITION IN FORCE: robomimic's. One epoch = `epoch_every_n_steps` (100) gradient steps,
# so `trainer.max_epochs` counts robomimic epochs. `null`: one pass over the training set.
#
# Data: frame_stack 2 and seq_length >= 15 (T >= 16), e.g. configs/data/lift_diffusion.yaml.
model:
  class_path: guides_pl.policies.lightning_modules.DiffusionPolicyModule
  init_args:
    config:
      obs_horizon: 2
      horizon: 16
      n_action_steps: 8
      obs_keys: null
      obs_normalization: minmax
      action_normalization: minmax
      image_backbone: ResNet18Conv
      image_feature_dim: 64
      spatial_softmax_num_kp: 32
      crop_fraction: 0.9047619        # 76/84
      image_group_norm: true
      latent_dim: null
      down_dims: [256, 512, 1024]
      kernel_size: 5
      n_groups: 8
      diffusion_step_embed_dim: 256
      film_scale: true
      num_train_timesteps: 100
      beta_schedule: squaredcos_cap_v2
      clip_sample: true
      prediction_type: epsilon
      inference_scheduler: DDIM
      num_inference_steps: 10
    lr: 1.0e-4
    weight_decay: 1.0e-6
    betas: [0.95, 0.999]
    lr_scheduler: cosine
    lr_warmup_steps: 500
    epoch_every_n_steps: 100
    ema: true
    ema_power: 0.75
    ema_max_decay: 0.9999
    init_from: null
