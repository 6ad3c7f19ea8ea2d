"""Writing outputs so that nothing is lost: temporary file in the same folder, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from usdjaw.errors import OutputExistsError

__all__ = ["check_outputs", "atomic_outputs"]


def check_outputs(paths: Sequence[os.PathLike | str], force: bool) -> list[Path]:
    """Refuse, before any work, outputs that exist when ``force`` is False.

    Raises
    ------
    OutputExistsError
        Naming every existing file.
    """
    out = [Path(p) for p in paths]
    if not force:
        existing = [str(p) for p in out if p.exists()]
        if existing:
            raise OutputExistsError(
                f"output exists: {', '.join(existing)}; pass --force to overwrite, or choose another path"
            )
    return out


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[os.PathLike | str], force: bool = False) -> Iterator[list[Path]]:
    """Yield temporary paths beside ``paths``; rename them into place on success.

    All outputs appear together or not at all: an exception (or Ctrl-C) inside
    the block removes the temporary files and leaves existing files untouched.

    Parameters
    ----------
    paths : sequence of path-like
        Final output paths. Their folders are created.
    force : bool
        Overwrite existing files.

    Yields
    ------
    temporaries : list of Path
        Same length and suffixes as ``paths`` (so writers that dispatch on the
        suffix, like USD's, still work).
    """
    finals = check_outputs(paths, force)
    temps: list[Path] = []
    try:
        for final in finals:
            final.parent.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=final.suffix, dir=final.parent)
            os.close(fd)
            temps.append(Path(name))
        yield temps
        mode = 0o666 & ~_umask()
        for temp, final in zip(temps, finals):
            # mkstemp makes owner-only files; outputs get the usual permissions.
            os.chmod(temp, mode)
            os.replace(temp, final)
    finally:
        for temp in temps:
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()
