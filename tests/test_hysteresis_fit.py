"""Issue 15's figures: the hysteresis-aware rig against the plain rig on random subjects' held-out takes.

Each subject: a 9000-frame corpus (usdjaw synth's default) with glitches and noise; the take's truth is the
simulator's, the rigs see only the corpus and the take's chin track. About 45 s a subject.
"""

import numpy as np
import pytest

from usdjaw.capture.synthetic.realism import REALISM_ON
from usdjaw.capture.synthetic.subject import make_subject
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.hysteresis_rig import HysteresisJawRig, fit_hysteresis_rig
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import weighted_vertex_error

pytestmark = pytest.mark.slow

FRAMES = 9000
FPS = 24.0
#: Off-manifold hysteresis on (the family's 0.75 mm), the seating off: a 4th DOF that neither the chin nor
#: the motion shows, which no rig driven by them can follow (full realism: see test_full_realism_...).
HYSTERESIS_ONLY = REALISM_ON.with_levels(seating_mm=0.0)


def take_errors(s, poses):
    """Mean condyle-point error and mean weighted vertex error (mm) of rig poses on the take."""
    lm, truth = s.landmarks, s.take.poses
    condyle = np.mean([np.linalg.norm(transform_points(poses, q) - transform_points(truth, q), axis=1)
                       for q in (lm.condyle_left, lm.condyle_right)], axis=0)
    vertex = weighted_vertex_error(poses, truth, s.mandible.vertices, lm.vertex_weights(s.mandible.vertices))
    return float(condyle.mean()), float(vertex.mean())


def compare(s):
    plain = fit_empirical_rig(s.corpus_poses, s.landmarks)
    rig = fit_hysteresis_rig(s.corpus_poses, s.landmarks)
    chin = s.take_chin
    plain_errors = take_errors(s, plain.pose_from_chin(chin)[0])
    hyst_poses, _, h = rig.pose_from_chin_track(chin, FPS)
    return plain, rig, plain_errors, take_errors(s, hyst_poses), h


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hysteresis_subjects_condyle_error_halved_vertex_lower_chin_unchanged(seed):
    s = make_subject("random", FRAMES, seed, realism=HYSTERESIS_ONLY)
    plain, rig, (pc, pv), (hc, hv), h = compare(s)
    causal, _, _ = rig.pose_from_chin_track(s.take_chin, FPS, causal=True)
    cc, cv = take_errors(s, causal)
    print(f"seed {seed}: condyle {pc:.4f} -> {hc:.4f} mm ({hc / pc:.2f}x; causal {cc:.4f}), "
          f"vertex {pv:.4f} -> {hv:.4f} mm (causal {cv:.4f}); {rig.stats['hysteresis']}")
    assert rig.delta is not None and rig.stats["hysteresis"]["kept"]
    assert hc <= 0.5 * pc
    assert hv < pv
    assert cc < pc and cv < pv  # the live (causal) variant helps too, less
    # The chin is unchanged: the same envelope and manifold (bit for bit), so the same sliders.
    for name in ("posterior", "anterior", "middle"):
        np.testing.assert_array_equal(getattr(rig.envelope, name), getattr(plain.envelope, name))
    np.testing.assert_array_equal(rig.manifold.weights, plain.manifold.weights)
    np.testing.assert_array_equal(rig.sliders_from_chin(s.take_chin), plain.sliders_from_chin(s.take_chin))
    # h follows the simulator's direction of motion (which the rig never saw): +1 closing is h = 1.
    truth = 0.5 * (1.0 + s.take.closing)
    assert np.corrcoef(h, truth)[0, 1] > 0.9


@pytest.mark.parametrize("seed, realism", [(0, False), (1, False), (0, REALISM_ON.with_levels(hysteresis_mm=0.0)),
                                           (3, REALISM_ON.with_levels(hysteresis_mm=0.0))])
def test_subjects_without_hysteresis_stay_within_5_percent(seed, realism):
    s = make_subject("random", FRAMES, seed, realism=realism)
    plain, rig, (pc, pv), (hc, hv), _ = compare(s)
    print(f"seed {seed} realism {bool(realism)}: condyle {pc:.4f} -> {hc:.4f}, vertex {pv:.4f} -> {hv:.4f} mm; "
          f"{rig.stats['hysteresis']}")
    assert hc <= 1.05 * pc and hv <= 1.05 * pv


def test_full_realism_is_not_worse_and_the_fit_is_deterministic():
    """With the seating on too (0.35 mm, a 4th DOF nothing observable drives) the gain is small but not negative."""
    s = make_subject("random", FRAMES, 0)
    plain, rig, (pc, pv), (hc, hv), _ = compare(s)
    print(f"full realism seed 0: condyle {pc:.4f} -> {hc:.4f}, vertex {pv:.4f} -> {hv:.4f} mm")
    assert hc <= pc and hv <= pv
    again = fit_hysteresis_rig(s.corpus_poses, s.landmarks, plain=plain)
    assert isinstance(again, HysteresisJawRig)
    np.testing.assert_array_equal(again.hysteresis.weights, rig.hysteresis.weights)
