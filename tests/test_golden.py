"""Golden layers: what usdjaw writes is compared, as text, with committed baselines.

A change in structure, ordering, metadata or formatting shows up here as a
diff a reviewer can read. After an intended change, regenerate with
``USDJAW_UPDATE_GOLDEN=1 python -m pytest tests/test_golden.py`` and review
the diff of ``tests/golden/`` like any other.
"""

import difflib
import os
import re
from pathlib import Path

import numpy as np

import usd_fixtures as fx
from usdjaw.author.bake import write_animation
from usdjaw.author.character import write_character
from usdjaw.author.controls import ControlCurves

GOLDEN = Path(__file__).parent / "golden"

# A tetrahedron each: the baseline is about the layout, not the meshes.
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def tetra(centre, size):
    return np.asarray(centre) + size * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])


def generate(folder: Path) -> list[Path]:
    lm = fx.landmarks()
    rig = fx.rig_data(ny=3, nx=4, centers=6)
    asset = write_character(folder / "character.usda", tetra(lm["chin"], 5.0), TETRA_FACES,
                            tetra(lm["condyle_left"], 8.0), TETRA_FACES, rig)
    times = np.arange(1.0, 4.0)
    controls = ControlCurves(times, np.array([[0.5, 0.0, 0.0], [0.4, 0.5, 0.2], [0.5, 1.0, 0.5]]), "sliders")
    anim = write_animation(folder / "anim.usda", asset, times, fx.random_poses(3), rig.frame, controls)
    return [asset, anim]


def test_layers_match_the_baselines(tmp_path):
    update = os.environ.get("USDJAW_UPDATE_GOLDEN") == "1"
    for path in generate(tmp_path):
        golden = GOLDEN / path.name
        text = path.read_text()
        if update:
            golden.write_text(text)
            continue
        expected = golden.read_text()
        diff = "".join(difflib.unified_diff(expected.splitlines(True), text.splitlines(True),
                                            f"golden/{path.name}", f"new/{path.name}", n=2))
        assert text == expected, f"{path.name} differs from its baseline:\n{diff[:6000]}"


NUMBER = re.compile(r"-?\d+(\.\d+)?(e[-+]?\d+)?")


def skeleton_of(text: str) -> str:
    """The layer with every number replaced: its structure and ordering alone."""
    return NUMBER.sub("#", text)


def test_other_numbers_same_structure(tmp_path):
    """Different rig values (as from a refit on another corpus) change numbers only."""
    lm = fx.landmarks()
    texts = []
    for seed in (0, 1):
        folder = tmp_path / str(seed)
        folder.mkdir()
        rig = fx.rig_data(seed=seed, ny=3, nx=4, centers=6)
        asset = write_character(folder / "character.usda", tetra(lm["chin"], 5.0), TETRA_FACES, None, None, rig)
        texts.append(asset.read_text())
    assert texts[0] != texts[1]
    assert skeleton_of(texts[0]) == skeleton_of(texts[1])
