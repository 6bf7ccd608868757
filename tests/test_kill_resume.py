"""Kill and resume for real: `guides-pl fit | collect | label` in a subprocess, SIGKILLed mid-run.

`fit`: killed at a seeded-random moment after its first checkpoint, resumed with
`--ckpt_path last.ckpt`, it must end with the weights, optimizer and schedule of an uninterrupted
run of the same seed, bit for bit (CPU). `collect` / `label`: a kill leaves the target file as it
was (or absent), and the same command run again finishes the job with a valid file.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
import torch

CLI = "import sys; from guides_pl.cli import main; sys.exit(main(sys.argv[1:]))"
LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "WANDB_MODE": "disabled",
       "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONHASHSEED": "0"}


def _cmd(*args: str | Path) -> list[str]:
    return [sys.executable, "-c", CLI, *map(str, args)]


def _run(args: list[str], log: Path, timeout: float = 300) -> None:
    with open(log, "w") as out:
        rc = subprocess.run(args, env=ENV, stdout=out, stderr=subprocess.STDOUT, timeout=timeout).returncode
    assert rc == 0, log.read_text()[-3000:]


def _kill_when(args: list[str], log: Path, ready, delay: float, timeout: float = 300) -> None:
    """Start `args`, wait until `ready()` is true, sleep `delay` s, SIGKILL it; the process must
    still have been running (else the test proved nothing: lengthen the job)."""
    with open(log, "w") as out:
        proc = subprocess.Popen(args, env=ENV, stdout=out, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + timeout
            while not ready():
                assert proc.poll() is None, f"exited ({proc.returncode}) before the kill point:\n{log.read_text()[-3000:]}"
                assert time.monotonic() < deadline, "kill point never reached"
                time.sleep(0.02)
            time.sleep(delay)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"finished before the kill (rc {proc.returncode}): lengthen the run"


def _assert_same_training_state(a_path: Path, b_path: Path) -> dict:
    a, b = torch.load(a_path, weights_only=True), torch.load(b_path, weights_only=True)
    assert (a["epoch"], a["global_step"]) == (b["epoch"], b["global_step"])
    assert a["state_dict"].keys() == b["state_dict"].keys()
    diff = [k for k in a["state_dict"] if not torch.equal(a["state_dict"][k], b["state_dict"][k])]
    assert not diff, f"weights differ after resume: {diff}"
    oa, ob = a["optimizer_states"][0], b["optimizer_states"][0]
    assert oa["param_groups"] == ob["param_groups"]
    for sa, sb in zip(oa["state"].values(), ob["state"].values(), strict=True):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert a.get("lr_schedulers") == b.get("lr_schedulers")
    return b


def _fit_config(path: Path, model: str, data: Path, max_epochs: int, filters: bool = True) -> Path:
    split = "" if filters else "    train_filter_key: null\n    valid_filter_key: null\n"
    path.write_text(f"""\
seed_everything: 0
model:
{model}
data:
  class_path: guides_pl.data.RobomimicDataModule
  init_args:
    paths: {data}
    obs_keys: [{", ".join(LOW_DIM)}]
    frame_stack: 4
    seq_length: 1
    batch_size: 8
{split}trainer:
  accelerator: cpu
  devices: 1
  max_epochs: {max_epochs}
  logger: false
  enable_progress_bar: false
  enable_model_summary: false
  limit_val_batches: 1
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        filename: "epoch={{epoch}}"
        auto_insert_metric_name: false
        every_n_epochs: 1
        save_top_k: -1
        save_last: true
