"""Capture: the synthetic subject, and (later) calibration and tracking."""
