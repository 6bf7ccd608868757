"""`CollectingDataModule`: a `RobomimicDataModule` that collects its dataset with the scripted
expert when the file does not exist yet (fresh machines, the shipped `configs/data/*.yaml`).

It lives in envs/ because collecting needs robosuite and the experts: the data layer reads
datasets and never imports envs; envs calls data.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

from guides_pl.data.datamodule import RobomimicDataModule
from guides_pl.data.validate import DatasetError

log = logging.getLogger(__name__)


class CollectingDataModule(RobomimicDataModule):
    """:class:`~guides_pl.data.datamodule.RobomimicDataModule` (same arguments) plus:

    Args:
        collect_if_missing: kwargs for :func:`guides_pl.envs.collect.collect` (e.g. {"task":
            "Lift", "n_episodes": 50}); `prepare_data()` (one process per node, as Lightning
            runs it) then creates a missing file instead of failing. With a `path` key, only that
            file is collected: any other missing path (a typo in `--data.init_args.paths`) is an
            error instead of minutes of collection. Collection is announced on stderr before it
            starts.
    """

    def __init__(self, *args: Any, collect_if_missing: dict[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.collect_if_missing = collect_if_missing
        self.hparams["collect_if_missing"] = collect_if_missing

    def prepare_data(self) -> None:
        for path in self.paths:
            if not path.exists() and self.collect_if_missing is not None:
                collect_missing(path, self.collect_if_missing)
        super().prepare_data()


def collect_missing(path: Path, spec: dict[str, Any]) -> None:
    """Collect the demos `spec` describes into the missing file `path`.

    Raises:
        DatasetError: `spec` names another `path` (the given one is likely a typo).
    """
    kwargs = dict(spec)
    meant = kwargs.pop("path", None)
    if meant is not None and Path(meant).resolve() != path.resolve():
        raise DatasetError(
            f"no such file; collect_if_missing collects {meant} only. Check the path, or set "
            f"collect_if_missing.path to it to collect {kwargs.get('n_episodes', '?')} demos there",
            file=path,
        )
    from guides_pl.envs.collect import collect  # robosuite loads only when a file is missing

    # Loud on purpose: a mistyped path would otherwise start minutes of collection silently.
    print(f"guides-pl: {path} does not exist: collecting {kwargs.get('n_episodes', '?')} "
          f"{kwargs.get('task', '?')} demos into it (collect_if_missing); Ctrl-C if the path is a typo",
          file=sys.stderr, flush=True)
    log.info("collecting %s into %s", kwargs, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    collect(out_path=path, **kwargs)
