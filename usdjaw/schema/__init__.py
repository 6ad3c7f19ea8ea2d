"""The codeless JawRig USD schema: where its plugin lives and how it is registered.

``schema.usda`` beside this file is the source; ``usdjaw/plugInfo/`` holds the
plugin generated from it (:mod:`usdjaw.schema.generate`). ``import usdjaw``
arranges for the plugin to be registered as soon as ``pxr.Usd`` is imported
(or at once, if it already is), without importing USD itself; other processes (usdview, a DCC) find it through
``PXR_PLUGINPATH_NAME`` set to :func:`plugin_path` (``usdjaw plugin-path``).

USD reads its plugins once, when the schema registry is first used (a stage
opened, a prim defined): a plugin registered after that is silently ignored.
:func:`require_schema` turns that into a clear error where it matters.
"""

from __future__ import annotations

import sys
from pathlib import Path

from usdjaw.errors import UsdjawError

__all__ = [
    "JAW_RIG_TYPE",
    "PLUGIN_DIR",
    "SCHEMA_SOURCE",
    "plugin_path",
    "register_plugin",
    "register_on_usd_import",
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
    :func:`register_on_usd_import` calls it as soon as USD is loaded.
    """
    from pxr import Plug

    Plug.Registry().RegisterPlugins(plugin_path())


class _RegisteringLoader:
    """Runs the real loader of ``pxr.Usd``, then registers the plugin (the loader protocol, duck-typed)."""

    def __init__(self, inner):
        self._inner = inner

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module) -> None:
        self._inner.exec_module(module)
        register_plugin()


class _UsdImportHook:
    """Finds ``pxr.Usd`` through the other finders and wraps its loader (once; a meta path finder)."""

    def find_spec(self, name, path, target=None):
        if name != "pxr.Usd":
            return None
        import importlib.util  # here, not at import: it costs ~10 ms that usdjaw.solve need not pay

        _remove_hook()
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _RegisteringLoader(spec.loader)
        return spec


def _remove_hook() -> None:
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _UsdImportHook)]


def register_on_usd_import() -> None:
    """Register the plugin before any stage can exist, without importing USD now.

    USD's schema registry is built on first use and ignores plugins registered
    later; every stage needs ``pxr.Usd``. So the plugin is registered right
    after ``pxr.Usd`` is imported, by whoever imports it first (or at once
    when it already is). :mod:`usdjaw.solve` and the other USD-free parts of
    the package therefore never load pxr. Idempotent.
    """
    if "pxr.Usd" in sys.modules:
        register_plugin()
    elif not any(isinstance(f, _UsdImportHook) for f in sys.meta_path):
        sys.meta_path.insert(0, _UsdImportHook())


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
