"""`make_env`: robomimic env_args in, robomimic observation keys out; images right side up."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl.data.tasks import task_description
from guides_pl.envs.factory import default_env_args, make_env


@pytest.fixture(scope="module")
def lift_env():
    env = make_env(default_env_args("Lift"), seed=0)
    yield env
    env.close()


def test_observations_use_robomimic_keys(lift_env) -> None:
    obs = lift_env.reset(seed=1)
    assert obs["robot0_eef_pos"].shape == (3,) and obs["robot0_eef_quat"].shape == (4,)
    assert obs["robot0_gripper_qpos"].shape == (2,) and obs["object"].shape == (10,)
    assert not any(k.endswith("proprio-state") or k == "object-state" for k in obs)
    # object-state starts with the cube position, the same as the sim's body position
    cube = lift_env.env.sim.data.body_xpos[lift_env.env.cube_body_id]
    np.testing.assert_allclose(obs["object"][:3], cube)
    # eef quaternion is xyzw: robosuite's own conversion of the body quaternion (wxyz)
    w, x, y, z = lift_env.env.sim.data.get_body_xquat(lift_env.env.robots[0].robot_model.eef_name["right"])
    np.testing.assert_allclose(obs["robot0_eef_quat"], [x, y, z, w])
    assert lift_env.action_dim == 7


def test_reset_seed_is_reproducible_and_state_roundtrips(lift_env) -> None:
    a = lift_env.reset(seed=7)["object"]
    s = lift_env.get_state()
    b = lift_env.reset(seed=8)["object"]
    assert np.abs(a - b).max() > 1e-3
    np.testing.assert_array_equal(lift_env.reset(seed=7)["object"], a)
    other = make_env(lift_env.env_args, seed=123)
    try:
        np.testing.assert_array_equal(other.reset(seed=7)["object"], a)
        obs = other.reset_to(s)
        np.testing.assert_array_equal(other.get_state(), s)
        np.testing.assert_allclose(obs["object"], a)
    finally:
        other.close()


def test_step_contract_and_bad_input(lift_env) -> None:
    lift_env.reset(seed=0)
    obs, reward, done, info = lift_env.step(np.zeros(7))
    assert isinstance(reward, float) and done is False and info["success"] is False
    assert lift_env.is_success() is False
    with pytest.raises(ValueError, match="6 dims"):
        lift_env.step(np.zeros(6))
    with pytest.raises(ValueError, match="state has 3 entries"):
        lift_env.reset_to(np.zeros(3))
    with pytest.raises(ValueError, match="unknown robosuite environment 'NoSuchTask'"):
        make_env({"env_name": "NoSuchTask", "type": 1, "env_kwargs": {}})
    with pytest.raises(ValueError, match="type"):
        make_env({"env_name": "Lift", "type": 2, "env_kwargs": {}})


def test_env_args_are_json_and_rebuild_the_env() -> None:
    args = default_env_args("Door", cameras=("agentview",), image_size=32)
    env = make_env(json.loads(json.dumps(args)))
    try:
        assert env.env_name == "Door" and env.camera_names == ["agentview"]
        obs = env.reset(seed=0)
        assert obs["agentview_image"].shape == (32, 32, 3) and obs["agentview_image"].dtype == np.uint8
        assert json.loads(json.dumps(env.env_args))["env_kwargs"]["camera_heights"] == 32
    finally:
        env.close()


def _table_is_below(img: np.ndarray) -> None:
    """agentview looks down at a white table from its far side: the table fills the bottom of a
    right-side-up frame, the robot base and the floor the top."""
    gray = img.astype(np.float64).mean(axis=-1)
    q = img.shape[0] // 4
    assert gray[-q:].mean() > gray[:q].mean() + 40, (gray[:q].mean(), gray[-q:].mean())


def test_images_right_side_up(lift_hdf5_images: Path) -> None:
    with h5py.File(lift_hdf5_images, "r") as f:
        for demo in f["data"]:
            img = f[f"data/{demo}/obs/agentview_image"][0]
            assert img.shape == (32, 32, 3) and img.dtype == np.uint8
            _table_is_below(img)
            # the red cube lies on the table, below the top quarter (robot base, floor)
            red = (img[..., 0].astype(int) - img[..., 1:].max(-1)) > 60
            assert red.any() and np.argwhere(red)[:, 0].min() > img.shape[0] // 4


def test_render_matches_camera_obs(lift_env) -> None:
    env = make_env(default_env_args("Lift"), camera="agentview", image_size=48, seed=0)
    try:
        obs = env.reset(seed=2)
        lift_env.reset(seed=2)
        img = lift_env.render("agentview", 48, 48)  # env built without cameras renders on demand
        np.testing.assert_array_equal(img, obs["agentview_image"])
        _table_is_below(img)
    finally:
        env.close()


def test_task_descriptions() -> None:
    assert task_description("Lift") == "pick up the cube and lift it"
    assert task_description("NutAssemblySquare") == "fit the square nut onto the square peg"
    for name in ("Stack", "PickPlaceCan", "Door"):
        assert len(task_description(name).split()) >= 4
    assert task_description("PnPCounterToCab") == "pick and place counter to cab"  # unknown: split name


def test_empty_camera_list_drops_the_datasets_cameras() -> None:
    """A low-dim policy rolled out in an image dataset's env: no camera observations are rendered
    per step (camera=[]), yet `render()` still works for videos. Regression: the rollout worker
    used to pass None, which kept the dataset's cameras and made every step render."""
    env_args = default_env_args("Lift", cameras=("agentview",), image_size=32)
    with_cams = make_env(env_args)
    assert "agentview_image" in with_cams.reset(seed=0)
    with_cams.close()
    env = make_env(env_args, camera=[])
    try:
        obs = env.reset(seed=0)
        assert not [k for k in obs if k.endswith("_image")] and env.camera_names == []
        assert env.render("agentview", 16, 16).shape == (16, 16, 3)
    finally:
        env.close()



