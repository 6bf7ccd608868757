"""The package's one progress bar: rich.progress (the library Lightning's `RichProgressBar` in the
trainer configs already uses), on stderr so stdout keeps the commands' results.

Bottom floor (rich is imported only when a bar is shown, lightning only by
:func:`lightning_progress_bar`). On a terminal the bar redraws in place; when stderr is not a
terminal (CI logs, pipes, `> run.log`) there is no redraw: a plain line every `every_s` seconds
(`GUIDES_PL_PROGRESS_EVERY_S`, default 30) and one when the bar closes (none for a transient bar),
never a stream of carriage-return updates, never the same line twice. Lightning's progress bar gets
the same treatment: `guides-pl fit` swaps it for :func:`lightning_progress_bar` when stderr is not a
terminal.

:func:`configure_cli_logging` is the log setup of the commands that log (`experiment`): one
handler on the root logger that skips records a library's own handler has printed already
(robosuite, Lightning, huggingface_hub and torchmetrics attach one and still propagate to the
root: with `logging.basicConfig` every such line came out twice).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from types import SimpleNamespace
from typing import Any

__all__ = ["LogLines", "ProgressBar", "configure_cli_logging", "lightning_progress_bar", "stderr_is_terminal",
           "swap_progress_bar_in_logs"]

EVERY_S_ENV = "GUIDES_PL_PROGRESS_EVERY_S"
DEFAULT_EVERY_S = 30.0


def stderr_is_terminal() -> bool:
    """True when stderr is an interactive terminal (what `enabled=None` means below)."""
    isatty = getattr(sys.stderr, "isatty", None)
    return bool(isatty and isatty())


def progress_every_s() -> float:
    """Seconds between plain progress lines ($GUIDES_PL_PROGRESS_EVERY_S, default 30)."""
    try:
        return max(0.0, float(os.environ.get(EVERY_S_ENV, DEFAULT_EVERY_S)))
    except ValueError:
        return DEFAULT_EVERY_S


def _clock(seconds: float) -> str:
    s = int(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class LogLines:
    """Plain progress lines for a log: at most one per `every_s` seconds, none repeated.

    Args:
        every_s: seconds between lines (None: :func:`progress_every_s`).
    """

    def __init__(self, every_s: float | None = None) -> None:
        self.every_s = progress_every_s() if every_s is None else every_s
        self.start = time.monotonic()
        self._last_t = self.start
        self._last_line: str | None = None

    def elapsed(self) -> str:
        return _clock(time.monotonic() - self.start)

    def maybe(self, line: str) -> None:
        """Write `line` when `every_s` have passed since the last one."""
        if time.monotonic() - self._last_t >= self.every_s:
            self.write(line)

    def write(self, line: str) -> None:
        """Write `line` now, unless it is the line written last."""
        self._last_t = time.monotonic()
        if line != self._last_line:
            self._last_line = line
            print(line, file=sys.stderr, flush=True)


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
        self._lines: LogLines | None = None
        if not self.enabled:
            return
        if not tty:  # a log: plain lines, no rich
            self._lines = LogLines()
            self._plain = SimpleNamespace(description=description, total=total, completed=initial, unit=unit,
                                          bytes_=bytes_, fields_format=fields, fields=dict(initial_fields or {}))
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
        elif self._lines is not None:
            self._plain.completed += amount
            self._lines.maybe(self._line())

    def update(self, completed: float | None = None, **fields: Any) -> None:
        """Set the count (and any `fields`) to absolute values."""
        if self._bar is not None:
            self._bar.update(self._id, completed=completed, **fields)
        elif self._lines is not None:
            if completed is not None:
                self._plain.completed = completed
            self._plain.fields.update(fields)
            self._lines.maybe(self._line())

    def _line(self) -> str:
        p = self._plain
        fmt = (lambda n: f"{n / 1e6:.1f} MB") if p.bytes_ else (lambda n: f"{n:g}")
        count = fmt(p.completed) + (f"/{fmt(p.total)}" if p.total is not None else "")
        extra = p.fields_format.format(task=SimpleNamespace(fields=p.fields)) if p.fields_format else ""
        return " ".join(x for x in (p.description, count, p.unit, extra, self._lines.elapsed()) if x)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        if self._lines is not None:
            self._lines.write(self._line())
            self._lines = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_LIGHTNING_BAR: Any = None


def lightning_progress_bar(every_s: float | None = None) -> Any:
    """A Lightning progress-bar callback for logs: a plain line every `every_s` seconds while
    training (epoch, step, the progress-bar metrics), one at each validation end and at the end.

    The class is built on first use: importing this module does not import lightning."""
    global _LIGHTNING_BAR
    if _LIGHTNING_BAR is None:
        from lightning.pytorch.callbacks import ProgressBar as LightningProgressBar

        class LogLinesProgressBar(LightningProgressBar):
            """Lightning's progress as plain, throttled lines on stderr (see `guides_pl.progress`)."""

            def __init__(self, every_s: float | None = None) -> None:
                super().__init__()
                self._enabled = True
                self._lines = LogLines(every_s)

            def disable(self) -> None:
                self._enabled = False

            def enable(self) -> None:
                self._enabled = True

            def _line(self, trainer: Any, pl_module: Any, what: str, epoch: int | None = None) -> str:
                epochs = trainer.max_epochs if trainer.max_epochs not in (None, -1) else "?"
                epoch = trainer.current_epoch + 1 if epoch is None else epoch
                steps = f"/{trainer.max_steps}" if trainer.max_steps not in (None, -1) else ""
                metrics = " ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                   for k, v in self.get_metrics(trainer, pl_module).items() if k != "v_num")
                return (f"{what} epoch {epoch}/{epochs} step {trainer.global_step}{steps}"
                        + (f" {metrics}" if metrics else "") + f" {self._lines.elapsed()}")

            def on_train_batch_end(self, trainer: Any, pl_module: Any, *args: Any) -> None:
                if self._enabled and trainer.is_global_zero:
                    self._lines.maybe(self._line(trainer, pl_module, "train"))

            def on_validation_end(self, trainer: Any, pl_module: Any) -> None:
                if self._enabled and trainer.is_global_zero and not trainer.sanity_checking and trainer.state.fn == "fit":
                    self._lines.write(self._line(trainer, pl_module, "validated"))

            def on_train_end(self, trainer: Any, pl_module: Any) -> None:
                if self._enabled and trainer.is_global_zero:
                    # the loop has counted the last epoch as done already
                    self._lines.write(self._line(trainer, pl_module, "done", epoch=trainer.current_epoch))

        _LIGHTNING_BAR = LogLinesProgressBar
    return _LIGHTNING_BAR(every_s)


