# Lift, low-dim observations, windowed for Diffusion Policy (Chi et al.): observation horizon 2
# (frame_stack 2) and a prediction horizon of 16 actions starting at the first observation frame
# (seq_length 15), so a window has T = 16 steps; the end of a demo is padded with its last step.
# Batch 64: what the CPU preset's Lift result was measured with (configs/policy/diffusion_cpu.yaml);
# on CPU a step at 64 costs ~0.6x one at 128 (0.17 vs 0.28 CPU-s measured with that preset).
data:
  class_path: guides_pl.envs.CollectingDataModule   # RobomimicDataModule + collect_if_missing
  init_args:
    paths: data/lift.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    frame_stack: 2
    seq_length: 15
    pad_frame_stack: true
    pad_seq_length: true
    cache_mode: all
    batch_size: 64
    num_workers: 0
    with_instructions: null
    collect_if_missing: {path: data/lift.hdf5, task: Lift, n_episodes: 50, seed: 0, workers: 1}   # only that path
    seed: 0
