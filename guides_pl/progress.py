"""The package's one progress bar: rich.progress (the library Lightning's `RichProgressBar` in the
trainer configs already uses), on stderr so stdout keeps the commands' results.

Bottom floor (rich is imported only when a bar is shown). On a terminal the bar redraws in
place; when stderr is not a terminal (CI logs, pipes) there is no redraw: one final line when the
bar closes (none for a transient bar), never a stream of carriage-return updates.
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["ProgressBar", "stderr_is_terminal"]


def stderr_is_terminal() -> bool:
    """True when stderr is an interactive terminal (what `enabled=None` means below)."""
    isatty = getattr(sys.stderr, "isatty", None)
    return bool(isatty and isatty())


class ProgressBar:
    """One task's bar: `description  ━━━━━━  done/total  [fields]  elapsed`; a no-op when disabled.

    Args:
        description: shown first (not read as rich markup).
        total: the amount to reach (None: unknown).
        unit: words after the count (e.g. "demos").
        initial: where the count starts (a resumed download).
        enabled: show it; None shows it only when stderr is a terminal.
        transient: remove the bar when it closes (terminal only).
        bytes_: show the count as bytes with a transfer speed.
        fields: a rich format string of extra per-update fields, e.g. "success {task.fields[rate]}",
            and their first values in `initial_fields`.
    """

    def __init__(self, description: str, total: float | None, *, unit: str = "", initial: float = 0,
                 enabled: bool | None = True, transient: bool = False, bytes_: bool = False,
                 fields: str = "", initial_fields: dict[str, Any] | None = None) -> None:
        tty = stderr_is_terminal()
        # A transient bar would leave only an empty line in a log: off when stderr is not a terminal.
        self.enabled = (tty if enabled is None else bool(enabled)) and (tty or not transient)
        self._bar: Any = None
        if not self.enabled:
            return
        from rich.console import Console
        from rich.markup import escape
        from rich.progress import (
            BarColumn,
            DownloadColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TransferSpeedColumn,
        )

        columns: list[Any] = [TextColumn(escape(description)), BarColumn()]
        columns += [DownloadColumn(), TransferSpeedColumn()] if bytes_ else [MofNCompleteColumn()]
        if unit:
            columns.append(TextColumn(escape(unit)))
        if fields:
            columns.append(TextColumn(fields))
        columns.append(TimeElapsedColumn())
        self._bar = Progress(*columns, console=Console(stderr=True), transient=transient)
        self._id = self._bar.add_task(description, total=total, completed=initial, **(initial_fields or {}))
        self._bar.start()

    def advance(self, amount: float = 1) -> None:
        if self._bar is not None:
            self._bar.advance(self._id, amount)

    def update(self, completed: float | None = None, **fields: Any) -> None:
        """Set the count (and any `fields`) to absolute values."""
        if self._bar is not None:
            self._bar.update(self._id, completed=completed, **fields)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
