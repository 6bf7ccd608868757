# The PickPlaceCanNarrow headline (issues 18 and 30), re-run clean like headline_lift.yaml: a
# base policy that sees the object pose (EEF pose + gripper + robosuite's object-state) but is
# given few demos, 30 of 80, trained E = 150 epochs of 100 steps (issue 18's base, 15 demos and
# E = 50, was not converged: its validation loss still fell). With 15 demos the E = 150 base was
# not mid-range: 15% at 150 epochs on selection episodes 2000-2019, falling from 60% at 50
# (docs/results/headline_can_clean_convergence15.md), so the base is given 30 (chosen on those
# selection episodes, before any test episode ran). At a constant rate the 30-demo base did not
# settle either: 5 / 35 / 55 / 80 / 15 / 5% at 30 / 50 / 80 / 100 / 120 / 150 epochs
# (headline_can_clean_convergence30_constlr.md), so it trains with robomimic's linear schedule
# (the rate falls linearly to 0.1x over the E = 150 epochs; the seed's control continues it);
# an Instructor that sees the 32x32 camera, trained on
# the task's 80 demos (2.7x the policy's; control_more_data gives those demos to the policy), with
# half its training prompts carrying 2 retrieved examples (issue 34: the Instructor the Reflector
# arm can re-prompt; guides and guides_reflector share it). The gap here is data, not sight: a
# blind can base is not mid-range (docs/results/headline_blind.md). PickPlaceCanNarrow: the
# can's start confined to Lift's +-3 cm (guides_pl/envs/variants.py). Every fine-tune arm trains
# 10% of E (15 epochs); 3 training seeds x 50 test episodes (7000-7049), the same for every arm.
# Selection apart from testing (guides_pl/experiments/selection.py): E is read off the
# convergence curve on selection episodes 2000-2019 (rule, fixed before the curve: E = 150 if
# success is flat over the last 20% of the schedule, McNemar p >= 0.05; the loss half of the rule
# is reported), and where g enters is chosen by headline_can_selection.yaml on episodes 2000-2029.
# Results: docs/results/headline_clean.md. Run in one working folder:
#   guides-pl collect --task PickPlaceCanNarrow --episodes 80 --out data/cann80_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/cann80_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/cann80_img.hdf5 --data.init_args.max_train_demos 30 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]' --trainer.max_epochs 150 \
#       --model.init_args.lr_scheduler linear_epochs --model.init_args.lr_milestones '[150]' --model.init_args.lr_decay_factor 0.1 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=can30lin --trainer.logger.version=base
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml --data.init_args.data_path='[data/cann80_img.hdf5]' \
#       --data.init_args.retrieval_share 0.5 --data.init_args.retrieval_k 2 --data.init_args.retrieval_wrong_rate 0.15 \
#       --data.init_args.retrieval_irrelevant_rate 0.15 --model.init_args.save_dir runs/instructor/tiny_headline_can \
#       --trainer.default_root_dir runs/instructor/tiny_headline_can --trainer.max_epochs 8
#   (8 epochs of 251 steps: the ~2,000 optimizer steps of Lift's 20 epochs on 60 demos)
#   C=runs/can30lin/base/checkpoints; python benchmarks/convergence.py --ckpt $C/epoch=49.ckpt \
#       --ckpt $C/epoch=99.ckpt --ckpt $C/epoch=119.ckpt --ckpt $C/epoch=149.ckpt \
#       --episodes 20 --horizon 400 --seed 2000 --workers 2 --data data/cann80_img.hdf5 --out runs/can30lin/convergence
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_can_selection.yaml
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_can.yaml
#   guides-pl analyze headline runs/experiments/headline_can/results.json
# Composed with headline_base.yaml (`__base__` below: what the three headline tasks share; this
# file's keys override it, mappings merge key by key, lists replace); the composed config:
#   guides-pl experiment --print_config --config configs/experiments/headline_can.yaml
__base__: headline_base.yaml
name: headline_can
description: "PickPlaceCanNarrow, BC-Transformer with object pose (30 demos, E = 150), Instructor on the task's 80 demos; seed's control, control_frozen, control_more_data, GUIDES, GUIDES + Reflector, expert oracle (fresh, gated), random, accuracy sweep"
base_ckpt: runs/can30lin/base/checkpoints/epoch=149.ckpt
data:
  init_args:
    paths: data/cann80_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    max_train_demos: 30
rollout:
  horizon: 400
finetune:
  min_epochs: 15                  # 10% of E = 150
rollout_policy:
  instructor: {checkpoint: runs/instructor/tiny_headline_can}
  agreement_every: 10             # the Instructor's agreement on every 10th step (each record costs one oracle look-ahead)
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 150), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base trains 15 more epochs (all parameters, base optimizer)"
  # GUIDES' trainable parameters without g: inject_at follows the guides arm's recipe
  - {name: control_frozen, guidance: none, finetune: {inject_at: null}, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  # the skeptic's arm: the seed's control given the Instructor's extra demos of this task as data
  # (all 80 demos of the file, where the policy got 30)
  - name: control_more_data
    guidance: none
    finetune: {trainable: all, optimizer: base}
    data: {init_args: {max_train_demos: null}}
    description: "seed's control on all 80 demos of the task (30 the policy's + 50 only the Instructor saw)"
  # GUIDES with the recipe headline_can_selection.yaml chooses on selection episodes 2000-2029
  # (written before that run with the shipped recipe, g at the transformer output, psi at D's rate)
  - name: guides
    finetune: {inject_at: null, aem_lr: null, aem_weight_decay: null}
    description: "GUIDES (g at the transformer output, psi at D's rate), Instructor"
  # GUIDES + Reflector (issue 34, item 5): the same GUIDES weights and Instructor; tau = the
  # Instructor's 20% confidence quantile on the file's held-out demo frames (not episodes), so it
  # fires on ~1 answer in 5; the execution log starts from the policy's 30 training demos' labels
  # (the seed_* fields: `guides-pl memory seed`) and grows from each successful episode
  - name: guides_reflector
    train_from: guides
    description: "GUIDES + Reflector (template LLM, MiniLM retrieval from the execution log)"
    rollout:
      reflector:
        store: runs/memory/headline_can.sqlite
        tau: {quantile: 0.2, data: [data/cann80_img.hdf5]}
        k: 2
        llm: template
        embedder: minilm
        # the log starts from every distinct (condition, instruction) pair of the policy's 30
        # training demos (at cosine >= 0.95 MiniLM folds pairs that differ in a direction word:
        # kept apart here); one log for the three training seeds, run in order 0, 1, 2
        seed_data: [data/cann80_img.hdf5]
        seed_filter_key: train
        seed_max_demos: 30
        seed_dedup_threshold: null
  # the reference: the expert oracle (the demos' expert style, recovering after a drop) asked at
  # every planning step, no gate: the upper bound on what a right instruction is worth
  - name: expert_oracle_fresh
    train_from: guides
    description: "GUIDES checkpoint, the expert oracle asked at every planning step (no gate)"
    rollout: {source: expert_oracle, oracle: {every_step: true}}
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
