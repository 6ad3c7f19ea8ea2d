"""Helpers shared by the driver tests: baked layers read back through UsdSkel, and fitted rig assets."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from conftest import cached_rig, cached_subject
from pxr import Usd, UsdSkel

from usdjaw.author.convert import numpy_matrix_array
from usdjaw.solve.transforms import invert_rigid


def baked_poses(anim: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times (T,) and jaw poses J_t (T, 4, 4) as UsdSkel evaluates a baked layer: the jaw joint's
    skeleton-space transform times the inverse of its rest transform."""
    stage = Usd.Stage.Open(str(anim))
    skeleton = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    query = UsdSkel.Cache().GetSkelQuery(skeleton)
    rest = numpy_matrix_array(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))[1]
    times = np.array(query.GetAnimQuery().GetJointTransformTimeSamples())
    poses = np.stack([numpy_matrix_array(query.ComputeJointSkelTransforms(Usd.TimeCode(t)))[1] for t in times])
    return times, poses @ invert_rigid(rest)


@functools.lru_cache(maxsize=None)
def fitted_asset(folder: str, name: str = "human_a") -> Path:
    """The fitted rig of :func:`conftest.cached_rig` as a character asset in ``folder``."""
    from usdjaw.author.rig_files import write_rig_asset

    subject = cached_subject(name)
    return write_rig_asset(Path(folder) / f"{name}_rig.usda", cached_rig(name), subject.mandible, subject.skull)


def dominant_frequency(signal: np.ndarray, fps: float) -> float:
    """Frequency (Hz) of the largest peak of the spectrum of ``signal`` (mean removed, zero-padded 64x)."""
    x = np.asarray(signal, dtype=np.float64) - np.mean(signal)
    n = 64 * len(x)
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x)), n))
    return float(np.fft.rfftfreq(n, 1.0 / fps)[np.argmax(spectrum[1:]) + 1])
