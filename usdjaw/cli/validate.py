"""``usdjaw validate``: UsdValidation (usdchecker's engine) plus usdjaw's JawRig rules."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import EXIT_ERROR, EXIT_OK, run_command

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw validate",
        description="Check a USD file with every UsdValidation validator (the usdchecker engine: composition, "
        "schema types, stage metadata, UsdSkel bindings, ...) and usdjaw's JawRig rules (schema version, "
        "finite data, consistent sizes, positive RBF widths, pinned envelope sheets, rigid frame, skeleton, "
        "joint and mandible targets). Exits 1 when there is an error.",
    )
    parser.add_argument("file", type=Path, help="USD file (.usda, .usdc, .usd, .usdz)")
    parser.add_argument("--quiet", action="store_true", help="print errors only, no warnings or summary")
    return parser


def run(args: argparse.Namespace) -> int:
    # pxr is imported here, not at module level, so that 'usdjaw --help' stays fast.
    from usdjaw.author.validate import ERROR, has_errors, validate_file

    issues = validate_file(args.file)
    for issue in issues:
        if issue.severity == ERROR or not args.quiet:
            print(issue)
    if not args.quiet:
        errors = sum(issue.severity == ERROR for issue in issues)
        print(f"{args.file}: {errors} error(s), {len(issues) - errors} warning(s) or note(s)")
    return EXIT_ERROR if has_errors(issues) else EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
