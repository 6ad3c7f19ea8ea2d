"""``usdjaw view``: the rig in a browser, on viser (optional extra ``usdjaw[view]``).

Modules:

- ``scene``: what is shown, read from the rig's character layer (meshes,
  envelope surface and curves, RBF centres, the Eq. 15 measure).
- ``state``: the current pose and how sliders, chin handle and takes change
  it (numpy only; the server and the benchmark drive it the same way).
- ``takes``: takes to play: a baked SkelAnimation layer or a ground-truth
  take ``.npz``, with the per-vertex error of the rig against it.
- ``compare``: a traditional rig's fit, posed for the same chin point.
- ``keys``: "set key": the keys as slider curves in a layer over the rig,
  which ``usdjaw bake --from-controls`` bakes.
- ``camera``: the viewer's camera and the projection of scene points to
  pixels.
- ``app``: the viser server (:class:`~usdjaw.view.app.JawViewer`).
- ``browser``: headless Chromium through Playwright, for ``--screenshot``.

Nothing else in usdjaw imports this package; viser and Playwright are
imported here only.
"""
