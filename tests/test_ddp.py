"""Multi-process training: Lightning's `ddp` strategy with 2 CPU processes (gloo)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

SCRIPT = textwrap.dedent(
    """
    import sys
    import torch
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    torch.set_num_threads(1)
    hdf5, out = sys.argv[1], sys.argv[2]

    class Recording(BCTransformerModule):
        def training_step(self, batch, batch_idx):
            if batch_idx == 0 and self.current_epoch == 0:
                torch.save(batch["actions"], f"{out}/batch{self.global_rank}.pt")
            return super().training_step(batch, batch_idx)

    pl.seed_everything(0)
    dm = RobomimicDataModule(hdf5, obs_keys=["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"],
                             frame_stack=4, batch_size=4)
    module = Recording(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2), epoch_every_n_steps=3)
    trainer = pl.Trainer(accelerator="cpu", devices=2, strategy="ddp", max_epochs=2, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         limit_val_batches=1, num_sanity_val_steps=0)
    trainer.fit(module, datamodule=dm)
    assert trainer.world_size == 2 and trainer.strategy.root_device.type == "cpu"
    assert torch.distributed.get_backend() == "gloo"
    torch.save({"step": trainer.global_step, "state": module.state_dict()}, f"{out}/rank{trainer.global_rank}.pt")
    """
)


@pytest.mark.slow
def test_ddp_two_cpu_processes(lift_hdf5: Path, tmp_path: Path) -> None:
    import torch

    script = tmp_path / "ddp_fit.py"
    script.write_text(SCRIPT)
    proc = subprocess.run([sys.executable, str(script), str(lift_hdf5), str(tmp_path)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0, r1 = torch.load(tmp_path / "rank0.pt"), torch.load(tmp_path / "rank1.pt")
    # robomimic epochs hold under DDP: 3 gradient steps per epoch on every rank.
    assert r0["step"] == r1["step"] == 6
    # Gradients were all-reduced: both replicas end with identical weights ...
    for k in r0["state"]:
        assert torch.equal(r0["state"][k], r1["state"][k]), k
    # ... after training on different shards of the data.
    assert not torch.equal(torch.load(tmp_path / "batch0.pt"), torch.load(tmp_path / "batch1.pt"))
