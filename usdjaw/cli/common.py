"""What every command shares: error reporting, signals and exit codes.

An expected failure (:class:`usdjaw.errors.UsdjawError`) prints one line and
exits 1. Ctrl-C, SIGTERM and SIGHUP exit 128 + the signal with nothing
half-written. Anything else is a bug: one line names the crash report that
holds the traceback, and the exit code is 1 — never a bare traceback.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable, Sequence

from usdjaw.cli.terminal import last_signal, stop_signals, write_crash_report
from usdjaw.errors import UsdjawError, UsdjawWarning

__all__ = ["EXIT_OK", "EXIT_ERROR", "EXIT_INTERRUPTED", "run_command"]

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_INTERRUPTED = 130


def _warning_line(prog: str, fallback: Callable) -> Callable:
    """Show usdjaw's warnings as one line, like its errors (a TD reads the message, not our source line)."""

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, UsdjawWarning):
            print(f"{prog}: warning: {message}", file=file or sys.stderr)
        else:
            fallback(message, category, filename, lineno, file, line)

    return show


def run_command(
    build_parser: Callable[[], argparse.ArgumentParser],
    run: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None,
) -> int:
    """Parse ``argv``, run, and turn usdjaw errors into a message and exit code 1.

    A Ctrl-C exits with 130; the atomic writers have already removed their
    temporary files, so nothing half-written is left.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with stop_signals(), warnings.catch_warnings():
            warnings.showwarning = _warning_line(parser.prog, warnings.showwarning)
            return run(args)
    except UsdjawError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; no output was written", file=sys.stderr)
        return 128 + int(last_signal())
    except MemoryError:
        print(f"{parser.prog}: error: out of memory; try a smaller input or a machine with more memory",
              file=sys.stderr)
        return EXIT_ERROR
    except Exception as exc:  # a bug: keep the traceback for the report, show one line
        report = write_crash_report(parser.prog, list(sys.argv[1:] if argv is None else argv), exc)
        where = f"; details in {report}" if report else ""
        print(f"{parser.prog}: internal error: {type(exc).__name__}: {exc}{where} "
              "(please send that file with the report)", file=sys.stderr)
        return EXIT_ERROR