def swap_progress_bar_in_logs(trainer: Any) -> None:
    """When stderr is not a terminal, replace the trainer's progress bar by
    :func:`lightning_progress_bar` (Rich's bar prints only a final line there, tqdm a stream of
    carriage returns). A trainer without a progress bar keeps none."""
    from lightning.pytorch.callbacks import ProgressBar as LightningProgressBar

    if stderr_is_terminal():
        return
    for i, cb in enumerate(trainer.callbacks):
        if isinstance(cb, LightningProgressBar) and not isinstance(cb, _LIGHTNING_BAR or ()):
            trainer.callbacks[i] = lightning_progress_bar()


class _NotPrintedYet(logging.Filter):
    """Passes a record only when no logger between its own and the root has a handler that
    printed it (a NullHandler prints nothing)."""

    def filter(self, record: logging.LogRecord) -> bool:
        node: logging.Logger | None = logging.getLogger(record.name)
        while node is not None and node is not logging.root:
            if any(not isinstance(h, logging.NullHandler) for h in node.handlers):
                return False
            if not node.propagate:
                break
            node = node.parent
        return True


class _CurrentStderr(logging.StreamHandler):
    """A StreamHandler on whatever `sys.stderr` is when a record is emitted, not the stream of
    the moment it was made: a command run in-process (tests, notebooks) may swap stderr, and a
    handler left on a closed stream prints "--- Logging error ---" into every later command."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self):  # noqa: ANN201
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # noqa: ANN001
        pass


def configure_cli_logging(level: int = logging.INFO, fmt: str = "%(levelname)s %(name)s: %(message)s") -> None:
    """Log `level` and above to stderr through one root handler, each record once (see the
    module docstring). Calling it again replaces the handler it installed."""
    root = logging.getLogger()
    for h in [h for h in root.handlers if getattr(h, "_guides_pl", False)]:
        root.removeHandler(h)
    handler = _CurrentStderr()
    handler.setFormatter(logging.Formatter(fmt))
    handler.addFilter(_NotPrintedYet())
    handler._guides_pl = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)
