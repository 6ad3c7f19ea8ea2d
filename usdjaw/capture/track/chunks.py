"""A take's chunk folder: each chunk's frame results saved as it arrives, so a re-run resumes (docs/file-formats.md#chunk-folder).

``track(..., chunk_dir=DIR)`` writes ``DIR/manifest.json`` (the take: cube
layout, cameras, options, and per chunk its frames and the key of its
inputs) and one ``chunk-<first>-<last>.npz`` per chunk when it is done,
each through :func:`usdjaw.io.atomic.atomic_outputs`, so a chunk file is
whole or absent. A chunk's key is the SHA-256 of everything its frames
depend on: the usdjaw version, the cameras, the cube layout, the tracking
options, its frame numbers and, per image, its path, size and
modification time. A re-run skips the chunks whose file holds the key the
current inputs give, and tracks the rest again; a file of other inputs
(stale), or one that cannot be read, is never joined.
:func:`assemble_chunks` (``usdjaw capture assemble``) joins a complete
folder into a :class:`TrackResult` from the folder alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from usdjaw._version import __version__
from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs

__all__ = ["CHUNK_FORMAT", "MANIFEST", "ChunkPlan", "assemble_chunks", "decode_results", "encode_results",
           "plan_chunks"]

#: ``format`` of the manifest, and its version.
CHUNK_FORMAT, CHUNK_VERSION = "usdjaw-track-chunks", 1
#: The manifest's file name in a chunk folder.
MANIFEST = "manifest.json"


def _canonical(doc) -> bytes:
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode("utf-8")


def _image_stats(index: dict[str, dict[int, str]], cameras: list[str], frames: list[int]) -> list:
    """Per frame and camera, the image's path, size and modification time (None where there is none)."""
    out = []
    for f in frames:
        for name in cameras:
            path = index.get(name, {}).get(f)
            if path is None:
                out.append(None)
                continue
            try:
                st = os.stat(path)
                out.append([str(path), st.st_size, st.st_mtime_ns])
            except OSError:
                out.append([str(path), None, None])
    return out


def encode_results(results: list, cube_names: list[str]) -> dict[str, np.ndarray]:
    """A chunk's :class:`FrameResult` list as arrays for ``np.savez`` (no pickles).

    Returns
    -------
    dict with ``frames`` (F,), ``pose`` and ``corner_pose`` (F, C, 4, 4) (NaN
    where None), ``tags``, ``views`` (F, C) int, ``rms_px``, ``photo_rms``
    (F, C) float, and ``meta``, a JSON text of the problems, timings, tags
    left out and sightings.
    """
    F, C = len(results), len(cube_names)
    pose = np.full((F, C, 4, 4), np.nan)
    corner = np.full((F, C, 4, 4), np.nan)
    counts = np.zeros((2, F, C), np.int64)
    errors = np.full((2, F, C), np.nan)
    meta = []
    for i, r in enumerate(results):
        cubes = []
        for k, name in enumerate(cube_names):
            o = r.cubes[name]
            if o.pose is not None:
                pose[i, k] = o.pose
            if o.corner_pose is not None:
                corner[i, k] = o.corner_pose
            counts[:, i, k] = o.tags, o.views
            errors[:, i, k] = o.rms_px, o.photo_rms
            cubes.append({"rejected": [list(x) for x in o.rejected], "seen": [list(x) for x in o.seen_tags]})
        meta.append({"problems": list(r.problems), "seconds": dict(r.seconds), "cubes": cubes})
    return {"frames": np.array([r.frame for r in results], np.int64), "pose": pose, "corner_pose": corner,
            "tags": counts[0], "views": counts[1], "rms_px": errors[0], "photo_rms": errors[1],
            "cube_names": np.array(cube_names), "meta": np.array(json.dumps(meta))}


