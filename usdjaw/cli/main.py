"""``usdjaw``: dispatch to one command module per subcommand."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from usdjaw._version import __version__

__all__ = ["COMMANDS", "main"]

#: name -> (module, one-line summary)
COMMANDS = {
    "demo": ("usdjaw.cli.demo", "whole pipeline on the built-in synthetic subject"),
    "synth": ("usdjaw.cli.synth", "write a synthetic TMJ subject (corpus, landmarks, meshes, take)"),
    "fit": ("usdjaw.cli.fit", "fit a jaw rig to a corpus of poses (-o RIG.usda for the empirical rig)"),
    "pose": ("usdjaw.cli.pose", "query a rig's poses for a slider or chin track (CSV)"),
    "bake": ("usdjaw.cli.bake", "bake a slider/chin track or the rig's control curves into a SkelAnimation layer"),
    "convert": ("usdjaw.cli.convert", "re-express a legacy hinge-plus-slide jaw animation with the empirical rig"),
    "pattern": ("usdjaw.cli.pattern", "write chewing or speech control curves (Ts splines) in a layer over the rig"),
    "capture": ("usdjaw.cli.capture", "camera capture: render a synthetic session, calibrate cameras, track marker cubes, register cubes from a face scan"),
    "retarget": ("usdjaw.cli.retarget", "adapt a rig to a new character from a few extremal poses (new character layer)"),
    "attach": ("usdjaw.cli.attach", "layer a rig over a character made elsewhere, driving its own jaw joint"),
    "report": ("usdjaw.cli.report", "traditional vs empirical rig on a held-out take: plots and errors.json"),
    "view": ("usdjaw.cli.view", "the rig in a browser: sliders, chin handle, takes, set key (pip install \"usdjaw[view]\")"),
    "validate": ("usdjaw.cli.validate", "check a USD file: UsdValidation plus the JawRig rules; exit 1 on errors"),
    "clean": ("usdjaw.cli.clean", "remove temporary files that killed runs left in output folders"),
    "plugin-path": ("usdjaw.cli.plugin_path", "print what to put in PXR_PLUGINPATH_NAME for usdview and DCCs"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: usdjaw [--version] COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {summary}" for name, (_, summary) in COMMANDS.items()]
    lines += ["", "Run 'usdjaw COMMAND --help' for a command's options."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``usdjaw`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    if args[0] == "--version":
        print(f"usdjaw {__version__}")
        return 0
    name = args[0]
    if name not in COMMANDS:
        print(f"usdjaw: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return module.main(args[1:])


if __name__ == "__main__":
    sys.exit(main())
