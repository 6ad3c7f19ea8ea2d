"""Capture (paper §4, docs/design-notes.md#capture): the synthetic subject, a synthetic multi-camera renderer,
ChArUco calibration (:mod:`usdjaw.capture.calibrate`) and marker-cube tracking
(:mod:`usdjaw.capture.track`). Submodules are imported on demand so the
synthetic subject does not pull in OpenCV or Ceres.
"""
