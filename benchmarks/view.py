"""Server-side speed of ``usdjaw view``: one slider or chin-drag event, and a played take.

Fits the 64-centre empirical rig of the default synthetic subject (its
mandible has 5,574 vertices, its skull 12,200) and starts a
:class:`usdjaw.view.app.JawViewer` on a free port, with no browser attached
(viser queues the messages; what a browser costs is its own). Then:

- per slider event: the viewer's callback for a slider change, from the
  values to the pose shown (rig query, quaternion, scene and GUI updates);
- per drag event: the callback for a moved chin handle, for points inside
  the envelope and for points 2 to 10 mm outside it (projected);
- a played take: every frame of the held-out take through the same path
  the play button uses (without its wait for the take's frame rate), with
  and without the per-vertex error heat map;

each against the rig's own single-point query (``pose_from_sliders`` /
``pose_from_chin`` on one point) timed in the same run, first without the
envelope's inside/outside grid and then with it
(``prepare_direct_manipulation``, which the viewer builds in the background).

Target: >= 30 updates per second (p95 latency <= 33 ms) for a 5k-vertex mandible.

    python benchmarks/view.py [--events 300]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _times(fn, args) -> np.ndarray:
    out = np.empty(len(args))
    for i, a in enumerate(args):
        start = time.perf_counter()
        fn(a)
        out[i] = time.perf_counter() - start
    return out


def _row(name: str, seconds: np.ndarray, peer: np.ndarray | None = None) -> str:
    med, p95 = np.median(seconds) * 1e3, np.percentile(seconds, 95) * 1e3
    ratio = f"  {np.median(seconds) / np.median(peer):6.1f}x the rig's query" if peer is not None else ""
    return f"  {name:<34} median {med:7.3f} ms  p95 {p95:7.3f} ms  ({1e3 / p95:7.0f} /s at p95){ratio}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=300)
    args = parser.parse_args(argv)

    import usdjaw  # noqa: F401 -- registers the schema before USD loads
    from usdjaw.capture.synthetic.subject import make_subject, write_subject
    from usdjaw.cli import fit as fit_cmd
    from usdjaw.pipeline.view import open_viewer
    from usdjaw.view.camera import SCENE_PER_MM

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_subject(make_subject("human_a", 3000, 0), folder / "subject")
        s = folder / "subject"
        assert fit_cmd.main([str(s / "corpus.npz"), "--landmarks", str(s / "landmarks.json"), "--mesh",
                             str(s / "mandible.obj"), "--skull", str(s / "skull.obj"), "--centers", "64",
                             "-o", str(folder / "rig.usda"), "--quiet"]) == 0
        viewer = open_viewer(folder / "rig.usda", take=s / "test_gt.npz", port=0, prepare=False)
        try:
            rig = viewer.scene.rig
            print(f"mandible {len(viewer.scene.mandible.vertices)} vertices, skull {len(viewer.scene.skull.vertices)}, "
                  f"take {len(viewer.take.times)} frames, {args.events} events each")
            sliders = rng.random((args.events, 3))
            inner = rig.chin_from_sliders(rng.uniform(0.1, 0.9, (args.events, 3)))
            # Drags outside: 2 to 10 mm off an inside point in a random direction, most of them outside.
            away = rng.normal(size=(args.events, 3))
            away *= rng.uniform(2.0, 10.0, (args.events, 1)) / np.linalg.norm(away, axis=1, keepdims=True)
            outer = inner + away
            outside = ~rig.envelope.contains(outer)
            outer = outer[outside]

            def slider_event(values):
                for slider, v in zip(viewer.sliders, values.tolist()):
                    slider._impl.value = v  # what viser does with a browser's message, before the callback
                viewer.apply("sliders")

            def drag_event(chin):
                viewer.handle._impl.position[:] = chin * SCENE_PER_MM  # likewise for a gizmo message
                viewer.apply("chin")

            for label in ("without the inside/outside grid", "with the grid"):
                if label == "with the grid":
                    start = time.perf_counter()
                    rig.prepare_direct_manipulation()
                    print(f"grid built in {time.perf_counter() - start:.1f} s")
                rig.pose_from_chin(outer[:2])  # warm the lazy tables
                q_s = _times(lambda v: rig.pose_from_sliders(v), sliders)
                e_s = _times(slider_event, sliders)
                print(label)
                print(_row("rig.pose_from_sliders, one point", q_s))
                print(_row("slider event (server)", e_s, q_s))
                for where, chins in (("inside", inner), (f"outside ({len(outer)} points)", outer)):
                    q_c = _times(lambda p: rig.pose_from_chin(p), chins)
                    e_c = _times(drag_event, chins)
                    print(_row(f"rig.pose_from_chin, {where}", q_c))
                    print(_row(f"chin drag event, {where}", e_c, q_c))
            frames = viewer.take.times
            for heat in (False, True):
                viewer.heat.value = heat
                start = time.perf_counter()
                for t in frames:
                    viewer.show_frame(t)
                fps = len(frames) / (time.perf_counter() - start)
                print(f"  played take{' with heat map' if heat else ''}: {fps:7.1f} frames/s "
                      f"(the take is {viewer.take.fps:g} fps)")
            viewer.heat.value = False
        finally:
            viewer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
