"""The Instructor's text path: every label it trains on comes back out of its tokenizer unchanged.

Before this check the headline Instructor's word-level vocabulary lacked "moving", "forward",
"back", "left" and "right": every direction clause of a `--directions` label decoded to
"... open, and." and a phase-verb metric could not see it."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
import yaml

from guides_pl.instructor.demo_io import demo_names, read_labels
from guides_pl.instructor.label_cli import main as label_main
from guides_pl.instructor.labelers import OBJECT_SPECS, KinematicLabeler
from guides_pl.instructor.models import build_tiny_tokenizer, default_corpus
from guides_pl.instructor.parser import parse_instruction
from guides_pl.instructor.prompt import format_answer
from guides_pl.instructor.vocabulary import LabelVocabularyError, check_round_trip, round_trip

ROOT = Path(__file__).resolve().parents[1]
LABELERS = {"kinematic-v1": [], "kinematic-v1-dir": ["--directions"]}


def _labeled_copy(src: Path, dst: Path, labeler: str) -> Path:
    shutil.copy(src, dst)
    assert label_main(["--data", str(dst), *LABELERS[labeler]]) == 0
    return dst


def _stored_labels(path: Path) -> set[tuple[str, str]]:
    with h5py.File(path, "r") as f:
        names = demo_names(f)
    pairs: set[tuple[str, str]] = set()
    for n in names:
        cond, act, ok = read_labels(path, n)
        pairs |= {(c, a) for c, a, k in zip(cond, act, ok, strict=True) if k}
    return pairs


def test_default_vocabulary_says_every_kinematic_next_action() -> None:
    tok = build_tiny_tokenizer(default_corpus())
    cond = "The gripper is open and far from the cube."
    for spec in OBJECT_SPECS.values():
        for action in KinematicLabeler.action_texts(spec):
            assert round_trip(tok, format_answer(cond, action))[1] == action
    # the audit's example, which used to come back as "... open, and."
    action = "Approach the red cube with the gripper open, moving forward and right."
    assert round_trip(tok, format_answer(cond, action))[1] == action


def test_check_names_the_file_and_the_lost_word() -> None:
    tok = build_tiny_tokenizer(default_corpus())
    answer = format_answer("The gripper is open.", "Approach the cube, moving diagonally.")
    with pytest.raises(LabelVocabularyError, match=r"demos\.hdf5: .*'diagonally'"):
        check_round_trip(tok, {"demos.hdf5": [answer]})
    with pytest.raises(LabelVocabularyError, match="max_new_tokens"):
        check_round_trip(tok, {"demos.hdf5": [format_answer("The gripper is open.", "Lift the cube vertically.")]},
                         max_new_tokens=5)


def _fit(module, paths: list[Path]):  # noqa: ANN001, ANN202
    import lightning.pytorch as pl

    from guides_pl.instructor.dataset import InstructorDataModule

    dm = InstructorDataModule(data_path=[str(p) for p in paths], image_key=None, batch_size=8, stride=8)
    trainer = pl.Trainer(max_steps=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    return trainer


def test_fit_builds_the_vocabulary_from_the_training_labels(lift_hdf5: Path, tmp_path: Path) -> None:
    """A label word outside every shipped phrase: `fit` (vocab_from None) learns to say it; a
    vocabulary fixed from other files makes `fit` refuse before the first step."""
    from guides_pl.instructor.module import InstructorModule

    data = _labeled_copy(lift_hdf5, tmp_path / "odd.hdf5", "kinematic-v1-dir")
    plain = _labeled_copy(lift_hdf5, tmp_path / "plain.hdf5", "kinematic-v1")
    with h5py.File(data, "r+") as f:
        ds = f["data/demo_0/instructions/next_action"]
        ds[0] = "Approach the cube diagonally, moving forward."
    module = InstructorModule(max_new_tokens=48)
    _fit(module, [data])
    tok = module.processor.tokenizer
    for cond, act in _stored_labels(data):
        assert round_trip(tok, format_answer(cond, act))[:2] == (cond, act)
    # the trained vocabulary travels with the checkpoint and is restored on load
    trainer = _fit(module, [data])
    trainer.save_checkpoint(tmp_path / "instructor.ckpt")
    loaded = InstructorModule.load_from_checkpoint(tmp_path / "instructor.ckpt", weights_only=False)
    assert loaded.processor.tokenizer.get_vocab() == tok.get_vocab()

    with pytest.raises(LabelVocabularyError, match=r"odd\.hdf5: .*'diagonally'"):
        _fit(InstructorModule(vocab_from=[str(plain)], max_new_tokens=48), [data])


# Labels as people and other labelers write them: apostrophes, hyphens, decimals, units, quotes.
# The old word-level tokenizer split them off with spaces ("can ' s", "3. 5"), so `fit` refused
# labels its own vocabulary had been built from.
FOREIGN_LABELS = [
    ("The end-effector is 3.5 cm above the can's top.", "Move down 2 cm; then close the gripper."),
    ("Gripper: open (fully)!", "Lift the cube -- slowly, to z=0.9?"),
    ("The gripper is near the red/green block.", "Re-grasp the block, keeping it level at 45° yaw."),
    ("Der Greifer ist offen, café.", 'Approach the "milk" carton, 10-15 cm/s.'),
]


def test_a_vocabulary_built_from_labels_says_them_as_written() -> None:
    answers = [format_answer(c, a) for c, a in FOREIGN_LABELS]
    tok = build_tiny_tokenizer(default_corpus() + answers)
    for (cond, act), answer in zip(FOREIGN_LABELS, answers, strict=True):
        assert round_trip(tok, answer)[:2] == (cond, act)
    assert check_round_trip(tok, {"foreign.hdf5": answers}) == len(answers)


def test_fit_trains_on_labels_with_punctuation_it_did_not_write(lift_hdf5: Path, tmp_path: Path) -> None:
    """`fit` accepts labels it has never seen the like of, and every answer it trained on comes
    back out of the tokenizer as written."""
    from guides_pl.instructor.module import InstructorModule
    from guides_pl.instructor.vocabulary import answers_by_file

    data = _labeled_copy(lift_hdf5, tmp_path / "foreign.hdf5", "kinematic-v1")
    with h5py.File(data, "r+") as f:
        cond = f["data/demo_0/instructions/condition"]
        act = f["data/demo_0/instructions/next_action"]
        for i in range(len(act)):  # the data module samples every 8th step: each label on some
            cond[i], act[i] = FOREIGN_LABELS[(i // 8) % len(FOREIGN_LABELS)]
    module = InstructorModule(max_new_tokens=48)
    trainer = _fit(module, [data])
    dm = trainer.datamodule
    trained = [a for texts in answers_by_file([dm.train_set, dm.val_set]).values() for a in texts]
    assert {format_answer(c, a) for c, a in FOREIGN_LABELS} <= set(trained)
    tok = module.processor.tokenizer
    for answer in set(trained):
        want = parse_instruction(answer)
        assert round_trip(tok, answer)[:2] == (want.condition, want.next_action)


def test_the_prompts_task_words_join_the_vocabulary(lift_hdf5: Path, tmp_path: Path) -> None:
    """A task description's words reach the prompt: before, "stack" (and any word of a task no
    labeler names) became `<unk>`, so a multi-task Instructor could not tell such tasks apart."""
    from guides_pl.data import schema
    from guides_pl.instructor.module import InstructorModule
    from guides_pl.instructor.vocabulary import labels_corpus, unsaid_words

    tasks = {"stack.hdf5": "Stack the red cube on the green cube.", "nut.hdf5": "Fit the square nut onto its peg."}
    files = []
    for name, task in tasks.items():
        path = _labeled_copy(lift_hdf5, tmp_path / name, "kinematic-v1")
        with h5py.File(path, "r+") as f:
            f["data"].attrs[schema.ATTR_TASK_DESCRIPTION] = task
        files.append(path)
    assert unsaid_words(build_tiny_tokenizer(default_corpus()), tasks["stack.hdf5"]) == ["Stack"]
    module = InstructorModule(max_new_tokens=48)
    _fit(module, files)
    for task in tasks.values():
        assert unsaid_words(module.processor.tokenizer, task) == []
    # vocab_from reads the task descriptions of its files too; a fixed vocabulary without a task
    # word trains (the prompt is not a target) but says which word the prompt loses
    assert tasks["nut.hdf5"] in labels_corpus([files[1]])
    with pytest.warns(UserWarning, match=r"without 'Stack'"):
        _fit(InstructorModule(vocab_from=[str(files[1])], max_new_tokens=48), [files[0]])


def test_fit_command_refuses_an_unreproducible_label_in_one_line(lift_hdf5: Path, tmp_path: Path) -> None:
    data = _labeled_copy(lift_hdf5, tmp_path / "odd.hdf5", "kinematic-v1")
    plain = _labeled_copy(lift_hdf5, tmp_path / "plain.hdf5", "kinematic-v1")
    with h5py.File(data, "r+") as f:
        f["data/demo_1/instructions/next_action"][2] = "Lift the cube gingerly."
    cmd = [sys.executable, "-m", "guides_pl.cli", "fit", "--config", str(ROOT / "configs/instructor/tiny_lift.yaml"),
           "--data.init_args.data_path", str(data), "--data.init_args.image_key", "null",
           f"--model.init_args.vocab_from=[{plain}]", "--model.init_args.save_dir", "null",
           "--trainer.max_steps", "1", "--trainer.default_root_dir", str(tmp_path / "runs")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    err = [line for line in proc.stderr.splitlines() if "gingerly" in line]
    assert len(err) == 1 and "odd.hdf5" in err[0], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def _shipped_configs() -> list[Path]:
    """Every shipped Instructor config whose model builds offline: the tiny VLM, or a saved tiny
    Instructor (the DAgger configs). `lora_qwen2vl.yaml` names a Hub VLM and needs a download."""
    out = []
    for p in sorted((ROOT / "configs/instructor").glob("*.yaml")):
        name = yaml.safe_load(p.read_text())["model"]["init_args"].get("model_name_or_path")
        if name is None or str(name).startswith("runs/instructor/"):
            out.append(p)
    return out


@pytest.fixture(scope="module")
def three_task_files(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    """Lift, StackNarrow and PickPlaceCanNarrow demos, each labeled by each kinematic labeler."""
    from guides_pl.envs.collect import collect

    root = tmp_path_factory.mktemp("three_tasks")
    raw = {"lift": lift_hdf5}
    for task in ("StackNarrow", "PickPlaceCanNarrow"):
        raw[task] = collect(task=task, n_episodes=1, out_path=root / f"{task}.hdf5", seed=0, workers=1, progress=False)
    return {lab: [_labeled_copy(p, root / f"{k}_{lab}.hdf5", lab) for k, p in raw.items()] for lab in LABELERS}


@pytest.mark.slow
@pytest.mark.parametrize("labeler", sorted(LABELERS))
@pytest.mark.parametrize("config", _shipped_configs(), ids=lambda p: p.stem)
def test_every_shipped_config_round_trips_every_label(config: Path, labeler: str, three_task_files, tmp_path: Path,
                                                      tmp_path_factory: pytest.TempPathFactory) -> None:
    from guides_pl.instructor.module import InstructorModule

    files = three_task_files[labeler]
    args = dict(yaml.safe_load(config.read_text())["model"]["init_args"])
    args["save_dir"] = None
    if args.get("model_name_or_path"):  # a DAgger config starts from a saved headline Instructor
        headline = dict(yaml.safe_load((ROOT / "configs/instructor/tiny_headline.yaml").read_text())["model"]["init_args"])
        headline["save_dir"] = str(tmp_path / "headline")
        _fit(InstructorModule(**headline), files)
        args["model_name_or_path"] = str(tmp_path / "headline")
    module = InstructorModule(**args)
    _fit(module, files)
    tok = module.processor.tokenizer
    n = 0
    for path in files:
        for cond, act in _stored_labels(path):
            assert round_trip(tok, format_answer(cond, act))[:2] == (cond, act), (config.name, path.name)
            n += 1
    assert n > 10


def test_validation_reports_the_whole_answer_beside_the_phase_verb(lift_hdf5: Path, tmp_path: Path) -> None:
    """`val/verb_acc` alone hid the lost direction clauses (issue 30): validation logs the
    whole-text accuracy too, which can never exceed the verb's."""
    import lightning.pytorch as pl

    from guides_pl.instructor.dataset import InstructorDataModule
    from guides_pl.instructor.module import InstructorModule

    data = _labeled_copy(lift_hdf5, tmp_path / "dir.hdf5", "kinematic-v1-dir")
    module = InstructorModule(max_new_tokens=48, val_generate_batches=1)
    dm = InstructorDataModule(data_path=[str(data)], image_key=None, batch_size=8, stride=8, val_fraction=0.5)
    trainer = pl.Trainer(max_epochs=1, limit_train_batches=1, accelerator="cpu", logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         limit_val_batches=1, num_sanity_val_steps=0)
    trainer.fit(module, datamodule=dm)
    m = trainer.callback_metrics
    assert {"val/verb_acc", "val/exact_acc"} <= set(m), sorted(m)
    assert 0.0 <= float(m["val/exact_acc"]) <= float(m["val/verb_acc"]) <= 1.0
