"""Fidelity on jaws the rig does not model exactly (issue 14): the tables of its "Must show" list.

For random human subjects of the synthetic family (``usdjaw synth --subject random --seed N``):

1. realism on (off-manifold hysteresis, condylar seating, 1 % glitches, 0.02 mm noise; docs/design-notes.md#realism):
   the take's floor (the best function of the chin point, docs/design-notes.md#the-floor), the empirical rig's
   held-out mean, their difference (target <= +0.02 mm on every subject), whether the rejected frames are exactly
   the simulated glitches, and seconds per subject (simulation and floor; fit and evaluation);
2. realism off: the held-out mean (target <= 0.03 mm);
3. glitches: the same realistic subject fitted with and without its glitches: envelope volume change
   (target within 2 %) and held-out change (target within 10 %);
4. retargeting (item 4 of the issue): :func:`retarget_tables`, filled by the retargeting work.

The peer of every figure is measured in the same run: the floor of the same take, the glitch-free fit of
the same subject.

    python benchmarks/fidelity.py [--seeds 10] [--frames 9000] [--glitch-seeds 3] [--retarget]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def held_out_mean(subject, rig) -> float:
    from usdjaw.solve.evaluation import error_stats, held_out_errors

    errors = held_out_errors(subject.corpus_poses, subject.take.poses, subject.landmarks, subject.mandible.vertices,
                             rigs=(), empirical=rig)["empirical"]
    return error_stats(errors).mean_mm


def realism_table(seeds: range, frames: int, realism: bool) -> list[dict]:
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.empirical_fit import fit_empirical_rig

    rows = []
    for seed in seeds:
        t0 = time.perf_counter()
        s = make_subject("random", frames, seed, realism=realism)
        floor = s.floor().mean_mm
        t1 = time.perf_counter()
        rig = fit_empirical_rig(s.corpus_poses, s.landmarks)
        held = held_out_mean(s, rig)
        t2 = time.perf_counter()
        got = [r["frame"] for r in rig.stats["rejected_frames"]]
        rows.append({"seed": seed, "floor": floor, "held": held, "glitches": len(s.glitches),
                     "exact": got == [g["frame"] for g in s.glitches], "centers": rig.stats["centers"],
                     "t_sim": t1 - t0, "t_fit": t2 - t1, "rig": rig, "subject": s})
        print(f"  seed {seed}: floor {floor:.4f}  held-out {held:.4f}  excess {held - floor:+.4f} mm  "
              f"({t1 - t0:.1f} s + {t2 - t1:.1f} s)", flush=True)
    return rows


def print_realism(rows: list[dict], realism: bool) -> None:
    if realism:
        print("\nrealism on: held-out mean vs the floor (target: excess <= +0.020 mm on every subject)")
        print(f"{'seed':>4} {'floor mm':>9} {'held mm':>9} {'excess':>8} {'ok':>3} {'centres':>7} "
              f"{'glitches':>8} {'exact':>5} {'sim s':>6} {'fit s':>6}")
        for r in rows:
            excess = r["held"] - r["floor"]
            print(f"{r['seed']:>4} {r['floor']:>9.4f} {r['held']:>9.4f} {excess:>+8.4f} "
                  f"{'yes' if excess <= 0.02 else 'NO':>3} {r['centers']:>7} {r['glitches']:>8} "
                  f"{'yes' if r['exact'] else 'NO':>5} {r['t_sim']:>6.1f} {r['t_fit']:>6.1f}")
        excess = np.array([r["held"] - r["floor"] for r in rows])
        print(f"mean excess {excess.mean():+.4f} mm, worst {excess.max():+.4f} mm; "
              f"{int(np.sum(excess <= 0.02))}/{len(rows)} within +0.020 mm; "
              f"{sum(r['exact'] for r in rows)}/{len(rows)} with exactly the glitch frames rejected")
    else:
        print("\nrealism off: held-out mean (target <= 0.030 mm)")
        print(f"{'seed':>4} {'held mm':>9} {'ok':>3} {'centres':>7} {'sim s':>6} {'fit s':>6}")
        for r in rows:
            print(f"{r['seed']:>4} {r['held']:>9.4f} {'yes' if r['held'] <= 0.03 else 'NO':>3} {r['centers']:>7} "
                  f"{r['t_sim']:>6.1f} {r['t_fit']:>6.1f}")
        held = np.array([r["held"] for r in rows])
        print(f"mean {held.mean():.4f} mm, worst {held.max():.4f} mm")


def glitch_table(rows: list[dict], frames: int) -> None:
    """The realistic subjects refitted without their glitches (same truth and noise)."""
    from usdjaw.capture.synthetic.realism import REALISM_ON
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.empirical_fit import fit_empirical_rig

    print("\nglitches (1 % of frames, 1-5 mm, swaps and jumps) against the glitch-free fit of the same subject")
    print("(targets: no failure, volume within 2 %, held-out within 10 %, the glitch frames are the reported ones)")
    print(f"{'seed':>4} {'volume %':>9} {'held clean':>10} {'held dirty':>10} {'change %':>9} {'exact':>5}")
    for r in rows:
        clean = make_subject("random", frames, r["seed"], realism=REALISM_ON.with_levels(glitch_fraction=0.0))
        rig = fit_empirical_rig(clean.corpus_poses, clean.landmarks)
        v0, v1 = rig.stats["envelope_volume_mm3"], r["rig"].stats["envelope_volume_mm3"]
        h0, h1 = held_out_mean(clean, rig), r["held"]
        print(f"{r['seed']:>4} {100 * (v1 / v0 - 1):>+9.3f} {h0:>10.4f} {h1:>10.4f} {100 * (h1 / h0 - 1):>+9.2f} "
              f"{'yes' if r['exact'] else 'NO':>5}", flush=True)


def retarget_tables(args: argparse.Namespace) -> None:
    """Retargeting over random pairs (issue 14, item 4): belongs to the retargeting work, not measured here.

    That work fills this function: human -> human full and reduced adaptation over 10 pairs, human ->
    creature over 5 pairs, with seconds per pair.
    """
    print("\nretargeting: not measured on this branch (issue 14 item 4 fills retarget_tables)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10, help="random human subjects (seeds 0..N-1)")
    parser.add_argument("--frames", type=int, default=9000, help="corpus frames (usdjaw synth's default)")
    parser.add_argument("--glitch-seeds", type=int, default=3, help="subjects of the glitch table")
    parser.add_argument("--retarget", action="store_true", help="also the retargeting tables")
    args = parser.parse_args()

    print(f"{args.seeds} random humans, {args.frames} corpus frames")
    print("realism on:")
    on = realism_table(range(args.seeds), args.frames, True)
    print("realism off:")
    off = realism_table(range(args.seeds), args.frames, False)
    print_realism(on, True)
    print_realism(off, False)
    glitch_table(on[: args.glitch_seeds], args.frames)
    if args.retarget:
        retarget_tables(args)


if __name__ == "__main__":
    main()
