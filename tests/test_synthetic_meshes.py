"""Procedural mandible and skull meshes of the synthetic subject.

The checks are geometric: closed 2-manifolds with outward winding, sized and
placed by the landmarks, shaped like an arch rather than a box, and the two
bones fitting together at the neutral pose (teeth in occlusion, condyles in
their fossae, no interpenetration).
"""

from __future__ import annotations


import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from usdjaw.capture.synthetic.meshes import mandible_mesh, skull_mesh
from usdjaw.errors import InputError, LandmarkError

HUMAN = dict(condyle_left=(50.0, -8.0, -15.0), condyle_right=(-50.0, -8.0, -15.0),
             chin=(0.0, -48.0, 62.0))
CREATURE = dict(condyle_left=(80.0, -20.0, -40.0), condyle_right=(-80.0, -20.0, -40.0),
                chin=(0.0, -60.0, 190.0))
PRESETS = {"human": HUMAN, "creature": CREATURE}


@pytest.fixture(scope="module")
def meshes() -> dict[str, tuple[trimesh.Trimesh, trimesh.Trimesh]]:
    """(mandible, skull) per preset, built once."""
    return {name: (mandible_mesh(**lm), skull_mesh(**lm)) for name, lm in PRESETS.items()}


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of (n, 3) points: ~1 inside a closed mesh, ~0 outside.

    Van Oosterom-Strackee solid angles; needs no spatial index (rtree is not
    installed).
    """
    tri = mesh.vertices[mesh.faces]
    out = []
    for chunk in np.array_split(np.atleast_2d(points), max(1, len(points) // 16)):
        a, b, c = (tri[None, :, i] - chunk[:, None] for i in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        dot = lambda u, v: np.einsum("ijk,ijk->ij", u, v)  # noqa: E731
        den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
        out.append(np.arctan2(det, den).sum(axis=1) / (2 * np.pi))
    return np.concatenate(out)


def surface_distance(mesh: trimesh.Trimesh, point) -> float:
    """Exact distance from a point to the mesh surface (brute force)."""
    point = np.asarray(point, dtype=float)
    tri = mesh.vertices[mesh.faces]
    closest = trimesh.triangles.closest_point(tri, np.repeat(point[None], len(tri), axis=0))
    return float(np.linalg.norm(closest - point, axis=1).min())


def jaw_size(lm) -> tuple[float, float]:
    """Intercondylar distance and condyle-midpoint-to-chin distance, mm."""
    left, right, chin = (np.asarray(lm[k], float)
                         for k in ("condyle_left", "condyle_right", "chin"))
    return float(np.linalg.norm(left - right)), float(np.linalg.norm(chin - (left + right) / 2))


# -- surface ------------------------------------------------------------


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("bone", ["mandible", "skull"])
def test_closed_outward_manifold(meshes, preset, bone):
    mesh = meshes[preset][0 if bone == "mandible" else 1]
    assert mesh.vertices.dtype == np.float64
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.body_count == 1
    assert mesh.volume > 0
    area = mesh.area_faces
    assert area.min() > 1e-3 * area.mean(), "degenerate faces"
    assert len(np.unique(np.sort(mesh.faces, axis=1), axis=0)) == len(mesh.faces)


@pytest.mark.parametrize("preset", PRESETS)
def test_vertex_budget(meshes, preset):
    mandible, skull = meshes[preset]
    assert 2000 <= len(mandible.vertices) <= 6500
    assert len(skull.vertices) <= 15000



# -- shape and placement -------------------------------------------------


@pytest.mark.parametrize("preset", PRESETS)
def test_mandible_spans_the_landmarks(meshes, preset):
    lm = PRESETS[preset]
    mandible = meshes[preset][0]
    lo, hi = mandible.bounds
    assert lo[0] <= lm["condyle_right"][0] and hi[0] >= lm["condyle_left"][0]
    assert hi[2] >= lm["chin"][2], "the body must reach the chin"
    assert lo[1] < lm["chin"][1] - 10.0, "the symphysis hangs below the reference point"
    for name in ("condyle_left", "condyle_right"):
        inside = winding_number(mandible, np.array([lm[name]]))[0] > 0.5
        assert inside or surface_distance(mandible, lm[name]) <= 2.0, name
    assert surface_distance(mandible, lm["chin"]) <= 3.0


@pytest.mark.parametrize("preset", PRESETS)
def test_mandible_is_a_hollow_arch_not_a_box(meshes, preset):
    lm = PRESETS[preset]
    mandible = meshes[preset][0]
    assert mandible.volume / mandible.convex_hull.volume < 0.5
    # The floor of the mouth, between the two halves of the body, is empty.
    mid = (np.asarray(lm["condyle_left"]) + lm["condyle_right"]) / 2
    inside_arch = mid + 0.6 * (np.asarray(lm["chin"]) - mid)
    assert winding_number(mandible, inside_arch[None])[0] < 0.5


@pytest.mark.parametrize("preset", PRESETS)
def test_upper_teeth_sit_above_the_chin(meshes, preset):
    lm = PRESETS[preset]
    width, depth = jaw_size(lm)
    mandible, skull = meshes[preset]
    assert skull.bounds[0][1] > mandible.bounds[0][1], "skull above the mandible's lower border"
    # Walk up from the reference point, beside the mid-plane (through an
    # upper central incisor): the skull starts within a few crown heights.
    heights = np.linspace(0.0, 0.3 * depth, 31)
    column = np.asarray(lm["chin"]) + np.stack(
        [np.full_like(heights, 0.03 * width), heights, np.zeros_like(heights)], axis=1)
    inside = winding_number(skull, column) > 0.5
    assert inside.any()
    assert heights[inside].min() < 0.15 * depth


@pytest.mark.parametrize("preset", PRESETS)
def test_condyles_sit_in_fossae(meshes, preset):
    lm = PRESETS[preset]
    width, _ = jaw_size(lm)
    skull = meshes[preset][1]
    for name in ("condyle_left", "condyle_right"):
        centre = np.asarray(lm[name])
        assert winding_number(skull, centre[None])[0] < 0.5, "condyle buried in the skull"
        assert surface_distance(skull, centre) < 0.1 * width, "no fossa over the condyle"
        roof = skull.vertices[np.linalg.norm(skull.vertices[:, [0, 2]] - centre[[0, 2]], axis=1)
                              < 0.03 * width]
        above = roof[roof[:, 1] > centre[1], 1]
        assert above.size and above.min() - centre[1] < 0.1 * width


@pytest.mark.parametrize("preset", PRESETS)
def test_bones_do_not_interpenetrate(meshes, preset):
    mandible, skull = meshes[preset]
    # A vertex of one bone inside the other lies close to the other's
    # surface (the bones only meet at the teeth and the joints), so the
    # winding-number test runs on the vertices near the other mesh.
    near = 3.0 * jaw_size(PRESETS[preset])[0] / 100.0
    for mesh, other in ((mandible, skull), (skull, mandible)):
        gap, _ = cKDTree(other.vertices).query(mesh.vertices)
        close = mesh.vertices[gap < near][::2]
        assert len(close) > 10, "the bones should meet at the teeth and joints"
        assert np.all(winding_number(other, close) < 0.5)


# -- behaviour -----------------------------------------------------------


@pytest.mark.parametrize("build", [mandible_mesh, skull_mesh])
def test_deterministic(build):
    a, b = build(**HUMAN), build(**HUMAN)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.faces, b.faces)


def test_follows_a_rigid_motion_of_the_landmarks():
    angle = np.radians(25.0)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    shift = np.array([3.0, -7.0, 11.0])
    moved = {k: rot @ np.asarray(v) + shift for k, v in HUMAN.items()}
    for build in (mandible_mesh, skull_mesh):
        reference, result = build(**HUMAN), build(**moved)
        assert np.array_equal(reference.faces, result.faces)
        np.testing.assert_allclose(result.vertices, reference.vertices @ rot.T + shift, atol=1e-6)


def test_chin_off_the_mid_plane():
    lm = dict(HUMAN, chin=(4.0, -48.0, 62.0))
    mandible = mandible_mesh(**lm)
    assert mandible.is_watertight and mandible.volume > 0
    assert surface_distance(mandible, lm["chin"]) <= 3.0
    assert winding_number(mandible, np.array([lm["condyle_left"]]))[0] > 0.5


def test_resolution_sets_the_density():
    coarse, fine = mandible_mesh(**HUMAN, resolution=3.0), mandible_mesh(**HUMAN, resolution=2.0)
    assert len(fine.vertices) > 1.8 * len(coarse.vertices)
    assert fine.is_watertight and coarse.is_watertight


@pytest.mark.parametrize("lm", [
    dict(HUMAN, condyle_right=HUMAN["condyle_left"]),             # coincident condyles
    dict(HUMAN, chin=(0.0, -48.0, -40.0)),                        # chin behind the condyles
    dict(HUMAN, condyle_right=(50.0, -108.0, -15.0)),             # condyles stacked vertically
    dict(HUMAN, chin=(0.0, np.nan, 62.0)),
    dict(HUMAN, chin=(0.0, -48.0)),
])
def test_degenerate_landmarks_are_rejected(lm):
    with pytest.raises(LandmarkError):
        mandible_mesh(**lm)


@pytest.mark.parametrize("resolution", [0.0, -1.0, float("nan"), 0.02])
def test_bad_resolution_is_rejected(resolution):
    with pytest.raises(InputError):
        skull_mesh(**HUMAN, resolution=resolution)
