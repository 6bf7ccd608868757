"""Reading the JSON files the analyses take (results.json, rollouts.json): one error per bad file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def read_json(path: str | Path, what: str) -> Any:
    """The parsed JSON of `path`; a missing or malformed file is a ValueError naming it
    ("<path>: no such <what> file" / "<path>: not JSON (...)")."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ValueError(f"{path}: no such {what} file") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not JSON ({err})") from err
