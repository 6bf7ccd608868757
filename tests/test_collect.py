"""Demo collection: robomimic's file format, determinism, worker invariance, atomic writes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl.data import schema

LOW_DIM = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


def _contents(path: Path) -> dict[str, object]:
    """Every dataset and attribute of a file except the collection date."""
    out: dict[str, object] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            for k, v in obj.attrs.items():
                if k != "date":
                    out[f"{name}@{k}"] = v

        f.visititems(visit)
    return out


def _assert_same(a: dict[str, object], b: dict[str, object]) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_layout_is_robomimic(lift_hdf5: Path) -> None:
    with h5py.File(lift_hdf5, "r") as f:
        data = f[schema.DATA_GROUP]
        demos = sorted(data, key=schema.demo_sort_key)
        assert demos == [f"demo_{i}" for i in range(4)]
        env_args = json.loads(data.attrs[schema.ATTR_ENV_ARGS])
        assert env_args["env_name"] == "Lift" and env_args["type"] == 1
        assert env_args["env_kwargs"]["controller_configs"]["type"] == "BASIC"
        assert data.attrs[schema.ATTR_TASK_DESCRIPTION] == "pick up the cube and lift it"
        assert data.attrs[schema.ATTR_TOTAL] == sum(data[d].attrs[schema.ATTR_NUM_SAMPLES] for d in demos)
        train = [x.decode() for x in f["mask/train"][()]]
        valid = [x.decode() for x in f["mask/valid"][()]]
        assert sorted(train + valid, key=schema.demo_sort_key) == demos and len(valid) == 1
        for d in demos:
            g = data[d]
            n = int(g.attrs[schema.ATTR_NUM_SAMPLES])
            assert "<mujoco" in g.attrs[schema.ATTR_MODEL_FILE]
            assert g["actions"].shape == (n, 7) and np.abs(g["actions"][()]).max() <= 1.0
            assert g["states"].shape[0] == n and g["rewards"].shape == (n,) and g["dones"].shape == (n,)
            assert g["dones"][-1] == 1 and g["rewards"][-1] == 1.0  # ends in success
            for key in LOW_DIM:
                assert g["obs"][key].shape[0] == n and g["next_obs"][key].shape[0] == n
                # next_obs[t] is obs[t + 1]
                np.testing.assert_allclose(g["next_obs"][key][:-1], g["obs"][key][1:])
            np.testing.assert_allclose(np.linalg.norm(g["obs"]["robot0_eef_quat"][()], axis=1), 1.0, atol=1e-6)
            assert g["obs"]["object"].shape[1] == 10
            phases = [p.decode() for p in g[schema.KEY_EXPERT_PHASE][()]]
            assert len(phases) == n
            firsts = [phases.index(p) for p in ("approach", "descend", "grasp", "lift")]
            assert firsts == sorted(firsts), phases


def test_robomimic_sequence_dataset_reads_it(lift_hdf5: Path) -> None:
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": list(LOW_DIM), "rgb": []}})
    ds = SequenceDataset(
        hdf5_path=str(lift_hdf5), obs_keys=LOW_DIM, dataset_keys=("actions", "rewards", "dones"),
        frame_stack=2, seq_length=10, pad_frame_stack=True, pad_seq_length=True, get_pad_mask=True,
        goal_mode=None, hdf5_cache_mode="low_dim", hdf5_use_swmr=True, hdf5_normalize_obs=False,
        filter_by_attribute="train", load_next_obs=True,
    )
    with h5py.File(lift_hdf5, "r") as f:
        train = [x.decode() for x in f["mask/train"][()]]
        n_train = sum(int(f[f"data/{d}"].attrs["num_samples"]) for d in train)
        first = f[f"data/{train[0]}/actions"][:10]
    assert len(ds) == n_train
    item = ds[0]
    assert item["actions"].shape == (11, 7) and item["obs"]["object"].shape == (11, 10)
    np.testing.assert_allclose(item["actions"][1:], first)  # index 0 is the padded frame-stack step


def test_states_replay_in_the_env(lift_hdf5: Path) -> None:
    """`states` + `model_file` restore the scene; the stored actions then reproduce the demo."""
    from guides_pl.envs.factory import make_env

    with h5py.File(lift_hdf5, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        g = f["data/demo_0"]
        states, actions, xml = g["states"][()], g["actions"][()], g.attrs["model_file"]
        eef = g["obs/robot0_eef_pos"][()]
    env = make_env(env_args)
    try:
        obs = env.reset_to({"model": xml, "states": states[0]})
        np.testing.assert_allclose(obs["robot0_eef_pos"], eef[0], atol=1e-6)
        np.testing.assert_allclose(env.get_state(), states[0])
        for a in actions:
            env.step(a)
        assert env.is_success()
        # a bare flattened state works too; robosuite samples step observations one physics
        # substep (2 ms) before the control step ends, as in robomimic's rollouts: ~0.3 mm apart
        obs = env.reset_to(states[5])
        np.testing.assert_allclose(obs["robot0_eef_pos"], eef[5], atol=1e-3)
    finally:
        env.close()


@pytest.mark.slow
def test_two_workers_write_the_same_file(lift_hdf5: Path, tmp_path: Path) -> None:
    """Same seed -> same content, whether collected inline or by two spawned workers."""
    from guides_pl.envs.collect import collect

    out = collect("Lift", 4, tmp_path / "lift_w2.hdf5", seed=0, workers=2, progress=False)
    _assert_same(_contents(lift_hdf5), _contents(out))


def test_seeds_give_different_varied_demos(lift_hdf5: Path) -> None:
    from guides_pl.envs.collect import episode_seed

    assert episode_seed(0, 0) != episode_seed(0, 1) != episode_seed(1, 0)
    with h5py.File(lift_hdf5, "r") as f:
        lengths = {int(f[f"data/demo_{i}"].attrs["num_samples"]) for i in range(4)}
        starts = [f[f"data/demo_{i}/obs/object"][0, :3] for i in range(4)]
        seeds = {int(f[f"data/demo_{i}"].attrs[schema.ATTR_EPISODE_SEED]) for i in range(4)}
    assert len(seeds) == 4 and len(lengths) > 1  # expert style varies, not only the cube pose
    assert min(np.linalg.norm(a - b) for i, a in enumerate(starts) for b in starts[i + 1:]) > 1e-3


def test_writer_leaves_nothing_on_error(tmp_path: Path) -> None:
    from guides_pl.data.hdf5_writer import RobomimicWriter

    out = tmp_path / "x.hdf5"
    with pytest.raises(ValueError, match="NaN"):
        with RobomimicWriter(out, {"env_name": "Lift", "type": 1, "env_kwargs": {}}, "t") as w:
            n = 3
            w.add_demo(np.zeros((n, 7)), {"a": np.zeros((n, 2))}, {"a": np.zeros((n, 2))}, np.zeros((n, 4)),
                       np.zeros(n), np.ones(n), model_file="")
            w.add_demo(np.full((n, 7), np.nan), {}, {}, np.zeros((n, 4)), np.zeros(n), np.ones(n))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_killed_collection_leaves_no_file(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "lift.hdf5"
    code = "import sys; from guides_pl.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "collect", "--task", "Lift", "--episodes", "50", "--out", str(out),
         "--no-progress"],
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while not any(p.name.startswith(".lift.hdf5.partial") for p in tmp_path.iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline, "collection never started"
            time.sleep(0.2)
        time.sleep(1.0)  # mid-way: demos are being written
        proc.send_signal(sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists()
    if sig == signal.SIGTERM:  # unwound cleanly: the temporary file is gone too
        assert proc.returncode == 130 and list(tmp_path.iterdir()) == []


def test_collection_modules_do_not_import_torch() -> None:
    """Workers import these; torch (and triton with it) must stay out of them."""
    code = ("import sys, guides_pl.envs.collect, guides_pl.envs.episode, guides_pl.envs.experts, "
            "guides_pl.data.hdf5_writer; sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_cli_same_seed_same_demos(lift_hdf5: Path, tmp_path: Path) -> None:
    """A fresh process-local collection with the fixture's seed reproduces its first demo exactly."""
    from guides_pl.envs.collect_cli import main

    out = tmp_path / "d" / "lift.hdf5"
    assert main(["--task", "Lift", "--episodes", "1", "--out", str(out), "--seed", "0", "--no-progress",
                 "--valid-fraction", "0", "--no-cache"]) == 0
    with h5py.File(out, "r") as f:
        assert list(f["data"]) == ["demo_0"] and len(f["mask/valid"]) == 0
    mine = {k: v for k, v in _contents(out).items() if k.startswith("data/demo_0")}
    ref = {k: v for k, v in _contents(lift_hdf5).items() if k.startswith("data/demo_0")}
    _assert_same(mine, ref)

    before = _contents(out)
    # every attempt fails within 5 steps: an error, and the existing file is left as it was
    assert main(["--task", "Lift", "--episodes", "1", "--out", str(out), "--horizon", "5", "--no-progress"]) == 1
    _assert_same(before, _contents(out))
    with pytest.raises(SystemExit):
        main(["--task", "Nope", "--episodes", "1", "--out", str(out)])
