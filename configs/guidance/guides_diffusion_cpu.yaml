# GUIDES fine-tune of a Diffusion Policy base checkpoint (configs/policy/diffusion*.yaml, data
# configs/data/lift_diffusion.yaml). φ is the observation encoder (its per-frame features are
# the latent g is added to); D is the conditional UNet denoiser, trained with the policy's own
# noise-prediction loss on φ(x) + g. The EMA of the weights follows the base run (ema: null).
model:
  class_path: guides_pl.guidance.finetune.GuidanceFinetune
  init_args:
    base_ckpt: runs/lift_diffusion/checkpoints/last.ckpt
    guidance: aem
    aem: {d_aem: 16, n_heads: 2}
    lr: 1.0e-4
    weight_decay: 1.0e-6
    betas: [0.95, 0.999]
    min_epochs: 5
    eta_budget: null
    epoch_every_n_steps: base
    ema: null
