"""benchmarks/convergence.py: success and validation loss at several points of a training run."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("convergence", ROOT / "benchmarks" / "convergence.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_points_spread_over_the_schedule() -> None:
    tool = _tool()
    items = [{"epochs_trained": e, "global_step": 10 * e, "name": f"e{e}"} for e in range(1, 11)]
    items.append({"epochs_trained": 10, "global_step": 100, "name": "last"})  # last.ckpt duplicates epoch 10
    # evenly spread, and the point at 80% of the schedule (epoch 8) that the convergence rule reads
    assert [x["epochs_trained"] for x in tool.select_points(items, 4)] == [1, 4, 7, 8, 10]
    assert len(tool.select_points(items, None)) == 10 and tool.select_points(items, 1)[0]["epochs_trained"] == 10
    with pytest.raises(ValueError, match="not a directory"):
        tool.find_checkpoints(ROOT / "no-such-run")


@pytest.mark.slow
def test_convergence_of_a_tiny_run(lift_hdf5: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import ModelCheckpoint

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    pl.seed_everything(0)
    run = tmp_path / "run"
    dm = RobomimicDataModule(str(lift_hdf5), frame_stack=4, batch_size=16)  # mask/train, mask/valid (1 demo)
    base = BCTransformerModule(config={"embed_dim": 32, "num_layers": 1, "num_heads": 2, "context_length": 4},
                               epoch_every_n_steps=2)
    ckpt_cb = ModelCheckpoint(dirpath=str(run / "checkpoints"), filename="epoch={epoch}", auto_insert_metric_name=False,
                              every_n_epochs=1, save_top_k=-1, save_last=True)
    pl.Trainer(max_epochs=4, accelerator="cpu", logger=False, callbacks=[ckpt_cb], enable_progress_bar=False,
               enable_model_summary=False).fit(base, dm)
    out = tmp_path / "out" / "conv"
    assert _tool().main(["--run", str(run), "--points", "4", "--episodes", "2", "--horizon", "8", "--seed", "1000",
                         "--workers", "0", "--out", str(out)]) == 0
    curve = json.loads(out.with_suffix(".json").read_text())
    rows = curve["points"]
    assert [r["epochs_trained"] for r in rows] == [1, 2, 3, 4] and curve["checkpoints_available"] == 5
    assert all(r["episodes"] == 2 and set(r["outcomes"]) == {"1000", "1001"} for r in rows)
    losses = [r["val_loss"] for r in rows]
    assert all(isinstance(x, float) for x in losses) and len(set(losses)) == 4  # a different model at each point
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    assert "| 4 | 8 | " in capsys.readouterr().out


def test_lightning_cli_keys_are_not_data_module_arguments() -> None:
    """A base trained by `guides-pl fit` records LightningCLI's `_class_path` in its
    datamodule_hyper_parameters; passing it on raised TypeError after the first point's rollouts."""
    from guides_pl.data import RobomimicDataModule

    hp = {"_class_path": "guides_pl.data.RobomimicDataModule", "_instantiator": "x", "paths": ["a.hdf5"],
          "frame_stack": 10}
    args = _tool().datamodule_args(hp)
    assert args == {"paths": ["a.hdf5"], "frame_stack": 10}
    RobomimicDataModule(**args)  # accepted (no file is opened before setup)
    assert _tool().datamodule_args(None) == {}


def test_the_convergence_rule() -> None:
    from guides_pl.experiments.selection import convergence_verdict, format_verdict

    def pt(epoch: int, loss: float, wins: int) -> dict:
        return {"epochs_trained": epoch, "val_loss": loss, "outcomes": {str(2000 + i): int(i < wins) for i in range(20)}}

    # the audit's Lift base: -21.03 -> -21.91 over its last epochs is a 4.2% move: not converged
    v = convergence_verdict([pt(10, -20.0, 5), pt(40, -21.03, 10), pt(50, -21.91, 10)])
    assert v["converged"] is False and (v["from_epoch"], v["to_epoch"]) == (40, 50)
    assert v["val_rel_change"] == pytest.approx(0.88 / 21.03) and "validation loss moved 4.2%" in v["reason"]
    # flat loss, flat success: converged
    v = convergence_verdict([pt(40, -21.80, 10), pt(50, -21.91, 11)])
    assert v["converged"] is True and v["mcnemar_p"] == 1.0 and "Converged: yes" in format_verdict(v)
    # flat loss, success 1/20 -> 12/20 on the same episodes: not flat
    v = convergence_verdict([pt(40, -21.90, 1), pt(50, -21.91, 12)])
    assert v["converged"] is False and v["mcnemar_p"] < 0.05 and "success changed" in v["reason"]
    assert convergence_verdict([pt(50, -1.0, 3)])["converged"] is None


def test_a_convergence_curve_refuses_the_test_episodes(tmp_path: Path) -> None:
    ckpt = tmp_path / "a.ckpt"
    ckpt.write_bytes(b"x")
    with pytest.raises(ValueError, match="test range"):
        _tool().convergence([ckpt], episodes=20, seed=6990)
    assert _tool().main(["--ckpt", str(ckpt), "--seed", "7000", "--out", str(tmp_path / "c")]) == 2
