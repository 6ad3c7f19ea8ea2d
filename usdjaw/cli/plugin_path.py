"""``usdjaw plugin-path``: print the folder to put in ``PXR_PLUGINPATH_NAME``."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from usdjaw.cli.common import run_command
from usdjaw.schema import plugin_path

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog="usdjaw plugin-path",
        description="Print the folder of usdjaw's USD schema plugin (the JawRig prim type). Add it to "
        "PXR_PLUGINPATH_NAME so that usdview, DCCs and scripts that do not import usdjaw know the type, "
        'e.g. export PXR_PLUGINPATH_NAME="$(usdjaw plugin-path)${PXR_PLUGINPATH_NAME:+:$PXR_PLUGINPATH_NAME}"',
    )


def run(args: argparse.Namespace) -> int:
    print(plugin_path())
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
