"""Shared capture scenes: a half-size rig (960x600) around the synthetic subject, rendered once per session."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from usdjaw.capture.render import Renderer, default_session, head_motion, render_sequence
from usdjaw.capture.synthetic.subject import make_subject

#: Image scale of the test rig: 960x600 at f = 1600 px keeps the tests quick.
SCALE = 0.5
#: Frames of the moving test sequence (frame 0 is the neutral pose).
FRAMES = 6


@functools.lru_cache(maxsize=None)
def subject():
    return make_subject("human_a", 60, 0, take_frames=60, noise=False)


def renderer(**options) -> Renderer:
    return default_session(subject().landmarks, scale=SCALE, **options)


def sequence_poses(frames: int = FRAMES, static: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """World skull poses and jaw poses; frame 0 has the teeth together (J = I)."""
    skull = head_motion(frames, np.random.default_rng(1), static=static)
    take = subject().take.poses
    jaw = np.repeat(take[30][None], frames, 0) if static else take[::3][:frames].copy()
    jaw[0] = np.eye(4)
    return skull, jaw


def render_moving(out: Path) -> dict[str, Path]:
    skull, jaw = sequence_poses()
    return render_sequence(out, renderer(), skull, jaw)


def jaw_vertex_error(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-frame front-weighted mandible vertex error (paper §6.1), mm."""
    from usdjaw.solve.frame import jaw_frame
    from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error

    lm = subject().landmarks
    vertices = np.asarray(subject().mandible.vertices, float)
    frame = jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"])
    weights = vertex_weights(vertices, frame, lm["chin"])
    return weighted_vertex_error(estimated, truth, vertices, weights)
