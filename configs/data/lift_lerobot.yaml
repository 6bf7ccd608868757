# A LeRobot v3 dataset folder (written by LeRobot or by `guides-pl convert`), low-dim observations,
# windowed for BC-Transformer like configs/data/lift_lowdim.yaml. The folder is converted once into
# an HDF5 in $GUIDES_PL_CACHE/lerobot and read by the robomimic path (same windows, masks, stats).
# Obs keys are the converted names: observation.<key> -> <key>, observation.images.<cam> -> <cam>_image.
data:
  class_path: guides_pl.data.LeRobotDataModule
  init_args:
    root: data/lift_lerobot
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    rgb_keys: []
    frame_stack: 10
    seq_length: 1
    split_ratio: 0.1          # used only when the folder has no stored split (meta/guides_pl.json)
    split_seed: 0
    batch_size: 100
    num_workers: 0
    seed: 0
