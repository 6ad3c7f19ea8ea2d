"""Pure math of the jaw rig: numpy, scipy and pyceres only (never pxr or cv2)."""

from usdjaw.solve.bijectivity import bijectivity_measure
from usdjaw.solve.empirical import EmpiricalJawRig
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.envelope import Envelope
from usdjaw.solve.envelope_fit import fit_envelope
from usdjaw.solve.frame import frame_with_origin, jaw_axes, jaw_frame
from usdjaw.solve.manifold import RBFManifold, fit_manifold
from usdjaw.solve.procrustes import kabsch, procrustes
from usdjaw.solve.traditional import (
    RIG_DOFS,
    TRADITIONAL_RIGS,
    TraditionalFit,
    fit_rig_params,
    fit_traditional,
)
from usdjaw.solve.transforms import (
    invert_rigid,
    matrix_from_rig_params,
    rig_params_from_matrix,
    rigidity_error,
    transform_points,
)
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error

__all__ = [
    "bijectivity_measure",
    "EmpiricalJawRig",
    "fit_empirical_rig",
    "Envelope",
    "fit_envelope",
    "RBFManifold",
    "fit_manifold",
    "frame_with_origin",
    "jaw_axes",
    "jaw_frame",
    "kabsch",
    "procrustes",
    "RIG_DOFS",
    "TRADITIONAL_RIGS",
    "TraditionalFit",
    "fit_rig_params",
    "fit_traditional",
    "invert_rigid",
    "matrix_from_rig_params",
    "rig_params_from_matrix",
    "rigidity_error",
    "transform_points",
    "vertex_weights",
    "weighted_vertex_error",
]
