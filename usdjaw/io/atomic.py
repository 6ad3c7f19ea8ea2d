"""Writing outputs so that nothing is lost: checked up front, written aside, published as one unit.

Every command writes through :func:`atomic_outputs`:

1. :func:`check_outputs` refuses, before any work, an output that exists
   (without ``force``), that is a folder, whose folder cannot be written, or
   that is (or links to) one of the command's inputs.
2. The writers fill temporary files in the output's own folder, named
   ``.NAME.usdjaw-tmp-PID-RANDOM.SUFFIX`` so that they keep the suffix (USD's
   writers dispatch on it) and are recognisable as usdjaw's.
3. On success the temporaries are published together. Without ``force`` each
   is hard-linked to its final name, which fails instead of replacing a file
   another process created meanwhile (two writers started together: the
   second gets :class:`OutputExistsError` and the first result survives).
   With ``force`` an existing output is first moved aside to
   ``.NAME.usdjaw-old-PID-RANDOM``; if any output cannot be placed, the ones
   already placed are removed and the moved ones restored.
4. An exception, Ctrl-C or SIGTERM inside the block removes the temporaries.
   Only SIGKILL can leave them; the next run that writes the same output (or
   ``usdjaw clean``) removes those of processes that no longer run, and puts
   back an output that a killed ``--force`` run had moved aside.

See ``docs/architecture.md#outputs``.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import os
import re
import secrets
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

from usdjaw.errors import OutputError, OutputExistsError, UsdjawError

__all__ = ["USD_SUFFIXES", "check_outputs", "atomic_outputs", "one_unit", "leftovers", "remove_leftovers",
           "OutputError"]

_TMP_TAG, _OLD_TAG = "usdjaw-tmp", "usdjaw-old"
_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?P<tag>usdjaw-tmp|usdjaw-old)-(?P<pid>\d+)-[^.]+(\..*)?$")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


#: Layer formats ``Sdf.Layer.Export`` writes (a .usdz is a package: build it from a .usdc with usdzip).
USD_SUFFIXES = (".usda", ".usdc", ".usd")


def check_outputs(paths: Sequence[os.PathLike | str], force: bool,
                  inputs: Iterable[os.PathLike | str | None] = (),
                  suffixes: Sequence[str] | None = None) -> list[Path]:
    """Refuse, before any work, outputs that cannot or must not be written.

    Parameters
    ----------
    paths : sequence of path-like
        The outputs.
    force : bool
        Whether existing outputs may be replaced.
    inputs : iterable of path-like or None
        The command's input files (None entries are skipped): no output may
        be one of them or a link to one, even with ``force``.
    suffixes : sequence of str, optional
        The file endings these outputs may have (case-insensitive), e.g.
        :data:`USD_SUFFIXES`; a writer dispatching on the suffix would
        otherwise write a format nothing reads back under that name.

    Raises
    ------
    OutputExistsError
        Naming every existing output (a dangling link counts as existing).
    OutputError
        For an output that is a folder, an input, listed twice, or in a
        folder that is a file or not writable.
    """
    out = [Path(p) for p in paths]
    ins = [Path(p) for p in inputs if p is not None]
    seen: dict[str, Path] = {}
    for p in out:
        key = os.path.abspath(p)
        if key in seen:
            raise OutputError(f"{p}: named twice as an output; give each output its own path")
        seen[key] = p
        if p.is_dir():
            raise OutputError(f"{p}: is a folder; give a file name for this output")
        if suffixes is not None and p.suffix.lower() not in suffixes:
            raise OutputError(f"{p}: this output is written as {' / '.join(suffixes)}; give a name ending in "
                              f"{suffixes[0]}" + (" (package a .usdc with usdzip for a .usdz)"
                                                  if p.suffix.lower() == ".usdz" else ""))
        for i in ins:
            if (p.exists() and _same_file(p, i)) or os.path.abspath(p) == os.path.abspath(i):
                raise OutputError(f"{p}: is the input {i}; inputs are never overwritten, choose another output path")
        folder = _existing_ancestor(p.parent)
        if not folder.is_dir():
            raise OutputError(f"{p}: {folder} is a file, not a folder; choose an output path in a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise OutputError(f"{p}: the folder {folder} is not writable; choose another output path")
        free = _free_bytes(folder)
        if free is not None and free < MIN_FREE_BYTES:
            raise OutputError(f"{p}: only {free // 1024} KiB free on the device of {folder}; free some space "
                              "or write elsewhere")
    if not force:
        existing = [str(p) for p in out if os.path.lexists(p)]
        if existing:
            raise OutputExistsError(
                f"output exists: {', '.join(existing)}; pass --force to overwrite, or choose another path"
            )
    return out


#: Refuse to start work when an output's device has less free space than this.
MIN_FREE_BYTES = 1 << 20


def _free_bytes(folder: Path) -> int | None:
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):  # not knowable (e.g. Windows): the write will tell
        return None
    return st.f_bavail * st.f_frsize


def _existing_ancestor(folder: Path) -> Path:
    folder = Path(os.path.abspath(folder))
    while not os.path.lexists(folder) and folder != folder.parent:
        folder = folder.parent
    return folder


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def leftovers(folder: os.PathLike | str, name: str | None = None) -> list[Path]:
    """usdjaw's temporary and moved-aside files in ``folder`` left by processes that no longer run.

    Parameters
    ----------
    folder : path-like
    name : str, optional
        Only those of this output's file name.
    """
    folder = Path(folder)
    found = []
    with contextlib.suppress(OSError):
        for entry in folder.iterdir():
            m = _LEFTOVER.match(entry.name)
            if m and (name is None or m["name"] == name) and not _alive(int(m["pid"])):
                found.append(entry)
    return sorted(found)


def remove_leftovers(folder: os.PathLike | str, name: str | None = None) -> list[Path]:
    """Remove :func:`leftovers`; an output a killed ``--force`` run had moved aside is put back.

    Returns
    -------
    removed : list of Path
        The files removed or restored.
    """
    done = []
    for path in leftovers(folder, name):
        m = _LEFTOVER.match(path.name)
        final = path.with_name(m["name"])
        with contextlib.suppress(OSError):
            if m["tag"] == _OLD_TAG and not os.path.lexists(final):
                os.link(path, final)
            path.unlink()
            done.append(path)
    return done


class _Unit:
    """Outputs of several writers, published together at the end of :func:`one_unit`."""

    def __init__(self) -> None:
        self.temps: list[Path] = []
        self.finals: list[Path] = []
        self.force = True

    def add(self, temps: list[Path], finals: list[Path], force: bool) -> None:
        self.temps += temps
        self.finals += finals
        self.force = self.force and force


_unit: contextvars.ContextVar[_Unit | None] = contextvars.ContextVar("usdjaw_output_unit", default=None)


@contextlib.contextmanager
def one_unit() -> Iterator[None]:
    """Publish every :func:`atomic_outputs` block inside as one unit, at the end, or none of them.

    For commands with several outputs written by different writers (a rig
    file and a fit folder): an error or a signal anywhere inside leaves every
    previous output as it was and no new one.
    """
    if _unit.get() is not None:  # already inside a unit: that one publishes
        yield
        return
    unit = _Unit()
    token = _unit.set(unit)
    try:
        yield
        _publish(unit.temps, unit.finals, unit.force)
    finally:
        _unit.reset(token)
        for temp in unit.temps:
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[os.PathLike | str], force: bool = False,
                   inputs: Iterable[os.PathLike | str | None] = ()) -> Iterator[list[Path]]:
    """Yield temporary paths beside ``paths``; publish them together on success.

    All outputs appear together or not at all: an exception (or Ctrl-C) inside
    the block removes the temporary files and leaves existing files untouched.

    Parameters
    ----------
    paths : sequence of path-like
        Final output paths. Their folders are created.
    force : bool
        Overwrite existing files.
    inputs : iterable of path-like or None
        The command's inputs, never to be written (see :func:`check_outputs`).

    Yields
    ------
    temporaries : list of Path
        Same length and suffixes as ``paths`` (so writers that dispatch on the
        suffix, like USD's, still work).

    Raises
    ------
    OutputExistsError
        Without ``force``, when an output exists before or appears during the work.
    OutputError
        When an output cannot be written (see :func:`check_outputs`; also a
        full disk or a folder that became read-only).
    """
    finals = check_outputs(paths, force, inputs)
    temps: list[Path] = []
    try:
        for final in finals:
            try:
                final.parent.mkdir(parents=True, exist_ok=True)
                remove_leftovers(final.parent, final.name)
                fd, name = tempfile.mkstemp(prefix=f".{final.name}.{_TMP_TAG}-{os.getpid()}-",
                                            suffix=final.suffix, dir=final.parent)
            except OSError as exc:
                raise _output_error(final, exc) from None
            os.close(fd)
            temps.append(Path(name))
        try:
            yield temps
        except OSError as exc:
            if isinstance(exc, UsdjawError):
                raise
            bad = next((t for t in temps if exc.filename and _same_file(Path(exc.filename), t)), None)
            if bad is not None:
                raise _output_error(finals[temps.index(bad)], exc) from None
            if exc.errno in _DISK_ERRNOS and not exc.filename:  # a write() without a file name: ours
                raise _output_error(finals[0] if len(finals) == 1 else finals[0].parent, exc) from None
            raise
        unit = _unit.get()
        if unit is not None:
            unit.add(temps, finals, force)
            temps = []  # the unit publishes and removes them
        else:
            _publish(temps, finals, force)
    finally:
        for temp in temps:
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()


_DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO}


def _output_error(final: Path, exc: OSError) -> OutputError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return OutputError(f"{final}: no space left on the device; free some space or write elsewhere")
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return OutputError(f"{final}: cannot write there ({exc.strerror}); choose another output path")
    return OutputError(f"{final}: cannot be written ({exc.strerror or exc}); choose another output path")


def _publish(temps: list[Path], finals: list[Path], force: bool) -> None:
    mode = 0o666 & ~_umask()
    moved: list[tuple[Path, Path]] = []  # (final, where its old version waits)
    placed: list[Path] = []
    try:
        for temp, final in zip(temps, finals):
            # mkstemp makes owner-only files; outputs get the usual permissions.
            os.chmod(temp, mode)
            if final.is_dir() and not final.is_symlink():
                raise OutputError(f"{final}: became a folder while this command ran; nothing was written")
            if force and os.path.lexists(final):
                aside = final.with_name(f".{final.name}.{_OLD_TAG}-{os.getpid()}-{secrets.token_hex(4)}")
                os.rename(final, aside)
                moved.append((final, aside))
            try:
                os.link(temp, final)
            except FileExistsError:
                raise OutputExistsError(
                    f"output exists: {final} (written by another process while this one ran); "
                    "pass --force to overwrite, or choose another path"
                ) from None
            except OSError as exc:
                if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                    raise _output_error(final, exc) from None
                # A file system without hard links: a rename, still atomic, can clobber.
                if os.path.lexists(final):
                    raise OutputExistsError(f"output exists: {final}; pass --force to overwrite") from None
                os.rename(temp, final)
            placed.append(final)
    except BaseException:
        for final in placed:
            with contextlib.suppress(OSError):
                final.unlink()
        for final, aside in moved:
            with contextlib.suppress(OSError):
                os.rename(aside, final)
        raise
    for _, aside in moved:
        with contextlib.suppress(OSError):
            aside.unlink()
