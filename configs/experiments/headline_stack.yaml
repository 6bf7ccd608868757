# The StackNarrow headline (issues 18 and 30), re-run clean like headline_can.yaml: a base policy
# that sees the object pose (EEF pose + gripper + robosuite's object-state) but is given few demos,
# 40 of 80, trained E = 100 epochs of 100 steps with robomimic's linear schedule (the rate falls
# linearly to 0.1x over the E epochs; the seed's control continues it): issue 18's constant-rate
# base swung 5-40% between checkpoints 60-100, and the can's constant-rate base did the same, so
# this one is given the schedule before its curve is measured. An Instructor that sees the 32x32
# camera, trained on this task's 80 demos (2x the policy's; control_more_data gives those demos to
# the policy), with half its training prompts carrying 2 retrieved examples (issue 34: the
# Instructor the Reflector arm can re-prompt). The gap here is data, not sight: neither a blind
# (0-5%) nor a partly blind base (sees cubeA, not cubeB: 0-30%) is mid-range
# (docs/results/headline_blind.md). StackNarrow: robosuite's Stack with the cubes' start confined
# to small squares (guides_pl/envs/variants.py). Every fine-tune arm trains 10% of E (10 epochs);
# 3 training seeds x 50 test episodes (7000-7049), the same for every arm.
# Selection apart from testing (guides_pl/experiments/selection.py), rules fixed before the curve:
# the base is mid-range if it succeeds on 20-80% of selection episodes 2000-2019 at E (else it is
# given another number of demos, never other epochs); E = 100 stands if success is flat over the
# last 20% of the schedule (epochs 80 and 100, McNemar p >= 0.05; the loss half of the rule is
# reported); where g enters is chosen by headline_stack_selection.yaml on episodes 2000-2029.
# Results: docs/results/headline_clean.md. Run in one working folder:
#   guides-pl collect --task StackNarrow --episodes 80 --out data/stackn80_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/stackn80_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/stackn80_img.hdf5 --data.init_args.max_train_demos 40 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]' --trainer.max_epochs 100 \
#       --model.init_args.lr_scheduler linear_epochs --model.init_args.lr_milestones '[100]' --model.init_args.lr_decay_factor 0.1 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=stack40lin --trainer.logger.version=base
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml --data.init_args.data_path='[data/stackn80_img.hdf5]' \
#       --data.init_args.retrieval_share 0.5 --data.init_args.retrieval_k 2 --data.init_args.retrieval_wrong_rate 0.15 \
#       --data.init_args.retrieval_irrelevant_rate 0.15 --model.init_args.save_dir runs/instructor/tiny_headline_stack \
#       --trainer.default_root_dir runs/instructor/tiny_headline_stack --trainer.max_epochs 8
#   C=runs/stack40lin/base/checkpoints; python benchmarks/convergence.py --ckpt $C/epoch=49.ckpt \
#       --ckpt $C/epoch=79.ckpt --ckpt $C/epoch=99.ckpt \
#       --episodes 20 --horizon 300 --seed 2000 --workers 2 --data data/stackn80_img.hdf5 --out runs/stack40lin/convergence
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_stack_selection.yaml
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_stack.yaml
#   guides-pl analyze headline runs/experiments/headline_stack/results.json
#   guides-pl analyze sweep runs/experiments/headline_stack/results.json --out docs/results/headline_stack_sweep
# Composed with headline_base.yaml (`__base__` below: what the three headline tasks share; this
# file's keys override it, mappings merge key by key, lists replace); the composed config:
#   guides-pl experiment --print_config --config configs/experiments/headline_stack.yaml
__base__: headline_base.yaml
name: headline_stack
description: "StackNarrow, BC-Transformer with object pose (40 demos, E = 100, linear schedule), Instructor on the task's 80 demos; seed's control, control_frozen, control_more_data, GUIDES, GUIDES + Reflector, expert oracle (fresh, gated), random, accuracy sweep"
base_ckpt: runs/stack40lin/base/checkpoints/epoch=99.ckpt
data:
  init_args:
    paths: data/stackn80_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    max_train_demos: 40
finetune:
  min_epochs: 10                  # 10% of E = 100
rollout:
  horizon: 300
rollout_policy:
  instructor: {checkpoint: runs/instructor/tiny_headline_stack}
  agreement_every: 10             # the Instructor's agreement on every 10th step (each record costs one oracle look-ahead)
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 100), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base trains 10 more epochs (all parameters, base optimizer)"
  # GUIDES' trainable parameters without g: inject_at follows the guides arm's recipe (the tokens)
  - {name: control_frozen, guidance: none, finetune: {inject_at: tokens}, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  # the skeptic's arm: the seed's control given the Instructor's extra demos of this task as data
  # (all 80 demos of the file, where the policy got 40)
  - name: control_more_data
    guidance: none
    finetune: {trainable: all, optimizer: base}
    data: {init_args: {max_train_demos: null}}
    description: "seed's control on all 80 demos of the task (40 the policy's + 40 only the Instructor saw)"
  # GUIDES with the recipe headline_stack_selection.yaml chose on selection episodes 2000-2029:
  # g at the tokens, psi at 10x D's rate without decay, 20/30 against 6/30 for g at the
  # transformer output (docs/results/headline_stack_clean_selection.md)
  - name: guides
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "GUIDES (g at the tokens, psi lr 1e-3 without decay), Instructor"
  # GUIDES + Reflector (issue 34, item 5): the same GUIDES weights and Instructor; tau = the
  # Instructor's 20% confidence quantile on the file's held-out demo frames (not episodes), so it
  # fires on ~1 answer in 5; the execution log starts from the policy's 40 training demos' labels
  # and grows from each successful episode; one log for the three training seeds, run in order
  - name: guides_reflector
    train_from: guides
    description: "GUIDES + Reflector (template LLM, MiniLM retrieval from the execution log)"
    rollout:
      reflector:
        store: runs/memory/headline_stack.sqlite
        tau: {quantile: 0.2, data: [data/stackn80_img.hdf5]}
        k: 2
        llm: template
        embedder: minilm
        seed_data: [data/stackn80_img.hdf5]
        seed_filter_key: train
        seed_max_demos: 40
        seed_dedup_threshold: null
  # the reference: the expert oracle (the demos' expert style, recovering after a drop) asked at
  # every planning step, no gate: the upper bound on what a right instruction is worth
  - name: expert_oracle_fresh
    train_from: guides
    description: "GUIDES checkpoint, the expert oracle asked at every planning step (no gate)"
    rollout: {source: expert_oracle, oracle: {every_step: true}}
  # the same oracle on the Instructor's query budget: asked only when the similarity gate asks
  - name: expert_oracle
    train_from: guides
    description: "GUIDES checkpoint, the expert oracle answers the gate's queries (the Instructor's budget)"
    rollout: {source: expert_oracle}
  - name: random_guidance
    train_from: guides
    description: "GUIDES checkpoint, a random label of the task's vocabulary at each query"
    rollout: {source: random, record_oracle_agreement: false}
  # instruction-accuracy sweep on the fresh oracle: its answer replaced by a wrong label with probability p
  - {name: oracle_p10, train_from: guides, rollout: {source: expert_oracle, oracle: {every_step: true}, corrupt_p: 0.1}}
  - {name: oracle_p25, train_from: guides, rollout: {source: expert_oracle, oracle: {every_step: true}, corrupt_p: 0.25}}
  - {name: oracle_p50, train_from: guides, rollout: {source: expert_oracle, oracle: {every_step: true}, corrupt_p: 0.5}}
