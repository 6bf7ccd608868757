"""`guides-pl relabel-rollouts` (guides_pl.experiments.dagger): a tiny base policy's rollouts,
labelled by the expert oracle, written as a labeled robomimic HDF5 the Instructor trains on."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl.data import schema

HORIZON = 15


@pytest.fixture(scope="module")
def base_and_demos(tiny_guides_ckpt, lift_hdf5_images, tmp_path_factory) -> tuple[Path, Path, Path]:
    """(the tiny base checkpoint, its labeled low-dim demos, a labeled copy of the image demos)."""
    from guides_pl.instructor.label_cli import main as label_main

    guides, labeled = tiny_guides_ckpt
    demos = tmp_path_factory.mktemp("dagger") / "lift_img_labeled.hdf5"
    shutil.copy(lift_hdf5_images, demos)
    assert label_main(["--data", str(demos)]) == 0
    return guides.parent / "base.ckpt", labeled, demos


@pytest.fixture(scope="module")
def rollouts(base_and_demos, tmp_path_factory) -> tuple[Path, str]:
    from guides_pl.experiments.dagger import main

    base, labeled, _ = base_and_demos
    out = tmp_path_factory.mktemp("dagger_out") / "rollouts.hdf5"
    assert main(["--ckpt", str(base), "--like", str(labeled), "--episodes", "2", "--seed", "3",
                 "--horizon", str(HORIZON), "--camera", "agentview", "--image-size", "32",
                 "--out", str(out), "--quiet"]) == 0
    with h5py.File(labeled, "r") as f:
        labeler = f["data/demo_0/instructions"].attrs[schema.ATTR_LABELER]
    return out, labeler


def test_rollout_file_validates_with_images_and_labels_at_every_step(rollouts, base_and_demos):
    from guides_pl.data.validate import validate_file
    from guides_pl.instructor.demo_io import read_labels
    from guides_pl.zoo.download import sha256_of

    out, labeler = rollouts
    base, _, _ = base_and_demos
    meta = validate_file(out, rgb_keys=["agentview_image"], with_instructions=True)
    assert list(meta.demos) == ["demo_0", "demo_1"]
    with h5py.File(out, "r") as f:
        for i, name in enumerate(meta.demos):
            g = f["data"][name]
            n = int(g.attrs["num_samples"])
            assert 1 <= n <= HORIZON
            assert g["obs/agentview_image"].shape == (n, 32, 32, 3)
            assert g["obs/agentview_image"].dtype == np.uint8
            assert g["obs/agentview_image"][()].std() > 0  # a rendered frame, not a blank buffer
            assert g["instructions"].attrs[schema.ATTR_LABELER] == labeler
            assert g.attrs["source"] == "rollout"
            assert g.attrs["checkpoint_sha256"] == sha256_of(base)
            assert g.attrs["seed"] == 3 + i
            assert bool(g.attrs["success"]) in (True, False)
            cond, act, parsed = read_labels(out, name)
            assert len(cond) == len(act) == len(parsed) == n
            assert parsed.all() and all(act)  # the kinematic oracle labels every step


def test_stored_obs_is_what_the_policy_acted_on(rollouts, base_and_demos):
    """A fresh policy fed the stored observations takes the stored actions; each step's obs is the
    previous step's next_obs; the first image is the camera frame of the stored initial state,
    right side up as collected images are."""
    from guides_pl.envs.factory import make_env
    from guides_pl.evaluation.rollout_policy import from_checkpoint
    from guides_pl.evaluation.specs import env_args_from_dataset
    from guides_pl.evaluation.worker import seed_everything

    out, _ = rollouts
    base, _, _ = base_and_demos
    with h5py.File(out, "r") as f:
        g = f["data/demo_0"]
        obs = {k: g["obs"][k][()] for k in g["obs"]}
        next_eef = g["next_obs/robot0_eef_pos"][()]
        actions, state0, model = g["actions"][()], g["states"][0], g.attrs["model_file"]
    np.testing.assert_allclose(next_eef[:-1], obs["robot0_eef_pos"][1:])
    policy = from_checkpoint(str(base))
    policy.reset()
    seed_everything(3)  # the episode's seed: the policy samples its actions (torch RNG)
    replayed = np.stack([policy({k: v[t] for k, v in obs.items()}) for t in range(len(actions))])
    np.testing.assert_allclose(replayed, actions, atol=1e-6)
    with make_env(env_args_from_dataset(out), camera="agentview", image_size=32) as env:
        first = env.reset_to({"model": model, "states": state0})
    np.testing.assert_allclose(first["robot0_eef_pos"], obs["robot0_eef_pos"][0], atol=1e-6)
    # the same scene rendered twice matches to a few grey levels; upside down it would not
    diff = np.abs(first["agentview_image"].astype(int) - obs["agentview_image"][0].astype(int)).mean()
    flipped = np.abs(first["agentview_image"][::-1].astype(int) - obs["agentview_image"][0].astype(int)).mean()
    assert diff < 2.0 < flipped, (diff, flipped)


def test_labelling_does_not_perturb_the_rollout(base_and_demos):
    """The oracle's look-ahead restores the env: the policy takes the same actions with and
    without labelling, and visits the same states."""
    from guides_pl.experiments.dagger import EpisodeRelabeler, RelabelConfig

    base, labeled, _ = base_and_demos
    relabeler = EpisodeRelabeler(RelabelConfig(checkpoint=str(base), like=str(labeled), horizon=8,
                                               terminate_on_success=False))
    try:
        plain = relabeler.run(0, seed=5, label=False)
        labelled = relabeler.run(0, seed=5, label=True)
    finally:
        relabeler.close()
    assert plain.length == labelled.length == 8 and not plain.labels and len(labelled.labels) == 8
    # the oracle's resumed expert takes the episode's style (its seed), as a rollout's oracle and
    # the demos' experts do, not one style for every episode
    assert relabeler.oracle.style_seed == 5
    np.testing.assert_array_equal(np.stack(plain.actions), np.stack(labelled.actions))
    np.testing.assert_array_equal(np.stack(plain.states), np.stack(labelled.states))


def test_instructor_datamodule_loads_demos_and_rollouts(rollouts, base_and_demos):
    from guides_pl.instructor.dataset import InstructorDataModule

    out, _ = rollouts
    _, _, demos = base_and_demos
    dm = InstructorDataModule([str(demos), str(out)], image_key="agentview_image", batch_size=4)
    dm.setup("fit")
    files = {}
    for ds in (*dm.train_set.datasets, *(dm.val_set.datasets if hasattr(dm.val_set, "datasets") else [dm.val_set])):
        files[ds.path.name] = files.get(ds.path.name, 0) + len(ds)
    assert files.get(demos.name, 0) > 0 and files.get(out.name, 0) > 0
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"][0].shape == (32, 32, 3) and batch["answer"][0]


def test_bad_input_is_a_clear_error(base_and_demos, tmp_path, capsys):
    from guides_pl.experiments.dagger import main

    base, _, _ = base_and_demos
    assert main(["--ckpt", str(tmp_path / "missing.ckpt"), "--out", str(tmp_path / "o.hdf5")]) == 2
    assert "missing.ckpt" in capsys.readouterr().err
    assert main(["--ckpt", str(base), "--like", str(tmp_path / "no.hdf5"), "--out", str(tmp_path / "o.hdf5")]) == 2
    assert "no.hdf5" in capsys.readouterr().err
    assert not (tmp_path / "o.hdf5").exists()


# -- a DAgger round on the guided policy's states: `--entry guided` -------------------------------
FILES = Path(__file__).resolve().parents[1] / "model_zoo" / "files"
GUIDED = {"source": "instructor", "instructor": {"checkpoint": str(FILES / "lift-instructor-tiny.tar.gz"),
                                                 "camera": "agentview"},
          "gate": "phi", "tau_sim": 0.999, "image_size": 32}


def test_guided_policy_states_are_relabelled_without_perturbing_the_rollout(base_and_demos):
    """The shipped Lift GUIDES policy, guided by its Instructor (camera rendered through the env),
    acts the same with and without the oracle labelling each step; the Instructor is asked."""
    from guides_pl.experiments.dagger import EpisodeRelabeler, RelabelConfig

    _, labeled, _ = base_and_demos
    relabeler = EpisodeRelabeler(RelabelConfig(checkpoint=str(FILES / "lift-bct-guides.ckpt"), like=str(labeled),
                                               horizon=8, terminate_on_success=False, entry="guided",
                                               options=GUIDED))
    try:
        assert relabeler.policy.lazy_cameras == ("agentview",)
        plain = relabeler.run(0, seed=5, label=False)
        queries = relabeler.policy.episode_stats()["instructor_queries"]
        labelled = relabeler.run(0, seed=5, label=True)
    finally:
        relabeler.close()
    assert queries >= 1 and len(labelled.labels) == 8 and all(x.parsed for x in labelled.labels)
    np.testing.assert_array_equal(np.stack(plain.actions), np.stack(labelled.actions))
    np.testing.assert_array_equal(np.stack(plain.states), np.stack(labelled.states))


def test_guided_relabel_cli_writes_the_guided_checkpoint(base_and_demos, tmp_path):
    import json

    from guides_pl.data.validate import validate_file
    from guides_pl.experiments.dagger import main
    from guides_pl.zoo.download import sha256_of

    _, labeled, _ = base_and_demos
    opts = tmp_path / "guided.yaml"
    opts.write_text(json.dumps(GUIDED))
    out = tmp_path / "guided_rollouts.hdf5"
    ckpt = FILES / "lift-bct-guides.ckpt"
    assert main(["--ckpt", str(ckpt), "--entry", "guided", "--options", str(opts), "--like", str(labeled),
                 "--episodes", "1", "--seed", "7", "--horizon", "6", "--out", str(out), "--quiet"]) == 0
    validate_file(out, rgb_keys=["agentview_image"], with_instructions=True)
    with h5py.File(out, "r") as f:
        assert f["data/demo_0"].attrs["checkpoint_sha256"] == sha256_of(ckpt)
        assert json.loads(f["data"].attrs["relabel_config"])["options"]["source"] == "instructor"


def test_bad_guided_options_are_clear_errors(base_and_demos, tmp_path, capsys):
    from guides_pl.experiments.dagger import main

    base, _, _ = base_and_demos
    out = tmp_path / "o.hdf5"
    common = ["--ckpt", str(base), "--out", str(out)]
    assert main([*common, "--options", "{not json"]) == 2
    assert "--options" in capsys.readouterr().err
    assert main([*common, "--options", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml: no such file" in capsys.readouterr().err
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    assert main([*common, "--options", str(tmp_path / "list.yaml")]) == 2
    assert "expected a mapping" in capsys.readouterr().err
    (tmp_path / "bad.yaml").write_text("source: [unclosed\n")
    assert main([*common, "--options", str(tmp_path / "bad.yaml")]) == 2
    assert "bad.yaml: not valid YAML/JSON" in capsys.readouterr().err
    assert main([*common, "--entry", "no_such_entry"]) == 2
    assert "no_such_entry" in capsys.readouterr().err
    assert main([*common, "--entry", "no_such_module:f"]) == 2
    assert "no_such_module" in capsys.readouterr().err
    assert not out.exists()