""")
    return path


def _kill_and_resume_fit(cfg: Path, tmp: Path, seed: int, max_delay: float) -> tuple[Path, Path]:
    """(last.ckpt of an uninterrupted run, last.ckpt of a killed-and-resumed run)."""
    straight, killed = tmp / "straight", tmp / "killed"
    # The reference run goes on beside the one to kill (process start-up is most of the time).
    with open(tmp / "straight.log", "w") as log:
        ref = subprocess.Popen(_cmd("fit", "--config", cfg, "--trainer.default_root_dir", straight), env=ENV,
                               stdout=log, stderr=subprocess.STDOUT)
        try:
            ckpts = killed / "checkpoints"
            delay = random.Random(seed).uniform(0.0, max_delay)
            _kill_when(_cmd("fit", "--config", cfg, "--trainer.default_root_dir", killed), tmp / "killed.log",
                       lambda: ckpts.is_dir() and any(ckpts.glob("*.ckpt")), delay)
            assert ref.wait(timeout=300) == 0, (tmp / "straight.log").read_text()[-3000:]
        finally:
            if ref.poll() is None:
                ref.kill()
                ref.wait()
    last = ckpts / "last.ckpt"
    stopped_at = torch.load(last, weights_only=True)["epoch"]
    _run(_cmd("fit", "--config", cfg, "--trainer.default_root_dir", killed, "--ckpt_path", last), tmp / "resumed.log")
    final = torch.load(straight / "checkpoints" / "last.ckpt", weights_only=True)["epoch"]
    assert stopped_at < final, (stopped_at, final)  # killed mid-run, after a checkpoint
    return straight / "checkpoints" / "last.ckpt", last


BC = """\
  class_path: guides_pl.policies.lightning_modules.BCTransformerModule
  init_args:
    config: {context_length: 4, embed_dim: 16, num_layers: 1, num_heads: 2}
    lr: 1.0e-3
    lr_scheduler: cosine
    lr_warmup_steps: 2
    epoch_every_n_steps: 5"""


@pytest.mark.slow
def test_fit_killed_after_a_checkpoint_resumes_bit_exact(lift_hdf5: Path, tmp_path: Path) -> None:
    # Dropout 0.1 (the config default), a cosine LR schedule and a shuffling loader: resume must
    # restore RNG, optimizer, scheduler and sampler state to match.
    cfg = _fit_config(tmp_path / "bc.yaml", BC, lift_hdf5, max_epochs=30)
    a, b = _kill_and_resume_fit(cfg, tmp_path, seed=11, max_delay=1.5)
    resumed = _assert_same_training_state(a, b)
    assert resumed["global_step"] == 150 and resumed["guides_pl"]["epochs_trained"] == 30


@pytest.mark.slow
def test_guidance_finetune_killed_resumes_its_schedule_bit_exact(tiny_guides_ckpt: tuple[Path, Path],
                                                                 tmp_path: Path) -> None:
    _, labeled = tiny_guides_ckpt
    base = labeled.parent / "base.ckpt"  # 1 epoch of 3 steps
    # The PAC rule with E = 150: E_eta = ceil(|eta|/|theta| * 150). The Trainer's max_epochs (500)
    # is overruled by FollowGuidanceSchedule, on the first run and on resume. ψ's dropout draws
    # from the global RNG, which GuidanceFinetune did not checkpoint (found here, fixed).
    model = f"""\
  class_path: guides_pl.guidance.finetune.GuidanceFinetune
  init_args:
    base_ckpt: {base}
    aem: {{d_aem: 8, dropout: 0.1}}
    lr: 1.0e-3
    base_epochs: 150
    eta_budget: null"""
    cfg = _fit_config(tmp_path / "guides.yaml", model, labeled, max_epochs=500, filters=False)
    a, b = _kill_and_resume_fit(cfg, tmp_path, seed=12, max_delay=1.0)
    resumed = _assert_same_training_state(a, b)
    schedule = resumed["guides_pl"]["schedule"]
    assert schedule["rule"] == "pac" and schedule["base_epochs"] == 150 and schedule["clamped"] is None
    assert schedule == torch.load(a, weights_only=True)["guides_pl"]["schedule"]
    assert resumed["guides_pl"]["epochs_trained"] == schedule["epochs"] > 1
    assert resumed["global_step"] == 3 * schedule["epochs"]  # the base's epoch: 3 gradient steps


def _visible(folder: Path) -> list[str]:
    """Files a user sees."""
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))


def _hidden(folder: Path) -> list[str]:
    """Hidden files: temp files of writers (a killed one's must be gone after a rerun)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _valid_collection(path: Path, n_demos: int) -> None:
    from guides_pl.data.validate import validate_file

    meta = validate_file(path, obs_keys=LOW_DIM)
    assert len(meta.demos) == n_demos


@pytest.mark.slow
def test_collect_killed_keeps_the_old_file_and_a_rerun_finishes(lift_hdf5: Path, tmp_path: Path) -> None:
    out = tmp_path / "lift.hdf5"
    shutil.copy(lift_hdf5, out)  # an earlier collection under the same name
    before = _sha256(out)
    # --no-cache: a cached collection of the same arguments would finish before the kill point
    args = _cmd("collect", "--task", "Lift", "--episodes", "5", "--out", out, "--seed", "3", "--no-progress",
                "--no-cache")
    partial = lambda: any(p.name.startswith(".lift.hdf5.partial") for p in tmp_path.iterdir())  # noqa: E731
    _kill_when(args, tmp_path / "killed.log", partial, random.Random(13).uniform(0.2, 1.5))
    assert _sha256(out) == before  # the old file is intact, never half-replaced
    _valid_collection(out, 4)
    _run(args, tmp_path / "rerun.log")
    _valid_collection(out, 5)
    assert _sha256(out) != before
    assert _visible(tmp_path) == ["killed.log", "lift.hdf5", "rerun.log"]
    assert _hidden(tmp_path) == []  # the rerun removed the killed writer's temp file


def _many_demos(src: Path, dst: Path, copies: int) -> Path:
    """`src`'s demos repeated `copies` times (a file big enough to kill `label` while it writes)."""
    with h5py.File(src, "r") as fi, h5py.File(dst, "w") as fo:
        for k, v in fi.attrs.items():
            fo.attrs[k] = v
        data = fo.create_group("data")
        for k, v in fi["data"].attrs.items():
            data.attrs[k] = v
        names = list(fi["data"])
        for c in range(copies):
            for n in names:
                fi.copy(fi["data"][n], data, name=f"demo_{c * len(names) + int(n.split('_')[1])}")
        data.attrs["total"] = int(fi["data"].attrs["total"]) * copies
    return dst


@pytest.mark.slow
def test_label_killed_while_writing_keeps_the_file_and_a_rerun_finishes(lift_hdf5: Path, tmp_path: Path) -> None:
    from guides_pl.data.validate import validate_file
    from guides_pl.instructor.demo_io import read_labels

    data = _many_demos(lift_hdf5, tmp_path / "lift.hdf5", copies=100)
    before = _sha256(data)
    args = _cmd("label", "--data", data, "--labeler", "kinematic")
    temp = lambda: any(p.name.startswith(".lift.hdf5.") and p.suffix == ".tmp" for p in tmp_path.iterdir())  # noqa: E731
    # Killed while the labeled copy is being written: the worst moment for a non-atomic writer.
    _kill_when(args, tmp_path / "killed.log", temp, random.Random(14).uniform(0.0, 0.5))
    assert _sha256(data) == before
    assert read_labels(data, "demo_0") is None
    _run(args, tmp_path / "rerun.log")
    meta = validate_file(data, obs_keys=LOW_DIM, with_instructions=True)
    assert len(meta.demos) == 400
    labels = read_labels(data, "demo_399")
    assert labels is not None and labels[2].all()
    assert _visible(tmp_path) == ["killed.log", "lift.hdf5", "rerun.log"]
    assert _hidden(tmp_path) == []  # the rerun removed the killed writer's temp file
