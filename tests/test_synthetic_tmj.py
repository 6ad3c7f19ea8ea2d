"""The synthetic subject's TMJ model and motion repertoire (docs/conventions.md, docs/design-notes.md#synthetic-subject).

Every figure is measured from the model's own output geometry (posed
landmarks, condyle centres, controls) and compared with the anatomical
ranges of docs/design-notes.md#synthetic-subject; nothing is compared with a stored output.
"""

from __future__ import annotations


import numpy as np
import pytest

from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS, Anatomy, get_anatomy
from usdjaw.capture.synthetic.motion import (
    MIN_FRAMES,
    Motion,
    add_measurement_noise,
    corpus_motion,
    take_motion,
)
from usdjaw.capture.synthetic.tmj import EXTREMAL_NAMES, TMJModel
from usdjaw.errors import InputError

HUMANS = ("human_a", "human_b")


# ---------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def models() -> dict[str, TMJModel]:
    return {name: TMJModel(get_anatomy(name)) for name in PRESETS}


@pytest.fixture(scope="module")
def corpora(models) -> dict[str, Motion]:
    return {name: corpus_motion(m, 9000, np.random.default_rng(7)) for name, m in models.items()}


@pytest.fixture(scope="module")
def takes(models) -> dict[str, Motion]:
    return {name: take_motion(m, 2400, np.random.default_rng(8)) for name, m in models.items()}


