"""``usdjaw clean``: remove what killed runs left behind (see docs/architecture.md#outputs)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.errors import InputError
from usdjaw.io.atomic import leftovers, remove_leftovers

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw clean",
        description="Remove the temporary files (.NAME.usdjaw-tmp-PID-...) that a usdjaw process killed with "
        "SIGKILL left in output folders, and put back an output a killed --force run had moved aside "
        "(.NAME.usdjaw-old-PID-...). Files of processes still running are left alone. Any command that "
        "writes an output does the same for that output's own leftovers.",
    )
    parser.add_argument("folders", type=Path, nargs="+", metavar="DIR", help="output folder(s) to clean")
    parser.add_argument("-r", "--recursive", action="store_true", help="also every folder below")
    parser.add_argument("-n", "--dry-run", action="store_true", help="list what would be removed, remove nothing")
    return parser


def run(args: argparse.Namespace) -> int:
    folders = []
    for folder in args.folders:
        if not folder.is_dir():
            raise InputError(f"{folder}: not a folder; give the output folder(s) to clean")
        folders.append(folder)
        if args.recursive:
            folders += sorted(p for p in folder.rglob("*") if p.is_dir() and not p.is_symlink())
    count = 0
    for folder in folders:
        found = leftovers(folder) if args.dry_run else remove_leftovers(folder)
        for path in found:
            print(f"{'would remove' if args.dry_run else 'removed'} {path}")
        count += len(found)
    print(f"usdjaw clean: {count} leftover file(s) {'found' if args.dry_run else 'removed'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
