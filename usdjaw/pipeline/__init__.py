"""The pipeline as library functions: what the commands and the demo do, one module per stage.

Each function takes explicit paths, arrays and options and a
``progress: Progress | None`` it passes down, returns a small result object
(what was written, the error tables, ...) and never prints or draws; the
command line (``usdjaw.cli``) parses arguments, calls these and prints.

- :mod:`usdjaw.pipeline.fit`: fit a rig of the registry, write ``fit.json``/``fit.npz`` and the USD character.
- :mod:`usdjaw.pipeline.report`: traditional vs empirical rigs on a held-out take; retargeting report.
- :mod:`usdjaw.pipeline.pose`: poses for slider or chin curves (CSV).
- :mod:`usdjaw.pipeline.bake`: bake curves or the rig's control curves into a SkelAnimation layer.
- :mod:`usdjaw.pipeline.retarget`: adapt a rig to a new character.
- :mod:`usdjaw.pipeline.capture`: the demo's capture stage (film, calibrate, track part of the corpus).
- :mod:`usdjaw.pipeline.demo`: every stage on the built-in synthetic subject.

USD (``usdjaw.author``) and OpenCV (``usdjaw.capture``) load only inside the
functions that need them. See ``docs/architecture.md``.
"""