def decode_results(arrays, cube_names: list[str]) -> list:
    """The :class:`FrameResult` list of :func:`encode_results`' arrays (a loaded npz)."""
    from usdjaw.capture.track.results import CubeObservation, FrameResult

    meta = json.loads(str(arrays["meta"]))
    pose, corner = arrays["pose"], arrays["corner_pose"]
    out = []
    for i, f in enumerate(arrays["frames"].tolist()):
        cubes = {}
        for k, name in enumerate(cube_names):
            m = meta[i]["cubes"][k]
            cubes[name] = CubeObservation(
                pose=None if np.isnan(pose[i, k, 0, 0]) else pose[i, k].copy(),
                corner_pose=None if np.isnan(corner[i, k, 0, 0]) else corner[i, k].copy(),
                tags=int(arrays["tags"][i, k]), views=int(arrays["views"][i, k]),
                rms_px=float(arrays["rms_px"][i, k]), photo_rms=float(arrays["photo_rms"][i, k]),
                rejected=[tuple(x) for x in m["rejected"]], seen_tags=[tuple(x) for x in m["seen"]])
        out.append(FrameResult(int(f), cubes, list(meta[i]["problems"]), dict(meta[i]["seconds"])))
    return out


@dataclasses.dataclass
class ChunkPlan:
    """The chunks of one take in a chunk folder.

    Attributes
    ----------
    folder : Path
    chunks : list of list of int
        Each chunk's frames.
    keys : list of str
        Each chunk's input key.
    cube_names : list of str
    stale : list of int
        Chunks whose file was there but not usable (other inputs, unreadable): tracked again.
    """

    folder: Path
    chunks: list[list[int]]
    keys: list[str]
    cube_names: list[str]
    stale: list[int] = dataclasses.field(default_factory=list)

    def path(self, i: int) -> Path:
        return self.folder / f"chunk-{self.chunks[i][0]:06d}-{self.chunks[i][-1]:06d}.npz"

    def load(self, i: int) -> list | None:
        """Chunk ``i``'s results when its file holds this plan's key and frames, else None."""
        try:
            with np.load(self.path(i), allow_pickle=False) as z:
                if str(z["key"]) != self.keys[i] or z["frames"].tolist() != self.chunks[i] or \
                        z["cube_names"].tolist() != self.cube_names:
                    return None
                return decode_results(z, self.cube_names)
        except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError, zipfile.BadZipFile):
            return None

    def finished(self) -> dict[int, list]:
        """The chunks already done for these inputs; the others whose file exists are listed in ``stale``."""
        done = {}
        for i in range(len(self.chunks)):
            if not self.path(i).exists():
                continue
            results = self.load(i)
            if results is None:
                self.stale.append(i)
            else:
                done[i] = results
        return done

    def save(self, i: int, results: list) -> Path:
        """Publish chunk ``i``'s results (whole, or not at all; a stale file is replaced)."""
        arrays = encode_results(results, self.cube_names)
        with atomic_outputs([self.path(i)], force=True) as (tmp,):
            with open(tmp, "wb") as fh:
                np.savez(fh, key=np.array(self.keys[i]), **arrays)
        return self.path(i)


