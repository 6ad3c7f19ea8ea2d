"""The codeless JawRig USD schema: where its plugin lives and how it is registered.

``schema.usda`` beside this file is the source; ``usdjaw/plugInfo/`` holds the
plugin generated from it (:mod:`usdjaw.schema.generate`). ``import usdjaw``
registers the plugin; other processes (usdview, a DCC) find it through
``PXR_PLUGINPATH_NAME`` set to :func:`plugin_path` (``usdjaw plugin-path``).

USD reads its plugins once, when the schema registry is first used (a stage
opened, a prim defined): a plugin registered after that is silently ignored.
:func:`require_schema` turns that into a clear error where it matters.
"""

from __future__ import annotations

from pathlib import Path

from usdjaw.errors import UsdjawError

__all__ = [
    "JAW_RIG_TYPE",
    "PLUGIN_DIR",
    "SCHEMA_SOURCE",
    "plugin_path",
    "register_plugin",
    "is_schema_registered",
    "require_schema",
]

#: Prim type name of the rig (its TfType is ``UsdJawJawRig``).
JAW_RIG_TYPE = "JawRig"

#: The generated plugin folder, inside the package so that it ships in the wheel.
PLUGIN_DIR = Path(__file__).resolve().parent.parent / "plugInfo"

#: Source of the schema.
SCHEMA_SOURCE = Path(__file__).resolve().parent / "schema.usda"


def plugin_path() -> str:
    """The folder to put in ``PXR_PLUGINPATH_NAME`` so that USD finds the JawRig schema."""
    return str(PLUGIN_DIR)


def register_plugin() -> None:
    """Register the plugin with USD's plugin registry (idempotent).

    Only effective before the schema registry's first use in this process;
    ``import usdjaw`` calls it first thing.
    """
    from pxr import Plug

    Plug.Registry().RegisterPlugins(plugin_path())


def is_schema_registered() -> bool:
    """Whether this process's schema registry knows the JawRig type."""
    from pxr import Usd

    return Usd.SchemaRegistry().FindConcretePrimDefinition(JAW_RIG_TYPE) is not None


def require_schema() -> None:
    """Raise unless the JawRig type is known to the schema registry.

    Raises
    ------
    UsdjawError
        Saying how to make it known.
    """
    if not is_schema_registered():
        raise UsdjawError(
            f"the USD schema registry does not know the {JAW_RIG_TYPE} prim type: USD was used before "
            "usdjaw registered its plugin, which USD then ignores. Import usdjaw before opening any "
            f"stage, or set PXR_PLUGINPATH_NAME={plugin_path()} (see 'usdjaw plugin-path')"
        )