def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def test_hard_resets_do_not_grow_memory() -> None:
    """Each hard reset rebuilds the MuJoCo model and its offscreen render context; the old ones
    sit in reference cycles that the cyclic GC rarely visits, so rollout workers (offscreen
    renderer on, for videos or the Instructor's camera) grew ~320 MB per episode until the OOM
    killer came. robosuite's default renderer ("mjviewer") never called `_destroy_sim()` on a hard
    reset, so the old context was left to the GC; now it is freed and collected at the reset."""
    env = make_env(default_env_args("Lift"), camera=[], seed=0)  # a low-dim rollout worker's env
    try:
        assert env.env.hard_reset and env.env.has_offscreen_renderer
        env.reset(seed=0)
        env.reset(seed=1)  # warm the allocator
        before = _rss_mb()
        for seed in range(2, 6):
            env.reset(seed=seed)
        # the leak grew ~1,300 MB over 4 resets; inside the full suite's 2.7 GB process the
        # allocator's noise was 160 MB (measured in CI)
        assert _rss_mb() - before < 500, f"RSS grew {_rss_mb() - before:.0f} MB over 4 resets"
    finally:
        env.close()


def test_frames_stay_right_when_the_gc_runs_mid_episode() -> None:
    """Freeing an old render context wrecked the live one (robosuite frees GL objects in the
    current context): after the GC reached a previous episode's context, every frame was
    garbage, so guided rollouts of the same seeds differed. The GC runs here mid-episode."""
    import gc

    env = make_env(default_env_args("Lift"), camera=["agentview"], image_size=32, seed=0)
    action = np.array([0.3, 0.0, -0.2, 0.0, 0.0, 0.0, -1.0])

    def episode(collect_mid_episode: bool) -> list[np.ndarray]:
        frames = [env.reset(seed=0)["agentview_image"]]
        for t in range(6):
            if collect_mid_episode and t == 2:
                gc.collect()
            frames.append(env.step(action)[0]["agentview_image"])
        return frames

    try:
        first = episode(False)
        again = episode(True)
        assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    finally:
        env.close()


def test_hard_resets_leave_no_live_render_context_behind() -> None:
    """After any number of hard resets the only render context still holding GL objects is the
    live one (before the fix every old one did, until the GC freed it in the wrong context)."""
    import gc

    from robosuite.utils.binding_utils import MjRenderContext

    def contexts_with_gl_objects() -> list[MjRenderContext]:
        return [o for o in gc.get_objects()
                if isinstance(o, MjRenderContext) and getattr(getattr(o, "con", None), "offFBO", 0)]

    others = contexts_with_gl_objects()  # other tests' envs that are still open
    env = make_env(default_env_args("Lift"), camera=["agentview"], image_size=32, seed=0)
    try:
        for seed in range(3):
            env.reset(seed=seed)
        live = env.env.sim._render_context_offscreen
        stale = [o for o in contexts_with_gl_objects() if o is not live and not any(o is x for x in others)]
        assert not stale, f"{len(stale)} old render contexts still hold GL objects"
    finally:
        env.close()


def test_frames_of_the_same_seed_repeat_across_hard_resets() -> None:
    """With the old render context freed at reset (not by a later GC), an episode's frames are
    the same every time its seed is replayed in the same env (they were garbage after the fix
    that collected *after* the reset)."""
    env = make_env(default_env_args("Lift"), camera=["agentview"], image_size=32, seed=0)
    action = np.array([0.3, 0.0, -0.2, 0.0, 0.0, 0.0, -1.0])

    def episode() -> list[np.ndarray]:
        frames = [env.reset(seed=0)["agentview_image"]]
        frames += [env.step(action)[0]["agentview_image"] for _ in range(6)]
        return frames

    try:
        first, second, third = episode(), episode(), episode()
        assert all(np.array_equal(a, b) and np.array_equal(a, c) for a, b, c in zip(first, second, third, strict=True))
    finally:
        env.close()
