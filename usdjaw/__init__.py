"""usdjaw: an empirical, anatomically limited jaw rig carried through USD.

Importing the package loads nothing heavy: the math (:mod:`usdjaw.solve`),
the file formats (:mod:`usdjaw.io`) and the synthetic subject stand alone,
without USD or OpenCV. The JawRig schema plugin is registered the moment USD
itself is imported (see :func:`usdjaw.schema.register_on_usd_import`), so
importing usdjaw before opening any stage is all a script has to do.
See ``docs/architecture.md``.
"""

from __future__ import annotations

from usdjaw._version import __version__
from usdjaw.errors import UsdjawError
from usdjaw.schema import register_on_usd_import

__all__ = ["UsdjawError", "__version__"]

register_on_usd_import()
