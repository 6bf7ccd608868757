"""Policy configs (dataclasses) from plain dicts, with unknown fields refused by name."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def config_from_dict(cls: type[T], d: Mapping[str, Any]) -> T:
    """`cls(**d)` for a config dataclass; a ValueError names the fields `cls` does not have
    (a typo in a YAML file or an older checkpoint's field must not pass silently)."""
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown fields {unknown}; known: {sorted(known)}")
    return cls(**d)