def plan_chunks(folder: os.PathLike | str, context, chunks: list[list[int]]) -> ChunkPlan:
    """The chunk plan of a take, its manifest (re)written in ``folder``.

    Parameters
    ----------
    folder : path
        The chunk folder (created).
    context : TrackContext
    chunks : list of list of int

    Raises
    ------
    CaptureError
        ``folder`` is a file.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise CaptureError(f"{folder}: is a file, not a chunk folder; give a folder for the chunks")
    names = [c.name for c in context.cameras]
    common = {"version": __version__, "cameras": [c.to_json() for c in context.cameras],
              "cubes": context.layout.to_json(), "options": dataclasses.asdict(context.options)}
    keys = [hashlib.sha256(_canonical({**common, "frames": c, "images": _image_stats(context.index, names, c)}))
            .hexdigest() for c in chunks]
    plan = ChunkPlan(folder, chunks, keys, [c.name for c in context.layout.cubes])
    manifest = {
        "format": CHUNK_FORMAT, "format_version": CHUNK_VERSION, "usdjaw": __version__,
        "cameras": names, "cubes": common["cubes"], "options": common["options"],
        "chunks": [{"file": plan.path(i).name, "frames": c, "key": k} for i, (c, k) in enumerate(zip(chunks, keys))],
    }
    path = folder / MANIFEST
    text = json.dumps(manifest, indent=2) + "\n"
    if not path.is_file() or path.read_text(encoding="utf-8", errors="replace") != text:
        with atomic_outputs([path], force=True) as (tmp,):
            tmp.write_text(text, encoding="utf-8")
    return plan


def assemble_chunks(folder: os.PathLike | str, neutral: int):
    """Join a chunk folder into a tracked take, from the folder alone (``usdjaw capture assemble``).

    Parameters
    ----------
    folder : path
        Written by ``track(..., chunk_dir=folder)``.
    neutral : int
        The frame with the teeth together, every cube seen.

    Returns
    -------
    result : TrackResult
    layout : CubeLayout
        The take's cube layout, as the manifest holds it.

    Raises
    ------
    CaptureError
        No manifest, a manifest of another format, a chunk missing, stale
        (written for other inputs than the manifest's) or unreadable, or a
        cube unseen at the neutral frame.
    """
    from usdjaw.capture.cube_json import layout_from_json
    from usdjaw.capture.track.results import assemble

    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.is_dir():
        raise CaptureError(f"{folder}: not a chunk folder (no such folder); give the folder usdjaw capture track "
                           "--chunks wrote")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        ok = manifest.get("format") == CHUNK_FORMAT and manifest.get("format_version") == CHUNK_VERSION
    except FileNotFoundError:
        raise CaptureError(f"{path}: no manifest; {folder} is not a chunk folder of usdjaw capture track") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise CaptureError(f"{path}: cannot read the manifest ({exc}); track the take again") from None
    if not ok:
        raise CaptureError(f"{path}: not a {CHUNK_FORMAT} manifest of version {CHUNK_VERSION}; track the take again")
    layout = layout_from_json(manifest.get("cubes"), f"{path}: cubes")  # the cube JSON's own checks
    entries = manifest.get("chunks")
    if not isinstance(entries, list) or not entries or not all(
            isinstance(e, dict) and isinstance(e.get("frames"), list) and e["frames"]
            and isinstance(e.get("key"), str) for e in entries):
        raise CaptureError(f"{path}: chunks must be a non-empty list of {{file, frames, key}}; track the take again")
    plan = ChunkPlan(folder, [e["frames"] for e in entries], [e["key"] for e in entries],
                     [c.name for c in layout.cubes])
    results, missing, stale = [], [], []
    for i in range(len(entries)):
        if not plan.path(i).exists():
            missing.append(plan.path(i).name)
            continue
        chunk = plan.load(i)
        if chunk is None:
            stale.append(plan.path(i).name)
        else:
            results.extend(chunk)
    if missing or stale:
        parts = [f"{len(missing)} chunk(s) missing ({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''})"
                 if missing else "",
                 f"{len(stale)} stale or unreadable ({', '.join(stale[:3])}{', ...' if len(stale) > 3 else ''})"
                 if stale else ""]
        raise CaptureError(f"{folder}: {'; '.join(p for p in parts if p)} of {len(entries)}; run usdjaw capture "
                           "track with the same inputs and --chunks again to finish them")
    if neutral not in {r.frame for r in results}:
        raise CaptureError(f"{folder}: neutral frame {neutral} is not in the tracked frames "
                           f"{results[0].frame}..{results[-1].frame}; pass --neutral with one of them")
    return assemble(results, layout, neutral, list(manifest["cameras"])), layout
