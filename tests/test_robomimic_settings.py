"""A robomimic checkpoint keeps its run's training settings (issue 31): its epoch of
`epoch_every_n_steps` steps, the epochs the file trained, its optimizer and LR schedule; the
fine-tune's E / E_η and the seed's control arm use them. The `.pth` is written by robomimic 0.3's
own code path (tests/test_robomimic_import.py: config_factory → algo_factory → run_epoch →
TrainUtils.save_model). And `fit --ckpt_path` resumes old checkpoints, refusing robomimic's with
one line (issue 33)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from test_robomimic_import import robomimic_train

ROOT = Path(__file__).resolve().parents[1]


def _run_settings(config) -> None:
    """A robomimic run unlike the defaults: 50 steps an epoch, Adam with L2, a linear LR decay."""
    config.experiment.epoch_every_n_steps = 50
    config.train.num_epochs = 60
    optim = config.algo.optim_params.policy
    optim.optimizer_type = "adam"
    optim.regularization.L2 = 1e-3
    optim.learning_rate.initial = 3e-4
    optim.learning_rate.scheduler_type = "linear"
    optim.learning_rate.decay_factor = 0.5
    optim.learning_rate.epoch_schedule = [40]


@pytest.fixture(scope="module")
def robomimic_pth(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("robomimic") / "model_epoch_30.pth"
    return robomimic_train(lift_hdf5, out, steps=2, configure=_run_settings)


def test_the_base_reads_the_runs_epoch_optimizer_and_schedule(robomimic_pth: Path) -> None:
    from guides_pl.policies.base_checkpoint import read_base_checkpoint

    base = read_base_checkpoint(str(robomimic_pth))
    assert base.epochs_trained == 30  # model_epoch_30.pth, not the run's planned 60
    assert base.epoch_definition == {"kind": "gradient_steps", "steps": 50}
    assert base.metadata["global_step"] == 30 * 50
    hp = base.hparams
    assert (hp["optimizer"], hp["lr"], hp["weight_decay"]) == ("adam", 3e-4, 1e-3)
    assert (hp["lr_scheduler"], hp["lr_milestones"], hp["lr_decay_factor"]) == ("linear_epochs", [40], 0.5)
    assert hp["epoch_every_n_steps"] == 50 and base.module.hparams["epoch_every_n_steps"] == 50


def test_the_fine_tune_counts_the_bases_epochs_and_continues_its_optimizer(robomimic_pth: Path) -> None:
    import robomimic.utils.torch_utils as TorchUtils
    from robomimic.config import config_factory

    from guides_pl.guidance.finetune import GuidanceFinetune

    # "+10%": 3 epochs of the base's 50 steps (150 steps), not 3 of 100.
    tenth = GuidanceFinetune(base_ckpt=str(robomimic_pth), guidance="none", schedule_fraction=0.1)
    assert tenth.schedule.base_epochs == 30 and tenth.schedule.epochs == 3 and tenth.steps_per_epoch() == 50
    pac = GuidanceFinetune(base_ckpt=str(robomimic_pth), guidance="none")
    assert pac.schedule.base_epochs == 30 and pac.steps_per_epoch() == 50

    control = GuidanceFinetune(base_ckpt=str(robomimic_pth), guidance="none", trainable="all", optimizer="base",
                               schedule_fraction=0.1)
    out = control.configure_optimizers()
    opt, sched = out["optimizer"], out["lr_scheduler"]["scheduler"]
    assert type(opt) is torch.optim.Adam and opt.param_groups[0]["weight_decay"] == 1e-3
    # robomimic's own scheduler for the same settings, stepped per epoch as its Algo.on_epoch_end does
    config = config_factory("bc")
    with config.values_unlocked():
        _run_settings(config)
    theirs_opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=3e-4)
    theirs = TorchUtils.lr_scheduler_from_optim_params(config.algo.optim_params.policy, None, theirs_opt)
    for _ in range(30):
        theirs.step()
    for _ in range(3):  # the control arm's epochs continue the base's 30
        assert opt.param_groups[0]["lr"] == pytest.approx(theirs_opt.param_groups[0]["lr"], rel=1e-9)
        sched.step()
        theirs.step()


def _fit(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from guides_pl.cli import main

    rc = main(["fit", "--config", str(ROOT / "configs/policy/bc_transformer_cpu.yaml"), *argv,
               "--trainer.accelerator=cpu", "--trainer.logger=false", "--trainer.limit_val_batches=0",
               "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false"])
    return rc, capsys.readouterr().err


def test_a_robomimic_pth_given_to_ckpt_path_says_to_use_init_from(robomimic_pth: Path, lift_hdf5: Path,
                                                                 tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    rc, err = _fit(["--config", str(ROOT / "configs/data/lift_lowdim.yaml"), f"--data.init_args.paths={lift_hdf5}",
                    "--ckpt_path", str(robomimic_pth)], capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, err
    assert str(robomimic_pth) in lines[0] and "init_from" in lines[0] and "base_ckpt" in lines[0]
    assert "Traceback" not in err and "KeyError" not in err


def test_the_shipped_zoo_base_resumes_with_fit_ckpt_path(lift_hdf5: Path, tmp_path: Path, monkeypatch,
                                                         capsys) -> None:
    """Its hyper-parameters name `guides_pl.policies.modeling_bc_transformer.BCTransformerModule`,
    where the class was before it moved to `lightning_modules`."""
    shipped = ROOT / "model_zoo/files/lift-bct-base.ckpt"
    stored = torch.load(shipped, weights_only=True, map_location="cpu")
    assert stored["hyper_parameters"]["_class_path"] == "guides_pl.policies.modeling_bc_transformer.BCTransformerModule"
    ckpt = tmp_path / "lift-bct-base.ckpt"
    shutil.copy(shipped, ckpt)
    monkeypatch.chdir(tmp_path)
    rc, err = _fit(["--config", str(ROOT / "configs/data/lift_lowdim.yaml"), f"--data.init_args.paths={lift_hdf5}",
                    "--data.init_args.batch_size=4", f"--trainer.max_epochs={stored['epoch'] + 2}",
                    f"--trainer.default_root_dir={tmp_path / 'run'}", "--ckpt_path", str(ckpt)], capsys)
    assert rc == 0, err
    saved = sorted((tmp_path / "run").rglob("*.ckpt"))
    assert saved, "fit wrote no checkpoint"
    resumed = torch.load(saved[-1], weights_only=True, map_location="cpu")
    assert resumed["global_step"] == stored["global_step"] + 100  # one more robomimic epoch of 100 steps
    assert resumed["hyper_parameters"]["_class_path"] == "guides_pl.policies.lightning_modules.BCTransformerModule"


def test_a_module_trains_with_robomimics_adam_and_linear_decay() -> None:
    """What `init_from` of such a file continues with: `optimizer: adam`, `lr_scheduler:
    linear_epochs` step as robomimic's Adam and per-epoch `LinearLR` do."""
    from guides_pl.policies.lightning_modules import BCTransformerModule

    module = BCTransformerModule(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2),
                                 optimizer="adam", lr=3e-4, weight_decay=1e-3, lr_scheduler="linear_epochs",
                                 lr_milestones=[4], lr_decay_factor=0.5)
    module.build({"obs": {"robot0_eef_pos": [3]}, "action_dim": 7})
    out = module.configure_optimizers()
    opt, sched = out["optimizer"], out["lr_scheduler"]["scheduler"]
    assert type(opt) is torch.optim.Adam and out["lr_scheduler"]["interval"] == "epoch"
    theirs_opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=3e-4)
    theirs = torch.optim.lr_scheduler.LinearLR(theirs_opt, start_factor=1.0, end_factor=0.5, total_iters=4)
    for _ in range(6):
        assert opt.param_groups[0]["lr"] == pytest.approx(theirs_opt.param_groups[0]["lr"], rel=1e-9)
        sched.step()
        theirs.step()
    with pytest.raises(ValueError, match="optimizer must be one of"):
        BCTransformerModule(optimizer="sgd")
