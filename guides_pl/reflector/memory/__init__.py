"""The execution log M_task (one concept, one direction of imports between its modules):

```
cli      `guides-pl memory stats|export|import|prune|seed`
seed     labeled demos' (condition, action) pairs into a log, once per file and selection
store    ExecutionLog: the SQLite store + search facade
io       JSONL export/import, pruning        index   keeping the search index in sync
schema   SQLite layout, Record/AddReport      dedup   which new pairs fold into which records
```
Each module imports only those below it. Names load lazily, so `import guides_pl.reflector.memory.cli`
(the CLI's `--help`) stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "AddReport": "schema", "ExecutionLogError": "schema", "Record": "schema", "SOURCES": "schema",
    "text_hash": "dedup", "ExecutionLog": "store", "log_size": "store",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"guides_pl.reflector.memory.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'guides_pl.reflector.memory' has no attribute {name!r}")
