"""What the command line supplies to the library: progress bars, signal handling, crash reports.

The library reports through :class:`usdjaw.progress.Progress` and never
draws; this module turns those reports into tqdm bars (nested tasks stack,
and each bar disappears when its task ends). Bars are drawn only on a
terminal, so logs of farm jobs stay clean.

The library installs no signal handlers either. A command stops on SIGTERM
(what farm schedulers and ``timeout`` send) and SIGHUP exactly as on Ctrl-C:
the signal raises :class:`KeyboardInterrupt` where the command is, so the
atomic writers remove their temporaries and worker pools are terminated; the
exit code is 128 + the signal (130, 143, 129). See ``docs/architecture.md``.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import platform
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path

from usdjaw.progress import Progress, Task

__all__ = ["TerminalProgress", "terminal_progress", "stop_signals", "last_signal", "write_crash_report"]

#: Signals that stop a command like Ctrl-C does.
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))

_received: list[int] = []


def _on_stop_signal(signum, frame):
    _received.append(signum)
    raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")


def last_signal() -> int:
    """The signal that stopped the command (SIGINT when none was caught here)."""
    return _received[-1] if _received else signal.SIGINT


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise KeyboardInterrupt like Ctrl-C, and Ctrl-C always does.

    pyceres is imported first: its glog installs a failure handler for SIGTERM
    on import that prints a C++ stack trace and kills the process, skipping
    every clean-up; the handler installed after it wins.

    A process started in the background by a shell without job control (a
    farm wrapper, a CI runner's ``cmd &``) inherits SIGINT ignored, and Python
    then installs no handler for it: a SIGINT sent to the job was silently
    dropped (a pooled ``capture track`` ran to the end and exited 0). The
    default handler is put back for the command's run.
    """
    with contextlib.suppress(ImportError):
        import pyceres  # noqa: F401
    _received.clear()
    previous = {}
    try:
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, _on_stop_signal)
        if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:  # not the main thread: the caller handles signals
        pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def write_crash_report(prog: str, argv: Sequence[str], exc: BaseException) -> Path | None:
    """Write what is needed to reproduce an unexpected failure; return its path (None if unwritable)."""
    from usdjaw._version import __version__

    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    lines = [
        f"usdjaw {__version__} crash report, {datetime.datetime.now().isoformat(timespec='seconds')}",
        f"command: {prog} {' '.join(argv)}",
        f"cwd: {os.getcwd()}",
        f"python: {sys.version.split()[0]} on {platform.platform()}",
        "",
        *traceback.format_exception(exc),
    ]
    try:
        fd, name = tempfile.mkstemp(prefix=f"usdjaw-crash-{stamp}-", suffix=".txt")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write("\n".join(line.rstrip("\n") for line in lines) + "\n")
    except OSError:
        return None
    return Path(name)


class TerminalProgress(Progress):
    """One tqdm bar per running task on a terminal; on a pipe or log file, a line per outermost task.

    Farm logs get "usdjaw: track: 24 frame(s)" when a top-level task starts
    and "usdjaw: track: 24 frame(s) in 3.1 s" when it ends, without the carriage
    returns of a bar; nested tasks (solver iterations) stay silent there.
    """

    def __init__(self, *, leave: bool = False, stream=None):
        self._bars: dict[int, object] = {}
        self._leave = leave
        self._stream = stream if stream is not None else sys.stderr
        self._depth = 0
        self._started: dict[int, float] = {}

    def _is_terminal(self) -> bool:
        return bool(getattr(self._stream, "isatty", lambda: False)())

    def on_start(self, task: Task) -> None:
        self._depth += 1
        if not self._is_terminal():
            if self._depth == 1:
                self._started[id(task)] = time.perf_counter()
                count = f": {task.total} {task.unit}(s)" if task.total else ""
                print(f"usdjaw: {task.what}{count}", file=self._stream, flush=True)
            return
        from tqdm import tqdm

        self._bars[id(task)] = tqdm(total=task.total, desc=task.what, unit=task.unit, leave=self._leave,
                                    file=self._stream)

    def on_advance(self, task: Task, n: int, status: str | None) -> None:
        bar = self._bars.get(id(task))
        if bar is not None:
            bar.update(n)
            if status:
                bar.set_postfix_str(status, refresh=False)

    def on_finish(self, task: Task) -> None:
        self._depth -= 1
        bar = self._bars.pop(id(task), None)
        if bar is not None:
            bar.close()
        started = self._started.pop(id(task), None)
        if started is not None:
            print(f"usdjaw: {task.what}: {task.done} {task.unit}(s) in {time.perf_counter() - started:.1f} s",
                  file=self._stream, flush=True)


def terminal_progress(quiet: bool = False) -> Progress | None:
    """A terminal listener, or None when the command runs with ``--quiet``."""
    return None if quiet else TerminalProgress()
