"""What every command shares: error reporting and exit codes."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from usdjaw.errors import UsdjawError

__all__ = ["EXIT_OK", "EXIT_ERROR", "EXIT_INTERRUPTED", "run_command"]

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_INTERRUPTED = 130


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
        return run(args)
    except UsdjawError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; no output was written", file=sys.stderr)
        return EXIT_INTERRUPTED
