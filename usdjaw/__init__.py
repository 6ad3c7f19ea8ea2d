"""usdjaw: an empirical, anatomically limited jaw rig carried through USD."""

from __future__ import annotations

from usdjaw.errors import UsdjawError

__version__ = "0.1.0"

__all__ = ["UsdjawError", "__version__"]
