"""The checkpoint error every reader raises: one class, below the readers, so that the formats
`checkpoint_io` dispatches to (`hub_format`'s saved folders) can raise it without importing it
back (`guides_pl.policies.checkpoint_io` re-exports it)."""

from __future__ import annotations

from pathlib import Path


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: names the file and what is wrong with it."""

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {message}")
