"""Inputs for the USD tests: a realistic jaw frame, meshes, rig data and jaw poses.

The rig data are plain arrays shaped like a fitted rig's (pinned envelope
sheets around the chin, RBF centres inside, positive widths), not a fit: the
USD side must carry any valid rig, and it is tested without the rig math.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from usdjaw.author.rig_prim import RigData
from usdjaw.capture.synthetic.anatomy import get_anatomy
from usdjaw.capture.synthetic.meshes import mandible_mesh, skull_mesh
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.transforms import matrix_from_rig_params


@functools.lru_cache(maxsize=None)
def landmarks() -> dict[str, np.ndarray]:
    return TMJModel(get_anatomy("human_a")).landmarks()


def frame() -> np.ndarray:
    """The jaw frame C of the synthetic human (tilted, off the origin: not symmetric)."""
    lm = landmarks()
    return jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"])


@functools.lru_cache(maxsize=None)
def _meshes():
    lm = landmarks()
    # Coarse grids: about a thousand vertices each, enough to test binding and skinning.
    return mandible_mesh(**lm, resolution=6.0), skull_mesh(**lm, resolution=8.0)


def mandible() -> tuple[np.ndarray, np.ndarray]:
    mesh = _meshes()[0]
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)


def skull() -> tuple[np.ndarray, np.ndarray]:
    mesh = _meshes()[1]
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)


def rig_data(seed: int = 0, middle: bool = False, ny: int = 4, nx: int = 5, centers: int = 24) -> RigData:
    """Rig data of the shape a fit produces, with irrational-looking float64 values."""
    rng = np.random.default_rng(seed)
    chin = landmarks()["chin"]
    sy, sx = np.meshgrid(np.linspace(0, 1, ny + 1), np.linspace(0, 1, nx + 1), indexing="ij")
    # Posterior sheet: 20 mm wide at the top narrowing to the bottom point 45 mm lower.
    posterior = np.stack([chin[0] + 10 * (1 - 2 * sx) * (1 - sy), chin[1] - 45 * sy, chin[2] - 2 + 8 * sy], axis=-1)
    posterior[:-1] += rng.normal(scale=0.3, size=posterior[:-1].shape)
    anterior = posterior + np.array([0.0, -1.0, 9.0]) * (1 - sy)[..., None]
    grid = np.stack([posterior, anterior])
    grid[:, -1] = grid[0, -1, 0]  # one bottom point B
    mid = None
    if middle:
        mid = np.stack([posterior + (anterior - posterior) * k / 3 for k in (1, 2)])
        mid[:, :-1] += rng.normal(scale=0.2, size=mid[:, :-1].shape)
        mid[:, -1] = grid[0, -1, 0]
    return RigData(
        frame=frame(),
        reference_point=chin.copy(),
        posterior=grid[0],
        anterior=grid[1],
        centers=chin + rng.normal(scale=8.0, size=(centers, 3)),
        sigmas=rng.uniform(3.0, 6.0, size=centers),
        weights=np.concatenate([rng.normal(scale=0.1, size=(centers, 3)), rng.normal(scale=2.0, size=(centers, 3))], axis=1),
        fit_stats={"mean_mm": 0.0123, "frames": 3000, "per_dof": [0.1, 0.2, 0.3], "solver": {"converged": True, "iterations": 17}},
        corpus_sha256="0" * 63 + "1",
        source={"corpus": "corpus.npz", "landmarks": "landmarks.json"},
        middle=mid,
    )


def random_poses(count: int, seed: int = 0) -> np.ndarray:
    """Seeded random rigid jaw poses J = J(Theta, C) around the realistic frame C.

    Opening up to ~30 degrees, side rotations and translations of a few mm:
    large enough that a convention slip (transpose, quaternion order, C vs
    C^-1) moves the mandible by millimetres.
    """
    rng = np.random.default_rng(seed)
    params = np.column_stack(
        [
            rng.uniform(-0.5, 0.05, count),
            rng.uniform(-0.1, 0.1, count),
            rng.uniform(-0.1, 0.1, count),
            rng.uniform(-3.0, 3.0, count),
            rng.uniform(-3.0, 3.0, count),
            rng.uniform(-2.0, 8.0, count),
        ]
    )
    return matrix_from_rig_params(params, frame())


def write_test_character(folder: Path, name: str = "character.usda", **kwargs) -> Path:
    """The character asset of :func:`rig_data` and the synthetic meshes, in ``folder``."""
    from usdjaw.author.character import write_character

    v_m, f_m = mandible()
    v_s, f_s = skull()
    rig = kwargs.pop("rig", None) or rig_data()
    return write_character(folder / name, v_m, f_m, v_s, f_s, rig, **kwargs)
