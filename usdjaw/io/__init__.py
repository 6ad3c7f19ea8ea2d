"""Files: the interchange formats of docs/file-formats.md, read with validation, written atomically."""

from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.corpus import Corpus, load_corpus, save_corpus
from usdjaw.io.landmarks import LANDMARK_KEYS, Landmarks, load_landmarks, save_landmarks
from usdjaw.io.mesh import load_mesh_vertices
from usdjaw.io.curves import read_curves, write_curves

__all__ = [
    "atomic_outputs",
    "check_outputs",
    "Corpus",
    "load_corpus",
    "save_corpus",
    "LANDMARK_KEYS",
    "Landmarks",
    "load_landmarks",
    "save_landmarks",
    "load_mesh_vertices",
    "read_curves",
    "write_curves",
]
