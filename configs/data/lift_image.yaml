# Lift with the 84x84 `agentview` camera plus low-dim state, windowed for BC-Transformer.
# Images come as (B, T, 3, 84, 84) float in [0, 1]; "all" caches the uint8 frames in memory
# (~21 kB a frame); use cache_mode: low_dim for datasets that do not fit.
data:
  class_path: guides_pl.envs.CollectingDataModule   # RobomimicDataModule + collect_if_missing
  init_args:
    paths: data/lift_image.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
    rgb_keys: [agentview_image]
    frame_stack: 10
    seq_length: 1
    cache_mode: all
    batch_size: 64
    num_workers: 0
    with_instructions: null
    collect_if_missing: {path: data/lift_image.hdf5, task: Lift, n_episodes: 50, seed: 0, workers: 2, cameras: [agentview], image_size: 84}
    seed: 0