def posed(poses: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Image (F, 3) of a neutral point under poses (F, 4, 4)."""
    return poses[:, :3, :3] @ point + poses[:, :3, 3]


def chin_of(model: TMJModel, controls: np.ndarray, closing=None) -> np.ndarray:
    return posed(model.poses(np.atleast_2d(controls), closing), model.landmarks()["chin"])


def extremal_chins(model: TMJModel) -> dict[str, np.ndarray]:
    poses = model.extremal_poses()
    return {k: posed(v[None], model.landmarks()["chin"])[0] for k, v in poses.items()}


def contact_controls(model: TMJModel, u_left: np.ndarray, u_right: np.ndarray) -> np.ndarray:
    """Controls with the teeth together: the lowest feasible opening, found by bisection on is_feasible."""
    lo, hi = np.full(len(u_left), -0.3), np.full(len(u_left), 0.3)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ok = model.is_feasible(np.stack([u_left, u_right, mid], axis=-1))
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
    return np.stack([u_left, u_right, hi], axis=-1)


def assert_rigid(poses: np.ndarray) -> None:
    assert poses.ndim == 3 and poses.shape[1:] == (4, 4) and poses.dtype == np.float64
    assert np.all(np.isfinite(poses))
    rot = poses[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(poses), 4)))


def slope_deg(points: np.ndarray) -> np.ndarray:
    """Downward slope (deg) of consecutive displacements to the occlusal (XZ) plane."""
    d = np.diff(points, axis=0)
    return np.degrees(np.arctan2(-d[:, 1], np.hypot(d[:, 0], d[:, 2])))


# ---------------------------------------------------------------------- presets
def test_presets_and_lookup():
    assert DEFAULT_SUBJECT == "human_a" and {"human_a", "human_b", "creature"} <= set(PRESETS)
    assert get_anatomy("human_b") is PRESETS["human_b"]
    with pytest.raises(InputError, match="creature.*human_a.*human_b"):
        get_anatomy("nobody")
    for name, a in PRESETS.items():
        assert a.name == name and a.condyle_left[0] > a.condyle_right[0]  # left is +X
        assert 0.0 < a.noise_translation_mm <= 0.05 and 0.0 < a.noise_rotation_deg <= 0.02


def test_skull_origin_is_not_the_condyle_midpoint(models):
    for m in models.values():
        lm = m.landmarks()
        assert np.linalg.norm(0.5 * (lm["condyle_left"] + lm["condyle_right"])) > 10.0


def test_bad_anatomy_is_rejected():
    a = PRESETS["human_a"]
    with pytest.raises(InputError, match="hinge_limit_deg"):
        Anatomy(**{**a.__dict__, "hinge_limit_deg": 40.0})
    with pytest.raises(InputError, match="condyle_left"):
        Anatomy(**{**a.__dict__, "condyle_left": a.condyle_right, "condyle_right": a.condyle_left})
    with pytest.raises(InputError, match="overbite_mm"):
        Anatomy(**{**a.__dict__, "overbite_mm": -1.0})
    with pytest.raises(InputError, match="TMJModel needs an Anatomy"):
        TMJModel("human_a")


# ---------------------------------------------------------------------- rigid kinematics
def test_poses_rigid_and_finite_everywhere(models, corpora, takes):
    for name, m in models.items():
        assert_rigid(corpora[name].poses)
        assert_rigid(takes[name].poses)
        assert_rigid(np.stack(list(m.extremal_poses().values())))
        assert_rigid(m.poses(m.sample_controls(2000, np.random.default_rng(1))))


def test_identity_at_neutral(models):
    for m in models.values():
        zero = np.zeros((1, 3))
        for closing in (None, np.zeros(1), np.ones(1), np.array([True])):
            np.testing.assert_allclose(m.poses(zero, closing)[0], np.eye(4), atol=1e-12)
        np.testing.assert_allclose(m.extremal_poses()["neutral"], np.eye(4), atol=1e-12)


def test_intercondylar_distance_is_exactly_rigid(models, corpora):
    for name, m in models.items():
        mo, lm = corpora[name], m.landmarks()
        left, right = posed(mo.poses, lm["condyle_left"]), posed(mo.poses, lm["condyle_right"])
        np.testing.assert_allclose(np.linalg.norm(left - right, axis=1), m.intercondylar_distance, atol=1e-9)
        # The condyle centres the joints compute are the posed mandible landmarks.
        c_l, c_r = m.condyle_positions(mo.controls, mo.closing)
        np.testing.assert_allclose(c_l, left, atol=1e-9)
        np.testing.assert_allclose(c_r, right, atol=1e-9)


def test_condyles_stay_on_their_eminence_surfaces(models, corpora, takes):
    for name, m in models.items():
        lm = m.landmarks()
        for mo in (corpora[name], takes[name]):
            for side in ("left", "right"):
                c = posed(mo.poses, lm[f"condyle_{side}"]) - lm[f"condyle_{side}"]
                np.testing.assert_allclose(c[:, 1], m.eminence_height(c[:, 2], side), atol=1e-9)


def test_opening_rotates_about_the_intercondylar_axis(models):
    m = models["human_a"]
    back = m.travel_back
    phis = np.linspace(0.0, m.hinge_limit, 9)
    controls = np.stack([np.full(9, back), np.full(9, back), phis], axis=-1)
    c_l, c_r = m.condyle_positions(controls)
    np.testing.assert_allclose(c_l, c_l[:1].repeat(9, 0), atol=1e-12)  # the axis does not move
    chin = chin_of(m, controls)
    assert np.all(np.diff(chin[:, 1]) < 0) and np.all(np.diff(chin[:, 2]) < 0)  # +phi: chin down and back
    lm = m.landmarks()
    axis0 = (lm["condyle_left"] - lm["condyle_right"]) / m.intercondylar_distance
    axis = (c_l[0] - c_r[0]) / m.intercondylar_distance
    rot = m.poses(controls)[:, :3, :3]
    np.testing.assert_allclose(rot @ axis0, np.broadcast_to(axis, (9, 3)), atol=1e-12)
    # Relative to the closed pose on this axis, every opening is a rotation about the axis itself.
    np.testing.assert_allclose(rot @ rot[0].T @ axis, np.broadcast_to(axis, (9, 3)), atol=1e-12)


def test_pose_is_a_smooth_injective_function_of_the_controls(models):
    for m in models.values():
        c = m.sample_controls(400, np.random.default_rng(3))
        eps = 1e-6
        jac = np.stack([(chin_of(m, c + eps * e) - chin_of(m, c - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
        det = np.linalg.det(jac)
        assert np.all(det < 0) or np.all(det > 0)  # one orientation everywhere: chin <-> controls locally 1:1
        assert np.linalg.svd(jac, compute_uv=False)[:, -1].min() > 0.3


# ---------------------------------------------------------------------- anatomy figures (human_a)
def test_human_a_envelope_figures(models):
    m = models["human_a"]
    p = extremal_chins(m)
    n = p["neutral"]
    assert 45.0 <= np.linalg.norm(p["down"] - n) <= 55.0  # widest opening
    assert 8.0 <= p["front"][2] - n[2] <= 10.0  # protrusion
    assert 8.5 <= p["left"][0] - n[0] <= 10.5  # left is +X
    assert -10.5 <= p["right"][0] - n[0] <= -8.5
    assert p["back"][2] < n[2] and p["down"][1] < n[1] - 40.0
    lm = m.landmarks()
    c_l, c_r = m.condyle_positions(m.extremal_controls()["down"][None])
    for c, c0 in ((c_l[0], lm["condyle_left"]), (c_r[0], lm["condyle_right"])):
        assert 12.0 <= np.linalg.norm(c - c0) <= 14.0  # condyle travel at the widest opening
    assert 93.0 <= m.intercondylar_distance <= 103.0
    assert 95.0 <= np.linalg.norm(lm["chin"] - 0.5 * (lm["condyle_left"] + lm["condyle_right"])) <= 105.0


def test_hinge_only_opening_then_the_condyles_must_translate(models):
    for name, (low, high) in {"human_a": (15.0, 20.0), "human_b": (12.0, 20.0)}.items():
        m = models[name]
        back = m.extremal_controls()["back"]
        q = np.array([m.travel_back, m.travel_back, m.hinge_limit])
        hinge = np.linalg.norm(chin_of(m, q)[0] - chin_of(m, back)[0])
        assert low <= hinge <= high  # P -> Q is pure rotation (see the axis test)
        assert m.is_feasible(q[None])[0]
        assert not m.is_feasible((q + [0.0, 0.0, 0.01])[None])[0]  # more opening needs forward travel
        assert m.is_feasible((q + [0.5, 0.5, 0.01])[None])[0]


def test_eminence_path_slope_flattens(models):
    m = models["human_a"]
    a = m.anatomy
    u = np.linspace(0.0, 14.0, 1401)
    c_l, c_r = m.condyle_positions(np.stack([u, u, np.zeros_like(u)], axis=-1))
    starts = []
    for c, sign in ((c_l, -1.0), (c_r, 1.0)):
        s = slope_deg(c)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])[1:]
        assert np.all(np.diff(s) < 1e-9)  # the slope only ever decreases: a convex-down flattening curve
        starts.append(s[0])
        assert abs(s[0] - (a.eminence_start_deg + sign * 0.5 * a.eminence_asymmetry_deg)) < 0.1
        assert 7.0 <= np.interp(12.0, arc, s) <= 13.0  # ~10 deg after ~12 mm of travel
    assert 37.0 <= np.mean(starts) <= 43.0  # ~40 deg at the start


def test_lateral_excursion_pivots_on_the_working_condyle(models):
    for name in HUMANS:
        m = models[name]
        lm = m.landmarks()
        ex = m.extremal_controls()
        for excursion, working, orbiting in (("left", "left", "right"), ("right", "right", "left")):
            c_l, c_r = m.condyle_positions(ex[excursion][None])
            pos = {"left": c_l[0] - lm["condyle_left"], "right": c_r[0] - lm["condyle_right"]}
            work, orb = pos[working], pos[orbiting]
            medial = 1.0 if orbiting == "right" else -1.0  # toward the midline
            assert np.linalg.norm(work) < 2.0  # the working condyle stays near its fossa
            assert orb[2] > 5.0 and orb[1] < -2.0 and medial * orb[0] > 0.0  # forward, down, medially
            bennett = np.degrees(np.arctan2(abs(orb[0]), orb[2]))
            assert 8.0 <= bennett <= 15.0
            lateral = medial * work[0]  # the working condyle shifts toward the working side (same sign)
            assert 0.0 < lateral <= 1.5


def test_immediate_side_shift(models):
    m = models["human_a"]
    lm = m.landmarks()
    lead = np.array([0.0, 0.5, 1.0, 2.0, 4.0])
    c = contact_controls(m, np.zeros_like(lead), lead)  # right condyle orbits: excursion to the left
    c_l, _ = m.condyle_positions(c)
    shift = c_l[:, 0] - lm["condyle_left"][0]
    assert np.all(np.diff(shift) > 0.0)
    assert 0.3 <= shift[3] <= 1.5  # most of it within the first 2 mm of orbiting travel
    assert shift[3] - shift[0] > 2.0 * (shift[4] - shift[3])  # immediate, then progressive


def test_lateral_moves_roll_the_mandible(models):
    m = models["human_a"]
    rot = m.extremal_poses()["left"][:3, :3]
    roll = np.degrees(np.arctan2(rot[1, 0], rot[0, 0]))  # +X axis tilted toward +Y: left side up
    assert roll > 1.5


def test_teeth_guide_the_top_of_the_envelope(models):
    m = models["human_a"]
    p = extremal_chins(m)
    n, a = p["neutral"], m.anatomy
    # Incisal guidance: protruding with the teeth together the incisors slide down by the overbite.
    assert abs((n[1] - p["front"][1]) - a.overbite_mm) < 0.5
    # Canine guidance: lateral excursions open the teeth; the retruded contact is below neutral.
    assert p["left"][1] < n[1] - 1.0 and p["right"][1] < n[1] - 1.0 and p["back"][1] < n[1]
    # Closing further than contact is infeasible anywhere on the top surface.
    for name in ("back", "front", "left", "right"):
        c = m.extremal_controls()[name]
        assert m.is_feasible(c[None])[0] and not m.is_feasible((c - [0.0, 0.0, 1e-4])[None])[0]


def test_envelope_narrows_to_the_bottom_point(models):
    for m in models.values():
        c = m.sample_controls(20000, np.random.default_rng(2))
        chin = chin_of(m, c)
        p = extremal_chins(m)
        height = (p["neutral"][1] - chin[:, 1]) / (p["neutral"][1] - p["down"][1])
        # Frontal shield: about as wide as the lateral excursions down to mid opening, then closing in on B.
        width = np.array([np.ptp(chin[(height > h0) & (height <= h0 + 0.1), 0]) for h0 in np.arange(0.1, 1.0, 0.1)])
        lateral = p["left"][0] - p["right"][0]
        assert np.all(width[:4] > 0.85 * lateral) and np.all(np.diff(width[4:]) < 0) and width[-1] < 0.2 * lateral
        b = m.extremal_controls()["down"]
        assert m.is_feasible(b[None])[0]
        assert not np.any(m.is_feasible(b + np.array([[0.3, -0.3, 0.0], [-0.3, 0.3, 0.0], [0.0, 0.0, 0.01]])))


def test_extremal_poses_bound_the_sampled_set(models):
    for m in models.values():
        p = extremal_chins(m)
        chin = chin_of(m, m.sample_controls(20000, np.random.default_rng(4)))
        n = p["neutral"]
        tol = 0.05
        # The lateral contact positions are within a few percent of the widest lateral reach, which
        # lies slightly below the teeth (the frontal shield bulges there).
        for reach, extreme in ((chin[:, 0].max(), p["left"][0]), (chin[:, 0].min(), p["right"][0])):
            assert 0.97 <= (reach - n[0]) / (extreme - n[0]) <= 1.06
        assert chin[:, 1].min() >= p["down"][1] - tol and np.linalg.norm(chin - n, axis=1).max() <= np.linalg.norm(
            p["down"] - n
        ) + tol
        assert set(m.extremal_controls()) == set(EXTREMAL_NAMES) == set(m.extremal_poses())
        assert np.all(m.is_feasible(np.stack(list(m.extremal_controls().values()))))


# ---------------------------------------------------------------------- other subjects
def figures(m: TMJModel) -> dict[str, float]:
    p = extremal_chins(m)
    lm = m.landmarks()
    s = slope_deg(m.condyle_positions(np.array([[0.0, 0.0, 0.0], [0.05, 0.05, 0.0]]))[0])[0]
    return {
        "opening": float(np.linalg.norm(p["down"] - p["neutral"])),
        "protrusion": float(p["front"][2] - p["neutral"][2]),
        "jaw": float(np.linalg.norm(lm["chin"] - 0.5 * (lm["condyle_left"] + lm["condyle_right"]))),
        "width": m.intercondylar_distance,
        "slope": float(s),
    }


def test_human_b_differs_measurably(models):
    a, b = figures(models["human_a"]), figures(models["human_b"])
    assert 40.0 <= b["opening"] <= 48.0 and a["opening"] - b["opening"] > 3.0
    assert a["width"] - b["width"] > 3.0 and a["jaw"] - b["jaw"] > 5.0
    assert b["slope"] - a["slope"] > 4.0  # steeper eminence
    assert 93.0 <= b["width"] <= 103.0


def test_creature_has_a_long_jaw_and_a_wide_gape(models):
    c, a = figures(models["creature"]), figures(models["human_a"])
    assert 200.0 <= c["jaw"] <= 260.0 and c["opening"] > 120.0 and c["opening"] > 2.0 * a["opening"]


# ---------------------------------------------------------------------- feasible set API
def test_feasibility_rejects_each_border(models):
    m = models["human_a"]
    bad = np.array(
        [
            [m.travel_back - 0.2, m.travel_back - 0.2, 0.1],  # behind the retruded position
            [m.travel_max + 0.5, m.travel_max + 0.5, m.max_opening],  # beyond the widest travel
            [0.0, 0.0, -0.05],  # teeth interpenetrating
            [0.0, m.lateral_travel + 1.0, 0.1],  # lateral limit
            [2.0, 2.0, m.max_opening],  # opening without the translation the ligament needs
        ]
    )
    assert not np.any(m.is_feasible(bad))
    assert not m.is_feasible(np.array([[0.0, 200.0, 0.0]]))[0]  # impossible, still just False


def test_normalized_map_is_feasible_and_invertible(models):
    rng = np.random.default_rng(5)
    for m in models.values():
        n = np.column_stack([rng.uniform(-1, 1, 5000), rng.uniform(0, 1, 5000), rng.uniform(0, 1, 5000)])
        n[:500, 0] = np.sign(n[:500, 0])  # lateral faces
        n[500:1000, 2] = np.round(n[500:1000, 2])  # top/anterior and posterior faces
        c = m.from_normalized(n)
        assert np.all(m.is_feasible(c))
        inner = (n[:, 1] > 1e-3) & (n[:, 1] < 1 - 1e-3)
        np.testing.assert_allclose(m.to_normalized(c)[inner], n[inner], atol=1e-9)


def test_sample_controls(models):
    for m in models.values():
        c = m.sample_controls(3000, np.random.default_rng(6))
        assert c.shape == (3000, 3) and np.all(m.is_feasible(c))
        np.testing.assert_array_equal(c, m.sample_controls(3000, np.random.default_rng(6)))
        # Uniform in control space: the lateral lead is spread over its whole range, both signs.
        lead = c[:, 1] - c[:, 0]
        assert lead.max() > 0.7 * m.lateral_travel and lead.min() < -0.7 * m.lateral_travel
    with pytest.raises(InputError, match="positive integer"):
        models["human_a"].sample_controls(0, np.random.default_rng(0))
    with pytest.raises(InputError, match="Generator"):
        models["human_a"].sample_controls(5, 42)


def test_bad_arguments_name_the_item_and_the_fix(models):
    m = models["human_a"]
    with pytest.raises(InputError, match=r"\(F, 3\)"):
        m.poses(np.zeros(3))
    with pytest.raises(InputError, match="frame 1 is not finite"):
        m.poses(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    with pytest.raises(InputError, match=r"closing must have shape \(2,\)"):
        m.poses(np.zeros((2, 3)), np.zeros(3))
    with pytest.raises(InputError, match=r"\[-1, 1\]"):
        m.poses(np.zeros((1, 3)), np.array([2.0]))
    with pytest.raises(InputError, match="intercondylar distance"):
        m.poses(np.array([[0.0, 200.0, 0.0]]))
    with pytest.raises(InputError, match="'left' or 'right'"):
        m.eminence_height(np.zeros(1), "middle")


# ---------------------------------------------------------------------- hysteresis
def test_hysteresis_between_opening_and_closing(models):
    for name in HUMANS:
        m = models[name]
        n0 = m.to_normalized(np.zeros((1, 3)))[0]
        p = np.linspace(n0[1], 0.9, 200)
        path = m.from_normalized(np.stack([np.zeros_like(p), p, np.full_like(p, 0.5)], axis=-1))
        opening = m.condyle_positions(path, -np.ones(len(p)))[0]
        closing = m.condyle_positions(path, np.ones(len(p)))[0]
        gap = np.linalg.norm(opening - closing, axis=1)
        assert 0.3 <= gap.max() <= 0.7
        # Opening lags behind (less forward travel) and closing leads.
        assert np.all(opening[:, 2] <= closing[:, 2] + 1e-12)
        # No hysteresis at rest or at a turning point (direction 0), nor at the ends of the border.
        np.testing.assert_array_equal(m.poses(path, np.zeros(len(p))), m.poses(path))
        ends = m.from_normalized(np.array([n0, [0.0, 1.0, 0.5], [0.0, 0.5, 0.0], [0.0, 0.5, 1.0]]))
        np.testing.assert_allclose(m.poses(ends, np.ones(4)), m.poses(ends), atol=1e-12)


def test_travel_hysteresis_stays_on_the_manifold_and_realism_leaves_it(models):
    """The joint model's own hysteresis (shifted travels) stays on its 3-D manifold; the realism's turn does not."""
    from usdjaw.capture.synthetic.realism import Realism, apply_turns, off_manifold_turns

    for m in models.values():
        c = m.sample_controls(3000, np.random.default_rng(9))
        closing = np.random.default_rng(10).uniform(-1.0, 1.0, len(c))
        c_l, c_r = m.condyle_positions(c, closing)
        lm = m.landmarks()
        reached = np.stack(
            [c_l[:, 2] - lm["condyle_left"][2], c_r[:, 2] - lm["condyle_right"][2], c[:, 2]], axis=-1
        )
        assert np.all(m.is_feasible(reached))
        np.testing.assert_allclose(m.poses(reached), m.poses(c, closing), atol=1e-9)
        # Off the manifold: the same controls and chin point, but condyles that no control vector gives
        # with that chin (the chin is one-to-one in the controls, so its pose on the manifold is unique).
        poses = m.poses(c, closing)
        turned = apply_turns(m, poses, off_manifold_turns(m, c, closing, poses, Realism(seating_mm=0.0),
                                                          np.random.default_rng(0)))
        lm = m.landmarks()
        np.testing.assert_allclose(posed(turned, lm["chin"]), posed(poses, lm["chin"]), atol=1e-9)
        assert np.linalg.norm(posed(turned, lm["condyle_left"]) - posed(poses, lm["condyle_left"]), axis=1).max() > 0.2


def test_corpus_hysteresis_is_continuous(models, corpora):
    m, mo = models["human_a"], corpora["human_a"]
    lm = m.landmarks()
    shift = posed(mo.poses, lm["condyle_left"]) - m.condyle_positions(mo.controls)[0]
    assert np.abs(shift).max() <= 0.5 * m.anatomy.hysteresis_mm + 1e-9 and np.abs(shift).max() > 0.1
    assert np.abs(np.diff(shift, axis=0)).max() < 0.3
    assert np.all(np.abs(mo.closing) <= 1.0) and np.any(mo.closing > 0.9) and np.any(mo.closing < -0.9)


# ---------------------------------------------------------------------- motion repertoire
def test_every_frame_feasible(models, corpora, takes):
    for name, m in models.items():
        assert np.all(m.is_feasible(corpora[name].controls))
        assert np.all(m.is_feasible(takes[name].controls))


def test_motion_structure(models, corpora, takes):
    for name in models:
        for mo, frames in ((corpora[name], 9000), (takes[name], 2400)):
            assert mo.controls.shape == (frames, 3) and mo.closing.shape == (frames,)
            assert mo.poses.shape == (frames, 4, 4)
            assert mo.segments[0][1] == 0 and mo.segments[-1][2] == frames
            assert all(a[2] == b[1] for a, b in zip(mo.segments, mo.segments[1:]))
            np.testing.assert_allclose(mo.poses, models[name].poses(mo.controls, mo.closing), atol=0)
    labels = [s[0] for s in corpora["human_a"].segments]
    assert labels == [
        "neutral",
        "sagittal_border",
        "protrusion",
        "horizontal_border",
        "frontal_border",
        "chewing",
        "speech",
        "exploration",
    ]
    assert {"speech", "chewing", "wide_opening", "lateral"} == {s[0] for s in takes["human_a"].segments[1:]}


def test_sagittal_border_visits_the_extremes(models, corpora):
    m, mo = models["human_a"], corpora["human_a"]
    start, stop = next((a, b) for label, a, b in mo.segments if label == "sagittal_border")
    chin = posed(mo.poses[start:stop], m.landmarks()["chin"])
    for name in ("back", "front", "down"):
        assert np.linalg.norm(chin - extremal_chins(m)[name], axis=1).min() < 0.5


def test_time_continuity(models, corpora, takes):
    for name, m in models.items():
        limit = 3.0 if name in HUMANS else 3.0 * figures(m)["jaw"] / 100.0
        short = corpus_motion(m, 1000, np.random.default_rng(13))  # the border repertoire barely fits
        for mo in (corpora[name], takes[name], short):
            chin = posed(mo.poses, m.landmarks()["chin"])
            assert np.linalg.norm(np.diff(chin, axis=0), axis=1).max() < limit


def test_corpus_fills_the_volume(models, corpora, takes):
    for name in HUMANS:
        m = models[name]
        chin_ref = chin_of(m, m.sample_controls(20000, np.random.default_rng(11)))
        lo, hi = chin_ref.min(axis=0), chin_ref.max(axis=0)

        def cells(points):
            return set(map(tuple, np.floor((points - lo) / ((hi - lo) / 6.0)).astype(int)))

        ref = cells(chin_ref)
        corpus = cells(posed(corpora[name].poses, m.landmarks()["chin"]))
        assert len(ref & corpus) >= 0.85 * len(ref)
        # The held-out take stays inside what the corpus captured.
        take = cells(posed(takes[name].poses, m.landmarks()["chin"]))
        assert len(take & corpus) >= 0.9 * len(take)


def test_take_is_not_a_copy_of_the_corpus(models, corpora, takes):
    c, t = corpora["human_a"].controls, takes["human_a"].controls
    nearest = np.min(np.linalg.norm(t[::10, None] - c[None, ::3], axis=2), axis=1)
    assert np.median(nearest) > 1e-3


@pytest.mark.parametrize("frames", [MIN_FRAMES, 300, 20000])
def test_any_length(models, frames):
    m = models["human_a"]
    for make in (corpus_motion, take_motion):
        mo = make(m, frames, np.random.default_rng(0))
        assert len(mo.controls) == frames and np.all(m.is_feasible(mo.controls))
        assert mo.segments[-1][2] == frames and all(a <= b for _, a, b in mo.segments)


def test_determinism(models):
    m = models["human_b"]
    for make in (corpus_motion, take_motion):
        a, b = make(m, 1200, np.random.default_rng(3)), make(m, 1200, np.random.default_rng(3))
        for key in ("controls", "closing", "poses"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        assert a.segments == b.segments
        assert not np.array_equal(a.controls, make(m, 1200, np.random.default_rng(4)).controls)


def test_motion_arguments_are_checked(models):
    m = models["human_a"]
    with pytest.raises(InputError, match=f">= {MIN_FRAMES}"):
        corpus_motion(m, MIN_FRAMES - 1, np.random.default_rng(0))
    with pytest.raises(InputError, match="Generator"):
        take_motion(m, 1000, 0)
    with pytest.raises(InputError, match="TMJModel"):
        corpus_motion(PRESETS["human_a"], 1000, np.random.default_rng(0))


# ---------------------------------------------------------------------- measurement noise
def test_measurement_noise(models, corpora):
    m, mo = models["human_a"], corpora["human_a"]
    a = m.anatomy
    noisy = add_measurement_noise(mo.poses, a, np.random.default_rng(12))
    assert_rigid(noisy)
    np.testing.assert_array_equal(noisy, add_measurement_noise(mo.poses, a, np.random.default_rng(12)))
    delta = noisy @ np.linalg.inv(mo.poses)
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    # |rotation vector| of a 3-D normal with sigma per axis has RMS sigma * sqrt(3).
    assert 0.8 < np.sqrt(np.mean(angle**2)) / (a.noise_rotation_deg * np.sqrt(3)) < 1.2
    centre = np.mean([a.condyle_left, a.condyle_right, a.chin], axis=0)
    moved = posed(noisy, centre) - posed(mo.poses, centre)
    assert 0.8 < np.sqrt(np.mean(moved**2)) / a.noise_translation_mm < 1.2
    with pytest.raises(InputError, match=r"\(F, 4, 4\)"):
        add_measurement_noise(np.eye(4), a, np.random.default_rng(0))
