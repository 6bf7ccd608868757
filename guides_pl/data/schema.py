"""Names of the robomimic HDF5 layout, as this package reads and writes it.

One place for every group, dataset and attribute name, so reader, writer, labeler and validator
cannot drift apart. See docs/architecture.md ("HDF5") for the full picture.
"""

from __future__ import annotations

DATA_GROUP = "data"
MASK_GROUP = "mask"
DEMO_PREFIX = "demo_"

ATTR_TOTAL = "total"
ATTR_ENV_ARGS = "env_args"
ATTR_TASK_DESCRIPTION = "task_description"
ATTR_NUM_SAMPLES = "num_samples"
ATTR_MODEL_FILE = "model_file"

KEY_ACTIONS = "actions"
KEY_STATES = "states"
KEY_REWARDS = "rewards"
KEY_DONES = "dones"
KEY_OBS = "obs"
KEY_NEXT_OBS = "next_obs"

# Per-step instruction labels written by `guides-pl label`.
INSTRUCTIONS_GROUP = "instructions"
KEY_CONDITION = "condition"
KEY_NEXT_ACTION = "next_action"
KEY_PARSED = "parsed"
ATTR_LABELER = "labeler"

# Observation keys (robomimic's names for robosuite observations).
EEF_POS = "robot0_eef_pos"
EEF_QUAT = "robot0_eef_quat"  # (x, y, z, w), robosuite's convention
GRIPPER_QPOS = "robot0_gripper_qpos"
OBJECT = "object"
IMAGE_SUFFIX = "_image"

DEFAULT_LOW_DIM_KEYS = (EEF_POS, EEF_QUAT, GRIPPER_QPOS, OBJECT)

# Filter keys under `mask/` (robomimic's `split_train_val.py` names).
MASK_TRAIN = "train"
MASK_VALID = "valid"

# env_args JSON fields (robomimic's `EnvBase.serialize()`).
ENV_NAME = "env_name"
ENV_TYPE = "type"
ENV_KWARGS = "env_kwargs"

# Images: robomimic stores camera frames as (N, H, W, 3) uint8.
IMAGE_DTYPE = "uint8"
IMAGE_CHANNELS = 3

# Written by `guides-pl collect` (scripted experts); optional on read.
KEY_EXPERT_PHASE = "expert_phase"  # data/demo_i/expert_phase (N,) UTF-8: approach, descend, grasp, ...
ATTR_EPISODE_SEED = "seed"  # demo attr: the seed that reproduces the episode's initial state
ATTR_COLLECTOR = "collector"  # data attr: what wrote the demos, e.g. "scripted:LiftExpert"
ATTR_EXPERT_VARIETY = "expert_variety"  # data attr: the scripted experts' style variety (collect --variety)


def demo_name(i: int) -> str:
    return f"{DEMO_PREFIX}{i}"


def is_image_key(key: str) -> bool:
    return key.endswith(IMAGE_SUFFIX)


def demo_sort_key(name: str) -> tuple[int, int | str]:
    """robomimic's demo order (numeric: demo_2 < demo_10); names without a number sort last."""
    suffix = name[len(DEMO_PREFIX) :] if name.startswith(DEMO_PREFIX) else name
    return (0, int(suffix)) if suffix.isdecimal() else (1, name)  # isdigit() admits '²', int() does not


def obs_path(demo: str, key: str) -> str:
    return f"{DATA_GROUP}/{demo}/{KEY_OBS}/{key}"
