# Lift, low-dim observations, windowed for BC-Transformer: 10 frames ending at the current step
# (frame_stack 10, seq_length 1), like robomimic's bc_transformer template.
# On a fresh machine `prepare_data()` collects the file with the scripted expert first.
data:
  class_path: guides_pl.envs.CollectingDataModule   # RobomimicDataModule + collect_if_missing
  init_args:
    paths: data/lift.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    rgb_keys: []
    frame_stack: 10
    seq_length: 1
    pad_frame_stack: true
    pad_seq_length: true
    train_filter_key: train
    valid_filter_key: valid
    split_ratio: 0.1          # used only when the file has no mask/ group
    split_seed: 0
    cache_mode: all
    batch_size: 100
    num_workers: 0            # on 2 cores, workers are slower than the in-process batch gather
    with_instructions: null   # auto: per-step labels when the file has them
    collect_if_missing: {path: data/lift.hdf5, task: Lift, n_episodes: 50, seed: 0, workers: 1}   # only that path
    seed: 0
