"""Corpus of jaw poses: ``.npz`` with ``poses`` (F,4,4), optional ``times`` and ``skull``."""

from __future__ import annotations

import hashlib
import io as _io
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.errors import CorpusError
from usdjaw.solve.transforms import RIGID_TOLERANCE, invert_rigid, rigidity_error

__all__ = ["Corpus", "load_corpus", "save_corpus", "check_pose_stack", "file_sha256"]


@dataclass
class Corpus:
    """Jaw poses relative to the skull (docs/conventions.md#jaw-poses).

    Attributes
    ----------
    poses : ndarray, shape (F, 4, 4)
    times : ndarray, shape (F,)
        Time codes (frame numbers).
    source : str
        Where it came from, for messages and provenance.
    sha256 : str
        Hash of the source file's bytes ("" for in-memory corpora).
    """

    poses: np.ndarray
    times: np.ndarray
    source: str = "<memory>"
    sha256: str = ""

    def __len__(self) -> int:
        return len(self.poses)


def file_sha256(path: os.PathLike | str) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_pose_stack(arr: np.ndarray, source: str, key: str = "poses") -> np.ndarray:
    """Validate an ``(F, 4, 4)`` stack of rigid transforms; name the first bad frame.

    Raises
    ------
    CorpusError
    """
    if arr.dtype.kind not in "fiu":
        raise CorpusError(f"{source}: '{key}' has dtype {arr.dtype}; it must hold numbers")
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise CorpusError(f"{source}: '{key}' must have shape (F, 4, 4), got {arr.shape}")
    if len(arr) == 0:
        raise CorpusError(f"{source}: '{key}' holds no frames")
    finite = np.isfinite(arr).all(axis=(1, 2))
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise CorpusError(
            f"{source}: '{key}' frame {bad[0]} has NaN or infinite entries "
            f"({len(bad)} such frames); drop or re-track those frames"
        )
    with np.errstate(all="ignore"):
        err = rigidity_error(arr)
    # "not <=": a NaN deviation (entries near the float limit overflow) is not rigid either.
    if np.any(~(err <= RIGID_TOLERANCE)):
        bad = np.flatnonzero(~(err <= RIGID_TOLERANCE))
        raise CorpusError(
            f"{source}: '{key}' frame {bad[0]} is not a rigid transform (deviation {err[bad[0]]:.3g}, "
            f"tolerance {RIGID_TOLERANCE:g}; {len(bad)} such frames); poses must be rotations plus "
            "translations with bottom row [0, 0, 0, 1], column-vector convention"
        )
    return arr


def load_corpus(path: os.PathLike | str) -> Corpus:
    """Load and validate a corpus ``.npz`` (never unpickles).

    When the file holds ``skull`` world poses, ``poses`` are world jaw poses
    and the result is ``J = S^-1 J_world`` (paper Eq. 5).

    Raises
    ------
    CorpusError
        Naming the file, the array and the frame.
    """
    path = Path(path)
    src = str(path)
    if path.is_dir():
        raise CorpusError(f"{src}: is a folder, not a corpus file; give the .npz file's path")
    if not path.is_file():
        raise CorpusError(f"{src}: corpus file not found")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        # np.load would take anything else for a pickle; say what it is instead.
        raise CorpusError(f"{src}: not a readable .npz corpus (no zip header); write it with numpy.savez")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except ValueError as exc:
        if "pickle" in str(exc):
            raise CorpusError(
                f"{src}: holds pickled objects, which usdjaw never loads; save plain float arrays "
                "with numpy.savez"
            ) from None
        raise CorpusError(f"{src}: not a readable .npz corpus ({exc})") from None
    except MemoryError:
        raise CorpusError(f"{src}: an array's header declares more data than can be loaded; the file is damaged, "
                          "write it again with numpy.savez") from None
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise CorpusError(f"{src}: not a readable .npz corpus ({exc})") from None
    except Exception as exc:  # a damaged member: zlib.error, SyntaxError / TokenError from its header, ...
        raise CorpusError(f"{src}: not a readable .npz corpus (damaged: {type(exc).__name__}: {exc})") from None
    if "poses" not in arrays:
        raise CorpusError(f"{src}: no 'poses' array (found: {', '.join(sorted(arrays)) or 'nothing'})")
    poses = check_pose_stack(arrays["poses"], src)
    if "skull" in arrays:
        skull = check_pose_stack(arrays["skull"], src, "skull")
        if skull.shape != poses.shape:
            raise CorpusError(f"{src}: 'skull' has shape {skull.shape} but 'poses' has {poses.shape}")
        with np.errstate(all="ignore"):
            poses = invert_rigid(skull) @ poses
        # Translations near the float limit overflow in S^-1 J: the product must be finite too.
        check_pose_stack(poses, src, "poses relative to skull")
    times = np.arange(len(poses), dtype=np.float64)
    if "times" in arrays:
        times = np.asarray(arrays["times"])
        if times.dtype.kind not in "fiu" or times.shape != (len(poses),):
            raise CorpusError(f"{src}: 'times' must be {len(poses)} numbers, got shape {times.shape}")
        times = times.astype(np.float64)
        if not np.isfinite(times).all():
            raise CorpusError(f"{src}: 'times' frame {np.flatnonzero(~np.isfinite(times))[0]} is not finite")
    return Corpus(poses=poses, times=times, source=src, sha256=file_sha256(path))


def save_corpus(path: os.PathLike | str, poses: np.ndarray, times: np.ndarray | None = None) -> None:
    """Write ``poses`` (and ``times``) as an uncompressed ``.npz`` at exactly ``path``."""
    arrays = {"poses": np.asarray(poses, dtype=np.float64)}
    if times is not None:
        arrays["times"] = np.asarray(times, dtype=np.float64)
    buffer = _io.BytesIO()
    np.savez(buffer, **arrays)
    Path(path).write_bytes(buffer.getvalue())
