"""Regenerate the codeless JawRig plugin (``usdjaw/plugInfo/``) from ``schema.usda``.

Run ``python -m usdjaw.schema.generate`` after editing ``schema.usda`` and
commit the result; ``--check`` reports drift without writing (a test runs it).
It uses the ``usdGenSchema`` that ships with usd-core (it needs jinja2) in a
fresh temporary folder, because usdGenSchema merges into an existing
``plugInfo.json`` and the output must depend on ``schema.usda`` alone. The
build-time placeholders of ``plugInfo.json`` are then replaced so that the
folder is a relocatable resource plugin: ``Root`` and ``ResourcePath`` are the
folder itself and there is no ``LibraryPath`` (a codeless schema has no
library).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from usdjaw.schema import PLUGIN_DIR, SCHEMA_SOURCE

__all__ = ["GENERATED_FILES", "generate_plugin", "generated_plugin", "main"]

#: What usdGenSchema writes for a codeless schema.
GENERATED_FILES = ("plugInfo.json", "generatedSchema.usda")

# Build-time placeholders usdGenSchema leaves for CMake, and what replaces them.
_PLACEHOLDERS = {
    "Root": ("@PLUG_INFO_ROOT@", "."),
    "ResourcePath": ("@PLUG_INFO_RESOURCE_PATH@", "."),
}
_LIBRARY_PLACEHOLDER = "@PLUG_INFO_LIBRARY_PATH@"


def _fix_plug_info(text: str) -> str:
    """Replace the placeholders of a generated ``plugInfo.json`` (keeps its header comment)."""
    lines = text.splitlines()
    header = [line for line in lines if line.startswith("#")]
    info = json.loads("\n".join(line for line in lines if not line.startswith("#")))
    for plugin in info["Plugins"]:
        for key, (placeholder, value) in _PLACEHOLDERS.items():
            if plugin.get(key) != placeholder:
                raise RuntimeError(f"usdGenSchema wrote {key} = {plugin.get(key)!r}, expected {placeholder!r}")
            plugin[key] = value
        if plugin.pop("LibraryPath", _LIBRARY_PLACEHOLDER) != _LIBRARY_PLACEHOLDER:
            raise RuntimeError("usdGenSchema wrote a LibraryPath; the JawRig schema must stay codeless")
    return "\n".join([*header, json.dumps(info, indent=4, sort_keys=True), ""])


def generated_plugin(schema: Path = SCHEMA_SOURCE) -> dict[str, str]:
    """Run usdGenSchema on ``schema`` and return the plugin files' final text.

    Returns
    -------
    files : dict
        File name (:data:`GENERATED_FILES`) -> text.

    Raises
    ------
    RuntimeError
        When usdGenSchema fails (its output is in the message).
    """
    with tempfile.TemporaryDirectory(prefix="usdjaw-schema-") as tmp:
        # cwd = the schema's folder so usdGenSchema finds schema.usda relative to it
        # and writes no absolute paths into its output.
        result = subprocess.run(
            [sys.executable, "-m", "pxr.Usd.usdGenSchema", "--quiet", schema.name, tmp],
            cwd=schema.parent, capture_output=True, text=True,
        )
        if result.returncode != 0:
            raise RuntimeError(f"usdGenSchema failed on {schema}:\n{result.stdout}{result.stderr}")
        files = {name: (Path(tmp) / name).read_text() for name in GENERATED_FILES}
    files["plugInfo.json"] = _fix_plug_info(files["plugInfo.json"])
    return files


def generate_plugin(out_dir: Path = PLUGIN_DIR, schema: Path = SCHEMA_SOURCE) -> list[Path]:
    """Write the generated plugin files into ``out_dir``; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in generated_plugin(schema).items():
        path = out_dir / name
        path.write_text(text)
        paths.append(path)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m usdjaw.schema.generate",
        description="Regenerate the codeless JawRig plugin from usdjaw/schema/schema.usda.",
    )
    parser.add_argument("--out", type=Path, default=PLUGIN_DIR, help=f"plugin folder (default {PLUGIN_DIR})")
    parser.add_argument("--check", action="store_true", help="report drift from the files in --out, write nothing")
    args = parser.parse_args(argv)
    if args.check:
        stale = [
            name for name, text in generated_plugin().items()
            if not (args.out / name).is_file() or (args.out / name).read_text() != text
        ]
        if stale:
            print(f"out of date in {args.out}: {', '.join(stale)}; run python -m usdjaw.schema.generate")
            return 1
        print(f"{args.out} is up to date")
        return 0
    for path in generate_plugin(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
