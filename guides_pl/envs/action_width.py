"""The action width a dataset's env takes, checked against its `actions` (`fit` and `label` share
this check: a file `label` writes into is one `fit` accepts; both once took 5-wide actions on
Lift, whose env takes 7).

The env is the one a file's `env_args` describes; an env that cannot be built here (an unknown
name, robosuite missing) is not checked, with a log line.
"""

from __future__ import annotations

import functools
import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["check_file_action_width", "env_action_width"]


@functools.lru_cache(maxsize=16)
def _width(env_json: str) -> int | None:
    from guides_pl.envs.factory import make_env

    try:
        with make_env(json.loads(env_json), camera=[]) as env:
            return int(env.action_dim)
    except Exception as err:  # noqa: BLE001 - an env we cannot build here is not checked
        log.warning("action width not checked: cannot build env %r (%s)", json.loads(env_json).get("env_name"), err)
        return None


def env_action_width(env_args: dict) -> int | None:
    """The width of the actions the env `env_args` describes takes (None: cannot build it here).
    Built once per env description and process."""
    return _width(json.dumps(env_args, sort_keys=True))


def check_file_action_width(path: str | Path) -> None:
    """Refuse a robomimic file whose `actions` are not the width its env takes.

    Raises:
        DatasetError: naming the file, the demo and `actions`, with both widths.
    """
    from guides_pl.data import schema
    from guides_pl.data.validate import DatasetError, open_readonly, read_file_meta

    path = Path(path)
    with open_readonly(path) as f:
        meta = read_file_meta(f, path)
        found = []
        for demo in meta.demos:
            actions = f[schema.DATA_GROUP][demo].get(schema.KEY_ACTIONS)
            if hasattr(actions, "shape") and len(actions.shape) == 2:
                found.append((demo, int(actions.shape[1])))
    if not found:
        return  # no 2-D actions: the validator's own checks name this file
    want = env_action_width(meta.env_args)
    for demo, width in found:
        if want is not None and width != want:
            raise DatasetError(f"actions are {width} wide, the {meta.env_name} env its env_args describe takes {want}",
                               file=path, demo=demo, key=schema.KEY_ACTIONS)
