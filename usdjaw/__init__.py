"""usdjaw: an empirical, anatomically limited jaw rig carried through USD."""

from __future__ import annotations

from usdjaw.errors import UsdjawError

__version__ = "0.1.0"

__all__ = ["UsdjawError", "__version__"]


def _register_schema() -> None:
    # USD reads plugins when its schema registry is first used and silently
    # ignores later registrations, so the JawRig plugin is registered on import,
    # before any usdjaw code (or the caller's, after this import) touches a stage.
    # usdjaw.solve needs no USD: without pxr there is nothing to register.
    try:
        import pxr.Plug  # noqa: F401
    except ImportError:
        return
    from usdjaw.schema import register_plugin

    register_plugin()


_register_schema()
