"""One YAML or JSON file read as a mapping (YAML is a superset of JSON), with one-line errors
that name the file: the reader of the option and config files commands take (a rollout builder's
`--options`, a Reflector config). A top-level helper: it imports no layer."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["MappingFileError", "read_mapping"]


class MappingFileError(ValueError):
    """A file that cannot be read as a mapping: missing, unreadable, malformed, or another
    document; the message is one line naming the file."""


def read_mapping(path: str | os.PathLike[str], what: str = "options", where: str | None = None) -> dict[str, Any]:
    """The mapping `path` holds (an empty file: {}).

    Args:
        path: a .yaml / .yml / .json file.
        what: what the mapping holds, for the message when the document is not one.
        where: how messages name the file (default: its path), e.g. "--options FILE".

    Raises MappingFileError (a ValueError), one line starting with `where`."""
    label = where or os.fspath(path)
    p = Path(path)
    if not p.is_file():
        raise MappingFileError(f"{label}: no such file")
    import yaml

    try:
        value = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise MappingFileError(f"{label}: cannot read the file ({' '.join(str(err).split())})") from err
    except yaml.YAMLError as err:
        raise MappingFileError(f"{label}: not valid YAML/JSON: {' '.join(str(err).split())}") from err
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise MappingFileError(f"{label}: expected a mapping of {what}, got {type(value).__name__}")
    return value
