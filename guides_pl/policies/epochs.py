"""robomimic's definition of an epoch: `epoch_every_n_steps` gradient steps, not one data pass.

robomimic's `TrainUtils.run_epoch` draws `epoch_every_n_steps` batches from a fresh iterator
over the training set and starts the iterator again whenever it runs out. The data module
draws that itself (`RobomimicDataModule.epoch_every_n_steps`: an `EpochSampler` of
`steps × batch size × world size` indices per epoch); the training modules (base policies and
guidance fine-tunes) tell it their epoch when fitting starts, through :func:`define_epoch`, and
count epochs in the same unit in their checkpoints (:func:`epoch_definition`,
:func:`epochs_trained`). The sampler has a length, so Lightning's progress bar, `max_epochs` and
DDP sampler wrapping all work unchanged.
"""

from __future__ import annotations

import warnings
from typing import Any


def define_epoch(trainer: Any, steps: int | None) -> None:
    """Make the fit's data module draw `steps` batches per epoch (None: one pass).

    The data module must have an `epoch_every_n_steps` attribute (`RobomimicDataModule`);
    the latest module fit on a data module sets its epoch. Without one (loaders passed to `fit`
    directly, another data module) an epoch stays one pass over the loader, with a warning.
    """
    dm = getattr(trainer, "datamodule", None)
    if dm is not None and hasattr(dm, "epoch_every_n_steps"):
        dm.epoch_every_n_steps = None if steps is None else int(steps)
    elif steps is not None:
        warnings.warn(
            "epoch_every_n_steps: the training data does not come from a data module with an "
            "`epoch_every_n_steps` attribute (e.g. RobomimicDataModule); an epoch is one pass over it",
            stacklevel=2,
        )


def epoch_definition(steps: int | None) -> dict[str, Any]:
    """The checkpoints' `epoch_definition` block."""
    return {"kind": "dataset_pass"} if steps is None else {"kind": "gradient_steps", "steps": int(steps)}


def epochs_trained(trainer: Any, steps: int | None) -> int:
    """Epochs a fit has trained so far, in robomimic's unit when `steps` is set."""
    if trainer is None:
        return 0
    if steps is not None:
        return int(trainer.global_step) // int(steps)
    # Saved at the end of an epoch (the usual case) counts that epoch as trained.
    return int(trainer.current_epoch) + int(bool(trainer.fit_loop.epoch_loop.done))
