# Control vs GUIDES on Lift for the Diffusion Policy (CPU preset), from one base checkpoint.
#
# Prerequisites (each command writes what the next one reads; the same 30 labeled Lift demos with a
# 32x32 agentview camera as configs/experiments/lift_guides_vs_control.yaml):
#   guides-pl collect --task Lift --episodes 30 --out data/lift_img.hdf5 --cameras agentview --image-size 32
#   guides-pl label --data data/lift_img.hdf5
#   guides-pl fit --config configs/data/lift_diffusion.yaml --config configs/policy/diffusion_cpu.yaml \
#                 --config configs/trainer/cpu.yaml --config configs/trainer/cpu_every_epoch.yaml \
#                 --data.init_args.paths data/lift_img.hdf5 --trainer.max_epochs 9 \
#                 --trainer.logger.init_args.name lift_diffusion
# The base is meant to be mid-range (neither 0% nor 100% success), so the comparison can show a
# difference. Measured with this recipe (9 robomimic epochs = 900 steps, cosine lr to 0), 12
# rollouts each (`guides-pl evaluate --ckpt <ckpt> --episodes 12 --workers 1 --horizon 200
# --seed 1000`): epoch=5 0/12, epoch=7 3/12, epoch=8 (the last) 5/12 -> base_ckpt below.
# The Instructor is the shipped tiny one (32x32 agentview, trained on 35 other Lift demos).
# then
#   guides-pl experiment --config configs/experiments/lift_dp_guides_vs_control.yaml --arms base control guides
# (the headline comparison; without --arms the four ablations below run too)
# writes runs/experiments/lift_dp_guides_vs_control/results.{json,md,png}.
#
# Both training arms start from base_ckpt with the same data, optimizer and seeds; the control
# arm trains the GUIDES arm's E_η epochs (robomimic epochs of the base: 100 gradient steps).
# Every arm is rolled out on the same episode seeds (rollout.seed + i).
name: lift_dp_guides_vs_control
description: Diffusion Policy (CPU preset) on Lift; GUIDES vs control
base_ckpt: runs/lift_diffusion/base/checkpoints/epoch=8.ckpt   # 900 steps, 5/12 measured (header)
output_dir: runs/experiments
data:
  class_path: guides_pl.data.RobomimicDataModule
  init_args:
    paths: data/lift_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    frame_stack: 2
    seq_length: 15
    batch_size: 64
    with_instructions: true
finetune:                       # GuidanceFinetune arguments shared by every training arm
  aem: {d_aem: 16, n_heads: 2}
  lr: 1.0e-4
  weight_decay: 1.0e-6
  betas: [0.95, 0.999]
  min_epochs: 5
  eta_budget: 0.05
  epoch_every_n_steps: base
  ema: null                     # as the base run (EMA on)
trainer:                        # pl.Trainer arguments (max_epochs comes from E_η)
  accelerator: cpu
  devices: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
seeds: [0]
rollout:                        # guides_pl.evaluation.rollout.RolloutConfig
  n_episodes: 50
  horizon: 200
  seed: 1000
  n_workers: 2
  startup_timeout_s: 1800
  episode_timeout_s: 1800
rollout_policy:                 # guides_pl.guidance.rollout_policy.from_spec options (all arms)
  source: instructor
  instructor: {checkpoint: "zoo:lift-instructor-tiny", camera: agentview}
  tau_sim: 0.95
  gate_reference: last_query
  gate: phi                     # frozen φ features (no CLIP model offline)
  image_size: 32
arms:
  - {name: base, kind: base, description: "base checkpoint, no fine-tune"}
  # The seed's control (Methods: a base of 900 epochs "continued training for an additional 100
  # epochs ... with and without GUIDES"): the base run goes on, every parameter trains, dropout
  # on, with the base run's optimizer and LR schedule (the cosine schedule of a base run of E +
  # E_η epochs, entered at the base's last step). Here the base has E = 9 epochs and every fine-
  # tune arm E_η epochs (the GUIDES arm's: PAC rule, clamped to min_epochs), so this arm is a
  # base run of 9 + E_η epochs; the seed's ratio E_η / E is 100 / 900, ours is larger because
  # min_epochs clamps E_η up (a base this short is far from converged).
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base continues training (all parameters, base optimizer)"
  # Attribution: exactly the GUIDES arm's trainable parameters (φ frozen, D trains), optimizer and
  # epochs, and g = None: GUIDES - control_frozen is what ψ_η and g add.
  - {name: control_frozen, guidance: none, description: "GUIDES' trainable parameters (φ frozen), no guidance"}
  - {name: guides, description: "GUIDES: frozen φ, D + ψ_η on φ(x) + g"}
  # g at the other injection point (policies/: inject_at); same data, epochs and |η|
  - {name: guides_film, finetune: {inject_at: film}, description: "GUIDES, g also enters every UNet block's FiLM generator (zero-init weights)"}
  - {name: random_guidance, ablation: random_guidance}
  - {name: no_task, ablation: no_task}
  - {name: zero_shot_instructor, ablation: zero_shot_instructor, rollout: {instructor: {image_size: 32}}}
  - {name: oracle, ablation: oracle}  # source demo_oracle: the demos' stored labels (expert_oracle looks ahead)
