"""Speed and accuracy of the empirical rig, against scipy's RBFInterpolator as the peer.

Prints, for 9,000 frames of the default synthetic subject:
- the full empirical-rig fit time (target <= 15 s);
- batched sliders -> pose and chin -> pose throughput (target >= 1,000,000 poses/s on 2 cores);
- single-query latency of both, median of 2,000 calls (target <= 50 us);
- chin -> pose accuracy on the held-out take, and the same accuracy and speed for
  ``scipy.interpolate.RBFInterpolator`` fitted on the same (chin point, Theta) pairs;
- the hysteresis-aware rig next to its plain rig, both fitted on a random human with off-manifold
  hysteresis (``--hysteresis-seed``): poses per second (sliders and chin, with h per point), single-query
  latency, a chin track driven with h from its motion, and both rigs' condyle error on the take.

    python benchmarks/rig_eval.py [--frames 9000] [--hysteresis-seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def timed(fn, *args, repeat: int = 3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def median_latency_us(fn, queries) -> float:
    """Median time (us) of ``fn`` called on one query at a time."""
    times = []
    for q in queries:
        t = time.perf_counter()
        fn(q)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=9000)
    parser.add_argument("--queries", type=int, default=1_000_000)
    parser.add_argument("--hysteresis-seed", type=int, default=0, help="random human for the hysteresis rig")
    args = parser.parse_args()

    from scipy.interpolate import RBFInterpolator

    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.empirical import EmpiricalJawRig
    from usdjaw.solve.empirical_fit import fit_empirical_rig
    from usdjaw.solve.envelope import Envelope
    from usdjaw.solve.evaluation import error_stats
    from usdjaw.solve.traditional import fit_traditional
    from usdjaw.solve.transforms import matrix_from_rig_params, transform_points
    from usdjaw.solve.vertex_error import weighted_vertex_error

    subject = make_subject(frames=args.frames, seed=0)
    lm = subject.landmarks
    vertices = np.asarray(subject.mandible.vertices)

    t0 = time.perf_counter()
    rig = fit_empirical_rig(subject.corpus_poses, lm)
    fit_seconds = time.perf_counter() - t0

    rng = np.random.default_rng(1)
    sliders = rng.random((args.queries, 3))
    chin_q = rig.chin_from_sliders(sliders)
    t_sliders, _ = timed(rig.pose_from_sliders, sliders)
    # Before the envelope's inside/outside grid exists every chin point takes the Newton inverse.
    fresh = EmpiricalJawRig(rig.frame, rig.reference_point,
                            Envelope(rig.envelope.posterior, rig.envelope.anterior, rig.envelope.middle), rig.manifold)
    latency_unprepared = median_latency_us(fresh.pose_from_chin, chin_q[:200])
    t0 = time.perf_counter()
    rig.prepare_direct_manipulation()
    t_prepare = time.perf_counter() - t0
    t_chin, _ = timed(rig.pose_from_chin, chin_q)

    latency_us = {
        name: median_latency_us(fn, queries[:2000])
        for name, fn, queries in (("sliders", rig.pose_from_sliders, sliders), ("chin", rig.pose_from_chin, chin_q))
    }

    take = subject.take.poses
    chin_take = transform_points(take, lm.chin)
    weights = lm.vertex_weights(vertices)
    ours, _ = rig.pose_from_chin(chin_take)
    ours_err = error_stats(weighted_vertex_error(ours, take, vertices, weights))

    # The peer: scipy's RBF interpolation of Theta over the same chin points.
    six = fit_traditional(subject.corpus_poses, lm.frame, "6dof", rotation_scale=lm.reach)
    chin_corpus = transform_points(six.poses, lm.chin)
    t0 = time.perf_counter()
    peer = RBFInterpolator(chin_corpus, six.params, neighbors=64, smoothing=1e-3, kernel="thin_plate_spline")
    peer_fit = time.perf_counter() - t0
    peer_poses = matrix_from_rig_params(peer(chin_take), six.frame)
    peer_err = error_stats(weighted_vertex_error(peer_poses, take, vertices, weights))
    n_peer = min(args.queries, 100_000)
    t_peer, _ = timed(lambda q: matrix_from_rig_params(peer(q), six.frame), chin_q[:n_peer], repeat=1)

    print(f"empirical rig, {args.frames} frames of the default synthetic subject, {args.queries} queries")
    print(f"  full fit: {fit_seconds:.2f} s (target <= 15 s); {rig.stats.get('centers')} centres")
    print(f"  sliders -> pose: {args.queries / t_sliders:,.0f} poses/s (target >= 1,000,000)")
    print(f"  chin -> pose:    {args.queries / t_chin:,.0f} poses/s (incl. projection; target >= 1,000,000)")
    print(f"                   after building the envelope's inside/outside grid once: {t_prepare:.2f} s "
          "(rig.prepare_direct_manipulation(), or by itself after 200,000 queried points)")
    for name, us in latency_us.items():
        print(f"  single query ({name} -> pose): median {us:.1f} us (target <= 50 us)")
    print(f"  single query (chin -> pose) before the grid exists: median {latency_unprepared:.1f} us")
    print("  held-out take, chin -> pose, weighted vertex error (mm):")
    print(f"    usdjaw empirical rig     mean {ours_err.mean_mm:.4f}  p95 {ours_err.p95_mm:.4f}  max {ours_err.max_mm:.4f}")
    print(f"    scipy RBFInterpolator    mean {peer_err.mean_mm:.4f}  p95 {peer_err.p95_mm:.4f}  max {peer_err.max_mm:.4f}")
    print(f"  scipy RBFInterpolator: fit {peer_fit:.2f} s, {n_peer / t_peer:,.0f} poses/s "
          f"-> usdjaw chin -> pose is {(args.queries / t_chin) / (n_peer / t_peer):.1f}x its throughput")
    hysteresis_section(args)


def hysteresis_section(args) -> None:
    """The hysteresis-aware rig against its own plain rig, on one subject, in this run."""
    from usdjaw.capture.synthetic.realism import REALISM_ON
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.empirical_fit import fit_empirical_rig
    from usdjaw.solve.hysteresis_rig import fit_hysteresis_rig, hysteresis_take_errors

    s = make_subject("random", args.frames, args.hysteresis_seed, realism=REALISM_ON.with_levels(seating_mm=0.0))
    plain = fit_empirical_rig(s.corpus_poses, s.landmarks)
    t0 = time.perf_counter()
    rig = fit_hysteresis_rig(s.corpus_poses, s.landmarks, plain=plain)
    term_seconds = time.perf_counter() - t0
    rig.prepare_direct_manipulation()
    rng = np.random.default_rng(2)
    sliders = rng.random((args.queries, 3))
    h = rng.random(args.queries)
    chin_q = plain.chin_from_sliders(sliders)
    rows = []
    for name, fn_s, fn_c in (
        ("plain", plain.pose_from_sliders, plain.pose_from_chin),
        ("hysteresis", lambda q: rig.pose_from_sliders(q, h[: len(q)]), lambda q: rig.pose_from_chin(q, h[: len(q)])),
    ):
        t_s, _ = timed(fn_s, sliders)
        t_c, _ = timed(fn_c, chin_q)
        one_s = plain.pose_from_sliders if name == "plain" else (lambda q: rig.pose_from_sliders(q, 0.8))
        one_c = plain.pose_from_chin if name == "plain" else (lambda q: rig.pose_from_chin(q, 0.8))
        rows.append((name, args.queries / t_s, args.queries / t_c, median_latency_us(one_s, sliders[:2000]),
                     median_latency_us(one_c, chin_q[:2000])))
    take_chin = s.take_chin
    t_track, _ = timed(lambda c: rig.pose_from_chin_track(c, 24.0), take_chin)
    t_plain_track, _ = timed(plain.pose_from_chin, take_chin)
    errors = hysteresis_take_errors(rig, s.take.poses, s.landmarks, s.mandible.vertices)
    print(f"hysteresis-aware rig, random human {args.hysteresis_seed} (off-manifold hysteresis on, seating off), "
          f"{args.frames} frames; Delta fitted in {term_seconds:.2f} s after the plain rig; {rig.stats['hysteresis']}")
    print(f"  {'rig':<11} {'sliders poses/s':>16} {'chin poses/s':>14} {'1 slider query':>15} {'1 chin query':>13}")
    for name, ps, pc, ls, lc in rows:
        print(f"  {name:<11} {ps:16,.0f} {pc:14,.0f} {ls:12.1f} us {lc:10.1f} us")
    print(f"  -> hysteresis / plain throughput: sliders {rows[1][1] / rows[0][1]:.2f}x, chin {rows[1][2] / rows[0][2]:.2f}x;"
          f" single query {rows[1][3] / rows[0][3]:.2f}x / {rows[1][4] / rows[0][4]:.2f}x the time")
    print(f"  take's chin track ({len(take_chin)} frames), h from its motion: {t_track * 1e3:.1f} ms "
          f"(plain rig on the same points: {t_plain_track * 1e3:.1f} ms)")
    print(f"  take error, mean: condyle {errors['condyle_plain'].mean():.4f} -> {errors['condyle_hysteresis'].mean():.4f} mm, "
          f"weighted vertex {errors['vertex_plain'].mean():.4f} -> {errors['vertex_hysteresis'].mean():.4f} mm")


if __name__ == "__main__":
    main()
