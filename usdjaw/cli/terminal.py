"""What the command line supplies to the library: progress bars on the terminal.

The library reports through :class:`usdjaw.progress.Progress` and never
draws; this module turns those reports into tqdm bars (nested tasks stack,
and each bar disappears when its task ends). Bars are drawn only on a
terminal, so logs of farm jobs stay clean.
"""

from __future__ import annotations

from usdjaw.progress import Progress, Task

__all__ = ["TerminalProgress", "terminal_progress"]


class TerminalProgress(Progress):
    """One tqdm bar per running task, on standard error."""

    def __init__(self, *, leave: bool = False):
        self._bars: dict[int, object] = {}
        self._leave = leave

    def on_start(self, task: Task) -> None:
        from tqdm import tqdm

        # disable=None: tqdm draws only when stderr is a terminal.
        self._bars[id(task)] = tqdm(total=task.total, desc=task.what, unit=task.unit, leave=self._leave,
                                    disable=None)

    def on_advance(self, task: Task, n: int, status: str | None) -> None:
        bar = self._bars.get(id(task))
        if bar is not None:
            bar.update(n)
            if status:
                bar.set_postfix_str(status, refresh=False)

    def on_finish(self, task: Task) -> None:
        bar = self._bars.pop(id(task), None)
        if bar is not None:
            bar.close()


def terminal_progress(quiet: bool = False) -> Progress | None:
    """A terminal listener, or None when the command runs with ``--quiet``."""
    return None if quiet else TerminalProgress()
