"""Progress of a long command (experiments, ``record``, gain searches, the soak) with rich.

On stderr and only when stderr is a terminal: into a pipe, a file or a test's capture it prints
nothing, so ``--json`` output and CI logs stay what they were. Never used on the 1 kHz tick: the
callers are the off-line experiment loops and the command line.
"""

from __future__ import annotations

import sys
from typing import Any


def stderr_is_tty() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class TaskProgress:
    """One progress bar: ``update(completed, text)``, ``done(text)``; a no-op when not a terminal.

    ``total=None`` is an open-ended task (a search): a spinner and a count instead of a bar."""

    def __init__(self, label: str, total: float | None, unit: str = "s", quiet: bool = False) -> None:
        self.label, self.total, self.unit = label, total, unit
        self._progress: Any = None
        self._task: Any = None
        if quiet or not stderr_is_tty():
            return
        from rich.console import Console
        from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        columns: list[Any] = [SpinnerColumn(), TextColumn("[bold]{task.description}")]
        if total is not None:
            columns += [BarColumn(), TextColumn("{task.completed:.2f}/{task.total:.2f} " + unit)]
        elif unit:
            columns += [TextColumn("{task.completed:.0f} " + unit)]
        columns += [TimeElapsedColumn(), TextColumn("{task.fields[text]}")]
        # redirect_stdout: lines printed on stdout meanwhile (a search's table) appear above the bar
        self._progress = Progress(*columns, console=Console(stderr=True), transient=False)
        self._task = self._progress.add_task(label, total=total, text="")
        self._progress.start()

    @property
    def active(self) -> bool:
        return self._progress is not None

    def update(self, completed: float, text: str = "") -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=completed, text=text)

    def advance(self, amount: float = 1.0, text: str = "") -> None:
        if self._progress is not None:
            self._progress.update(self._task, advance=amount, text=text)

    def done(self, text: str = "") -> None:
        if self._progress is None:
            return
        if self.total is not None:
            self._progress.update(self._task, completed=self.total)
        self._progress.update(self._task, text=f"done{(': ' + text) if text else ''}")
        self._progress.stop()
        self._progress = None

    def __enter__(self) -> TaskProgress:
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
