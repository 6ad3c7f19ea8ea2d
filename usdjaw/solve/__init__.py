"""Pure math of the jaw rig: numpy, scipy and pyceres only (never pxr, cv2 or a terminal UI).

The names below are loaded on first use, so ``import usdjaw.solve.transforms``
does not pay for the RBF or Ceres machinery. See ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib

#: public name -> the module that defines it
_EXPORTS = {
    "bijectivity_measure": "usdjaw.solve.bijectivity",
    "EmpiricalJawRig": "usdjaw.solve.empirical",
    "fit_empirical_rig": "usdjaw.solve.empirical_fit",
    "Envelope": "usdjaw.solve.envelope",
    "fit_envelope": "usdjaw.solve.envelope_fit",
    "RBFManifold": "usdjaw.solve.manifold",
    "fit_manifold": "usdjaw.solve.manifold",
    "frame_with_origin": "usdjaw.solve.frame",
    "jaw_axes": "usdjaw.solve.frame",
    "jaw_frame": "usdjaw.solve.frame",
    "kabsch": "usdjaw.solve.procrustes",
    "Landmarks": "usdjaw.solve.landmarks",
    "procrustes": "usdjaw.solve.procrustes",
    "RIG_DOFS": "usdjaw.solve.traditional",
    "TRADITIONAL_RIGS": "usdjaw.solve.traditional",
    "TraditionalFit": "usdjaw.solve.traditional",
    "fit_rig_params": "usdjaw.solve.traditional",
    "fit_traditional": "usdjaw.solve.traditional",
    "invert_rigid": "usdjaw.solve.transforms",
    "matrix_from_rig_params": "usdjaw.solve.transforms",
    "rig_params_from_matrix": "usdjaw.solve.transforms",
    "rigidity_error": "usdjaw.solve.transforms",
    "transform_points": "usdjaw.solve.transforms",
    "vertex_weights": "usdjaw.solve.vertex_error",
    "weighted_vertex_error": "usdjaw.solve.vertex_error",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
