"""How long-running library code reports progress, without knowing who listens.

The library never draws a progress bar or installs a signal handler: a
function that can run for seconds takes ``progress: Progress | None`` and
reports its steps through :meth:`Progress.task`. The command line supplies a
terminal implementation (``usdjaw.cli.terminal``); a pipeline script, a farm
wrapper or the viewer can supply their own. ``None`` means nobody listens.

Interruption travels the other way: :meth:`Progress.cancelled` is polled at
every step, and a task whose listener has cancelled it raises
:class:`KeyboardInterrupt` there, so the caller's clean-up (temporary files,
worker pools) runs as for a Ctrl-C. See ``docs/architecture.md``.
"""

from __future__ import annotations

from contextlib import contextmanager
from collections.abc import Iterator

__all__ = ["Progress", "Task", "as_progress"]


class Task:
    """One named piece of work with an optional total count of steps."""

    def __init__(self, owner: "Progress", what: str, total: int | None, unit: str):
        self.owner, self.what, self.total, self.unit = owner, what, total, unit
        self.done = 0

    def advance(self, n: int = 1, status: str | None = None) -> None:
        """Count ``n`` more steps done; ``status`` is a short text (e.g. the cost).

        Raises
        ------
        KeyboardInterrupt
            When the listener has cancelled the work.
        """
        self.done += n
        self.owner.on_advance(self, n, status)
        if self.owner.cancelled():
            raise KeyboardInterrupt(f"{self.what} interrupted")


class Progress:
    """A listener for long work. This base class shows nothing and never cancels.

    Subclasses override the ``on_*`` hooks and :meth:`cancelled`.
    """

    @contextmanager
    def task(self, what: str, total: int | None = None, unit: str = "it") -> Iterator[Task]:
        """A context for one piece of work; steps are counted with :meth:`Task.advance`."""
        task = Task(self, what, total, unit)
        self.on_start(task)
        try:
            yield task
        finally:
            self.on_finish(task)

    def cancelled(self) -> bool:
        """True once the work should stop (polled at every step)."""
        return False

    def on_start(self, task: Task) -> None:
        """Called when ``task`` begins."""

    def on_advance(self, task: Task, n: int, status: str | None) -> None:
        """Called when ``task`` has done ``n`` more steps."""

    def on_finish(self, task: Task) -> None:
        """Called when ``task`` ends, normally or not."""


_SILENT = Progress()


def as_progress(progress: Progress | None) -> Progress:
    """``progress`` itself, or a silent listener for ``None``.

    Raises
    ------
    TypeError
        For anything else (a bare ``True`` used to mean "draw a bar": the
        caller now supplies the bar, e.g. ``usdjaw.cli.terminal.TerminalProgress``).
    """
    if progress is None or progress is False:
        return _SILENT
    if not isinstance(progress, Progress):
        raise TypeError(
            f"progress must be a usdjaw.progress.Progress or None, not {type(progress).__name__}; "
            "for a terminal bar pass usdjaw.cli.terminal.TerminalProgress()"
        )
    return progress
