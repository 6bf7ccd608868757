# Control vs GUIDES on Lift for the Diffusion Policy (CPU preset), from one base checkpoint.
#
# Prerequisites (each command writes what the next one reads):
#   guides-pl collect --task Lift --episodes 30 --out data/lift30.hdf5
#   guides-pl label --data data/lift30.hdf5
#   guides-pl fit --config configs/data/lift_diffusion.yaml --config configs/policy/diffusion_cpu.yaml \
#                 --config configs/trainer/cpu.yaml --data.init_args.paths data/lift30.hdf5 \
#                 --trainer.default_root_dir runs/lift_diffusion
# The base is meant to be mid-range (neither 0% nor 100% success), so the comparison can show a
# difference: pick an intermediate checkpoint (`epoch=N.ckpt`; add a ModelCheckpoint with
# every_n_epochs: 1) whose success is ~30-70%. Measured with this recipe (batch 64, lr 1e-3,
# max_epochs 25): 0/6 after 500 steps, 20/20 after 1,000, so the mid-range base lies in between
# (not measured yet). This experiment has not been run yet (no results under docs/results/).
# The Instructor is the shipped tiny one (32x32 agentview, trained on 30 Lift demos).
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
base_ckpt: runs/lift_diffusion/checkpoints/epoch=7.ckpt   # 800 steps: choose by measured success
output_dir: runs/experiments
data:
  class_path: guides_pl.data.RobomimicDataModule
  init_args:
    paths: data/lift30.hdf5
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
  n_episodes: 20
  horizon: 200
  seed: 1000
  n_workers: 1
rollout_policy:                 # guides_pl.guidance.rollout_policy.from_spec options (all arms)
  source: instructor
  instructor: {checkpoint: "zoo:lift-instructor-tiny", camera: agentview}
  tau_sim: 0.95
  gate_reference: last_query
  gate: phi                     # frozen φ features (no CLIP model offline)
  image_size: 32
arms:
  - {name: base, kind: base, description: "base checkpoint, no fine-tune"}
  - {name: control, guidance: none, description: "same fine-tune, no guidance"}
  - {name: guides, description: "GUIDES: frozen φ, D + ψ_η on φ(x) + g"}
  - {name: random_guidance, ablation: random_guidance}
  - {name: no_task, ablation: no_task}
  - {name: zero_shot_instructor, ablation: zero_shot_instructor, rollout: {instructor: {image_size: 32}}}
  - {name: oracle, ablation: oracle}
