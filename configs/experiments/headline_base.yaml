# What the three headline experiments (issue 18) share: headline_lift.yaml, headline_can.yaml and
# headline_stack.yaml each start with `__base__: headline_base.yaml` and set only what differs
# (name, base checkpoint, data file and demos, horizon, the agreement stride, the arms).
#
# Composition (the same rules as repeated `--config` files of `guides-pl fit`): `__base__` names a
# file, relative to the file that names it, that is read first; the naming file's keys override
# it, mappings merge key by key (`rollout: {horizon: 300}` changes the horizon only), lists
# (`arms`, `seeds`, `obs_keys`) replace. See the composed config of one task with
#   guides-pl experiment --print_config --config configs/experiments/headline_stack.yaml
# This file is not an experiment by itself (it names no base checkpoint and no arms).
output_dir: runs/experiments
data:
  class_path: guides_pl.data.RobomimicDataModule
  init_args:
    frame_stack: 10
    seq_length: 1
    batch_size: 100
    with_instructions: true
finetune:
  aem: {d_aem: 8, n_heads: 2}
  lr: 1.0e-4
  weight_decay: 0.01
  min_epochs: 5
  eta_budget: 0.05
trainer:
  accelerator: cpu
  devices: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
seeds: [0, 1, 2]
# Test episodes: seeds 7000-7049, which no command in the repo used before (issue 30). Every choice
# (the base's E and checkpoint, tau, psi's rate) is made on selection episodes 2000+ (the
# convergence curves: benchmarks/convergence.py --seed 2000) or on held-out demo frames (the
# Reflector's tau); the old headline's 1000-1049 were also its convergence curves' episodes.
# Ranges: guides_pl/experiments/selection.py.
rollout:
  n_episodes: 50
  seed: 7000
  n_workers: 2
  startup_timeout_s: 1800
  episode_timeout_s: 1800
rollout_policy:
  source: instructor
  instructor: {checkpoint: runs/instructor/tiny_headline, camera: agentview}
  record_oracle_agreement: true   # the Instructor's on-policy accuracy (agreement with the expert oracle)
  agreement_every: 10             # ... on every 10th step: each record costs a 5-step oracle look-ahead,
                                  # at every 4th (Lift's) it was over half of a guided arm's time; the env is
                                  # restored after it, so the rollout's actions do not depend on this
  # the expert oracle: the demos' expert style (read from the data file), a new attempt labelled as
  # one after a dropped object; gated by default (every_step: false) like the Instructor, the
  # expert_oracle_fresh arm asks it at every planning step
  oracle: {every_step: false, check_restore: false, recover: true}
  tau_sim: 0.95
  gate_reference: last_query
  gate: auto
  clip_model: null
  image_size: 32
