"""The JawRig prim: writing and reading the rig's data (schema in ``usdjaw/schema/schema.usda``).

Rig data are plain numpy arrays (:class:`RigData`) in millimetres, skull
space, column-vector matrices. On the prim the envelope sheets, the RBF
centres and the reference point are ``point3d`` (float64), the frame a
``matrix4d``: a rig read back gives bit-identical arrays, so it poses the jaw
exactly as the rig that was written. Readers convert from the stage's
``metersPerUnit``; writers convert into it (usdjaw's own stages are mm, where
both are the identity).

Provenance (fit statistics, the corpus hash, the source files) lives on the
prim's ``customData["usdjaw"]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from pxr import Gf, Sdf, Usd, UsdSkel, Vt

from usdjaw._version import __version__
from usdjaw.author.convert import gf_matrix, numpy_matrix, numpy_points, vec3d_array
from usdjaw.author.stage import millimetres_per_unit
from usdjaw.errors import InputError, UsdjawError
from usdjaw.schema import JAW_RIG_TYPE, require_schema
from usdjaw.solve.envelope import _PIN_TOL, MIN_INTERVALS
from usdjaw.solve.transforms import RIGID_TOLERANCE, rigidity_error

__all__ = [
    "SCHEMA_VERSION",
    "SUPPORTED_SCHEMA_VERSIONS",
    "DEFAULT_JOINT",
    "RigData",
    "RigProblem",
    "define_jaw_rig",
    "read_jaw_rig",
    "find_jaw_rigs",
    "is_jaw_rig",
    "jaw_rig_problems",
    "schema_version_problem",
    "read_rig_skeleton",
]

#: Version of the JawRig data layout this usdjaw writes.
SCHEMA_VERSION = 1

#: Versions this usdjaw can read.
SUPPORTED_SCHEMA_VERSIONS = (1,)

#: Smallest RBF width, as a fraction of the jaw's reach (reference point to frame origin).
MIN_SIGMA_OF_REACH = 1e-3

#: The jaw joint's path in the skeleton written by :mod:`usdjaw.author.character`.
DEFAULT_JOINT = "skull/jaw"

# Attribute and relationship names (the schema's).
VERSION = "jaw:schemaVersion"
FRAME = "jaw:frame"
REFERENCE_POINT = "jaw:referencePoint"
RESOLUTION = "jaw:envelope:resolution"
POSTERIOR = "jaw:envelope:posterior"
ANTERIOR = "jaw:envelope:anterior"
MIDDLE = "jaw:envelope:middle"
CENTERS = "jaw:rbf:centers"
SIGMAS = "jaw:rbf:sigmas"
WEIGHTS = "jaw:rbf:weights"
SKELETON = "jaw:skeleton"
JOINT = "jaw:joint"
MANDIBLE = "jaw:mandible"

# customData key of the provenance dictionary, and its entries.
_PROVENANCE = "usdjaw"
_FIT_STATS, _CORPUS_SHA256, _SOURCE = "fitStats", "corpusSha256", "source"


@dataclass
class RigData:
    """Everything a JawRig prim stores, as numpy arrays (mm, skull space, column-vector).

    Attributes
    ----------
    frame : ndarray, shape (4, 4)
        Jaw frame C.
    reference_point : ndarray, shape (3,)
        Reference point p (neutral chin point).
    posterior, anterior : ndarray, shape (ny + 1, nx + 1, 3)
        Envelope sheets at sz = 0 and sz = 1; row i at sy = i / ny, column j
        at sx = j / nx; the last row is the bottom point B.
    centers : ndarray, shape (N, 3)
        RBF centres mu_i.
    sigmas : ndarray, shape (N,)
        RBF widths, mm.
    weights : ndarray, shape (N, 6)
        psi_i = [phi_x, phi_y, phi_z, t_x, t_y, t_z] (rad, mm).
    fit_stats : dict
        Fit statistics (str keys; numbers, strings, bools, lists of them,
        nested dicts). ``None`` values are not stored.
    corpus_sha256 : str
        Hash of the corpus the rig was fitted to.
    source : dict
        Provenance (input files, options), same value rules as ``fit_stats``.
    middle : ndarray, shape (M, ny + 1, nx + 1, 3), optional
        Interior sheets of :class:`usdjaw.solve.envelope.Envelope`; None for
        the ruled volume.
    """

    frame: np.ndarray
    reference_point: np.ndarray
    posterior: np.ndarray
    anterior: np.ndarray
    centers: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray
    fit_stats: dict = field(default_factory=dict)
    corpus_sha256: str = ""
    source: dict = field(default_factory=dict)
    middle: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.frame = _shaped(self.frame, "frame", (4, 4))
        self.reference_point = _shaped(self.reference_point, "reference_point", (3,))
        self.posterior = _shaped(self.posterior, "posterior", (None, None, 3))
        self.anterior = _shaped(self.anterior, "anterior", self.posterior.shape)
        if self.middle is not None:
            self.middle = _shaped(self.middle, "middle", (None, *self.posterior.shape))
        self.centers = _shaped(self.centers, "centers", (None, 3))
        n = len(self.centers)
        self.sigmas = _shaped(self.sigmas, "sigmas", (n,))
        self.weights = _shaped(self.weights, "weights", (n, 6))

    @property
    def resolution(self) -> tuple[int, int]:
        """Grid intervals ``(ny, nx)`` of the sheets."""
        return self.posterior.shape[0] - 1, self.posterior.shape[1] - 1


def _shaped(value: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(want is not None and got != want for got, want in zip(arr.shape, shape)):
        want = ", ".join("?" if s is None else str(s) for s in shape)
        raise InputError(f"RigData.{name} must have shape ({want}), got {arr.shape}")
    return arr


class RigProblem(NamedTuple):
    """One thing wrong with a JawRig prim's data."""

    rule: str
    """Which check: ``authored``, ``types``, ``finite``, ``sizes``, ``sigmas``, ``sheets``, ``frame`` or ``poses``."""
    attribute: str
    """The attribute at fault."""
    message: str


# ----------------------------------------------------------------------------- checks
def _data_problems(
    frame: np.ndarray,
    resolution: tuple[int, int],
    arrays: Mapping[str, np.ndarray],
) -> list[RigProblem]:
    """Problems of a rig's data (mm), as stored: ``arrays`` maps attribute names to flat arrays.

    One list for writers, readers and the validator, so that what
    :func:`define_jaw_rig` writes, :func:`read_jaw_rig` accepts and
    ``usdjaw validate`` passes are the same thing.
    """
    problems: list[RigProblem] = []
    for name, arr in {FRAME: frame, **arrays}.items():
        bad = ~np.isfinite(arr)
        if bad.any():
            problems.append(RigProblem("finite", name, f"has {int(bad.sum())} NaN or infinite values"))
    if np.isfinite(frame).all() and np.max(rigidity_error(frame)) > RIGID_TOLERANCE:
        problems.append(
            RigProblem("frame", FRAME, "is not a rigid transform (rotation plus translation); it must be the jaw frame C")
        )

    ny, nx = resolution
    nodes = (ny + 1) * (nx + 1)
    sheets_ok = min(ny, nx) >= MIN_INTERVALS
    if not sheets_ok:
        problems.append(
            RigProblem("sizes", RESOLUTION, f"is ({ny}, {nx}); the envelope needs at least {MIN_INTERVALS} intervals each way")
        )
    for name in (POSTERIOR, ANTERIOR):
        if sheets_ok and len(arrays[name]) != nodes:
            sheets_ok = False
            problems.append(
                RigProblem("sizes", name, f"has {len(arrays[name])} points; resolution ({ny}, {nx}) needs (ny + 1) * (nx + 1) = {nodes}")
            )
    if sheets_ok and len(arrays[MIDDLE]) % nodes:
        sheets_ok = False
        problems.append(
            RigProblem("sizes", MIDDLE, f"has {len(arrays[MIDDLE])} points, not a whole number of {nodes}-point sheets")
        )
    n = len(arrays[CENTERS])
    if n == 0:
        problems.append(RigProblem("sizes", CENTERS, "is empty; the manifold map needs at least one centre"))
    if len(arrays[SIGMAS]) != n:
        problems.append(RigProblem("sizes", SIGMAS, f"has {len(arrays[SIGMAS])} values for {n} centres"))
    elif np.any(arrays[SIGMAS] <= 0):
        bad = np.flatnonzero(arrays[SIGMAS] <= 0)
        problems.append(
            RigProblem("sigmas", SIGMAS, f"has {len(bad)} widths that are not positive (first: index {bad[0]}, {arrays[SIGMAS][bad[0]]:g})")
        )
    elif np.isfinite(arrays[SIGMAS]).all() and np.isfinite(frame).all() and np.isfinite(arrays[REFERENCE_POINT]).all():
        # Far below any fitted width (3-7 mm on a 95 mm jaw), 1 / sigma^2 overflows
        # and the map poses NaN; a thousandth of the jaw's reach is the floor.
        floor = MIN_SIGMA_OF_REACH * float(np.linalg.norm(arrays[REFERENCE_POINT] - frame[:3, 3]))
        if np.any(arrays[SIGMAS] < floor):
            bad = np.flatnonzero(arrays[SIGMAS] < floor)
            problems.append(RigProblem(
                "sigmas", SIGMAS, f"has {len(bad)} widths below {floor:.3g} mm, a thousandth of the jaw's reach "
                f"(first: index {bad[0]}, {arrays[SIGMAS][bad[0]]:g}); the map cannot be evaluated, refit the rig"))
    if len(arrays[WEIGHTS]) != 6 * n:
        problems.append(
            RigProblem("sizes", WEIGHTS, f"has {len(arrays[WEIGHTS])} values; {n} centres need 6 * N = {6 * n} (N x 6, row-major)")
        )

    if sheets_ok and not any(p.rule == "finite" for p in problems):
        sheets = np.concatenate([arrays[POSTERIOR], arrays[MIDDLE], arrays[ANTERIOR]]).reshape(-1, ny + 1, nx + 1, 3)
        names = [POSTERIOR, *[MIDDLE] * (len(sheets) - 2), ANTERIOR]
        # Every last-row node must be B (the posterior sheet's first), within the
        # tolerance of usdjaw.solve.envelope.Envelope, which would refuse the sheets.
        spread = np.abs(sheets[:, -1] - sheets[0, -1, 0]).max(axis=(1, 2))
        tolerance = _PIN_TOL * max(1.0, float(np.abs(sheets).max()))
        for name in dict.fromkeys(names):
            worst = max(float(spread[i]) for i, n in enumerate(names) if n == name)
            if worst > tolerance:
                problems.append(
                    RigProblem(
                        "sheets",
                        name,
                        f"has a last row (sy = 1) that is not the single bottom point B: its nodes are up to {worst:.3g} mm from it",
                    )
                )
    if not problems:
        problems += _posing_problems(frame, resolution, arrays)
    return problems


def _posing_problems(frame: np.ndarray, resolution: tuple[int, int], arrays: Mapping[str, np.ndarray]) -> list[RigProblem]:
    """The rig evaluated on a lattice of sliders: every pose finite and rigid, or the attribute to blame.

    So that a rig the rules pass always poses: 5^3 slider values, ~1 ms.
    """
    from usdjaw.solve.empirical import EmpiricalJawRig
    from usdjaw.solve.envelope import Envelope
    from usdjaw.solve.manifold import RBFManifold

    ny, nx = resolution
    grid = (ny + 1, nx + 1, 3)
    try:
        envelope = Envelope(arrays[POSTERIOR].reshape(grid), arrays[ANTERIOR].reshape(grid),
                            arrays[MIDDLE].reshape(-1, *grid) if len(arrays[MIDDLE]) else None)
    except (ValueError, UsdjawError) as exc:
        return [RigProblem("sheets", POSTERIOR, f"do not form an envelope ({exc})")]
    try:
        manifold = RBFManifold(arrays[CENTERS], arrays[SIGMAS], arrays[WEIGHTS].reshape(-1, 6))
    except (ValueError, UsdjawError) as exc:
        return [RigProblem("poses", WEIGHTS, f"do not form an RBF map ({exc})")]
    rig = EmpiricalJawRig(frame=frame, reference_point=arrays[REFERENCE_POINT], envelope=envelope, manifold=manifold)
    lattice = np.stack(np.meshgrid(*[np.linspace(0.0, 1.0, 5)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    with np.errstate(all="ignore"):
        poses = rig.pose_from_sliders(lattice)
    finite = np.isfinite(poses).all(axis=(1, 2))
    if not finite.all():
        at = lattice[np.flatnonzero(~finite)[0]].tolist()
        return [RigProblem("poses", WEIGHTS, f"with {SIGMAS} and {CENTERS} pose the jaw with NaN or infinite "
                           f"values (first at sliders {at}); refit the rig")]
    if np.max(rigidity_error(poses)) > RIGID_TOLERANCE:
        return [RigProblem("poses", WEIGHTS, "pose the jaw with non-rigid transforms; refit the rig")]
    return []


def schema_version_problem(prim: Usd.Prim) -> str | None:
    """Why this usdjaw cannot read ``prim``'s JawRig schema version (without the prim path), or None when it can."""
    version = prim.GetAttribute(VERSION).Get()
    if version in SUPPORTED_SCHEMA_VERSIONS:
        return None
    supported = ", ".join(map(str, SUPPORTED_SCHEMA_VERSIONS))
    return (
        f"JawRig schema version {version} is not one this usdjaw "
        f"({__version__}) reads ({supported}); use the usdjaw that wrote it, or a newer one"
    )


# ----------------------------------------------------------------------------- prims
def is_jaw_rig(prim: Usd.Prim) -> bool:
    """Whether ``prim`` is a valid prim of type JawRig (or derived from it)."""
    return bool(prim) and prim.IsA(JAW_RIG_TYPE)


def find_jaw_rigs(stage: Usd.Stage) -> list[Usd.Prim]:
    """All JawRig prims of ``stage``, in traversal order."""
    require_schema()
    return [prim for prim in stage.Traverse() if prim.IsA(JAW_RIG_TYPE)]


def _require_rig(prim: Usd.Prim) -> None:
    require_schema()
    if not prim:
        raise InputError(f"expected a {JAW_RIG_TYPE} prim, got an invalid prim ({prim})")
    if not prim.IsA(JAW_RIG_TYPE):
        raise InputError(f"{prim.GetPath()} is a {prim.GetTypeName() or 'typeless prim'}, not a {JAW_RIG_TYPE}")


def _stored_arrays(prim: Usd.Prim, scale: float) -> tuple[np.ndarray, tuple[int, int], dict[str, np.ndarray]]:
    """Frame, resolution and flat arrays of a JawRig prim, converted to mm."""
    frame = numpy_matrix(prim.GetAttribute(FRAME).Get())
    frame[:3, 3] *= scale
    ny, nx = prim.GetAttribute(RESOLUTION).Get()
    arrays = {name: numpy_points(prim.GetAttribute(name).Get()) * scale for name in (POSTERIOR, ANTERIOR, MIDDLE, CENTERS)}
    arrays[REFERENCE_POINT] = np.array(prim.GetAttribute(REFERENCE_POINT).Get(), dtype=np.float64) * scale
    arrays[SIGMAS] = np.array(prim.GetAttribute(SIGMAS).Get() or [], dtype=np.float64) * scale
    weights = np.array(prim.GetAttribute(WEIGHTS).Get() or [], dtype=np.float64)
    if len(weights) % 6 == 0:
        # t_x, t_y, t_z are lengths; the angles are not.
        weights.reshape(-1, 6)[:, 3:] *= scale
    arrays[WEIGHTS] = weights
    return frame, (int(ny), int(nx)), arrays


#: The data attributes a rig cannot be posed without (``jaw:envelope:middle`` is optional).
REQUIRED = (FRAME, REFERENCE_POINT, RESOLUTION, POSTERIOR, ANTERIOR, CENTERS, SIGMAS, WEIGHTS)


def _stored_problems(prim: Usd.Prim) -> list[RigProblem]:
    """Data attributes that are not authored, or authored with another type than the schema's.

    A deleted ``jaw:frame`` reads as the schema's fallback (the identity) and
    poses the jaw millimetres off; a hand-edited type cannot be read at all.
    """
    definition = prim.GetPrimDefinition()
    problems = []
    # jaw:schemaVersion too: its fallback is the current version, but declared (even without a value) as
    # a double it is a type mismatch usdValidation reports, so the rig must not load either.
    for name in (*REQUIRED, MIDDLE, VERSION):
        attr = prim.GetAttribute(name)
        want = definition.GetAttributeDefinition(name).GetTypeName()
        # The composed type name is the schema's whatever a layer says: the
        # strongest spec tells what was authored (a hand edit to double).
        authored = [str(spec.typeName) for spec in attr.GetPropertyStack() if spec.typeName] if attr else []
        if authored and authored[0] != str(want):
            problems.append(RigProblem("types", name, f"is authored as {authored[0]}, but the JawRig schema "
                                       f"says {want}; restore the file usdjaw wrote, or refit"))
        elif (not attr or not attr.HasAuthoredValue()) and name not in (MIDDLE, VERSION):
            problems.append(RigProblem("authored", name, "is not authored; the rig cannot pose the jaw without "
                                       "it (restore the file usdjaw wrote, or refit)"))
    return problems


def jaw_rig_problems(prim: Usd.Prim) -> list[RigProblem]:
    """What is wrong with a JawRig prim's data (not its relationships; see :mod:`usdjaw.author.validate`).

    Raises
    ------
    InputError
        When ``prim`` is not a JawRig, has a schema version this usdjaw does
        not know, or its stage's ``metersPerUnit`` is not a positive number.
    """
    _require_rig(prim)
    version = schema_version_problem(prim)
    if version:
        raise InputError(f"{prim.GetPath()}: {version}")
    problems = _stored_problems(prim)
    if problems:
        return problems
    frame, resolution, arrays = _stored_arrays(prim, millimetres_per_unit(prim.GetStage()))
    return _data_problems(frame, resolution, arrays)


def _plain(value: Any, key: str) -> Any:
    """A provenance value as USD dictionaries store it (refuses what they cannot)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{key}.{k}") for k, v in value.items() if v is not None}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value)
        if arr.ndim == 1 and arr.dtype.kind in "iu":
            return Vt.Int64Array(arr.tolist())
        if arr.ndim == 1 and arr.dtype.kind == "f":
            return Vt.DoubleArray(arr.tolist())
        if arr.ndim == 1 and arr.dtype.kind == "U":
            return Vt.StringArray(arr.tolist())
    raise InputError(f"provenance entry {key!r} = {value!r} cannot be stored in USD customData; use numbers, strings, bools, flat lists of one of them, or dicts")


def _python(value: Any) -> Any:
    """A customData value back as Python values (Vt arrays as lists)."""
    if isinstance(value, Mapping):
        return {k: _python(v) for k, v in value.items()}
    if isinstance(value, (Vt.Int64Array, Vt.IntArray, Vt.DoubleArray, Vt.StringArray)):
        return list(value)
    return value


def define_jaw_rig(
    stage: Usd.Stage,
    path: Sdf.Path | str,
    data: RigData,
    skeleton_path: Sdf.Path | str | None = None,
    joint: str = DEFAULT_JOINT,
    mandible_path: Sdf.Path | str | None = None,
) -> Usd.Prim:
    """Define a JawRig prim at ``path`` holding ``data``.

    Parameters
    ----------
    stage : Usd.Stage
        Edited at its edit target; lengths are converted into its ``metersPerUnit``.
    path : Sdf.Path or str
    data : RigData
    skeleton_path : Sdf.Path or str, optional
        Target of ``jaw:skeleton``.
    joint : str
        ``jaw:joint``: the jaw joint's path in the skeleton.
    mandible_path : Sdf.Path or str, optional
        Target of ``jaw:mandible``.

    Returns
    -------
    Usd.Prim

    Raises
    ------
    InputError
        When the data would not pass :func:`jaw_rig_problems` (nothing is authored then).
    """
    require_schema()
    ny, nx = data.resolution
    middle = np.zeros((0, 3)) if data.middle is None else data.middle.reshape(-1, 3)
    arrays = {
        REFERENCE_POINT: data.reference_point,
        POSTERIOR: data.posterior.reshape(-1, 3),
        ANTERIOR: data.anterior.reshape(-1, 3),
        MIDDLE: middle,
        CENTERS: data.centers,
        SIGMAS: data.sigmas,
        WEIGHTS: data.weights.reshape(-1),
    }
    problems = _data_problems(data.frame, (ny, nx), arrays)
    if problems:
        raise InputError(
            f"cannot write the JawRig at {path}: " + "; ".join(f"{p.attribute} {p.message}" for p in problems)
        )
    unit = 1.0 / millimetres_per_unit(stage)
    prim = stage.DefinePrim(Sdf.Path(str(path)), JAW_RIG_TYPE)
    frame = data.frame.copy()
    frame[:3, 3] *= unit
    weights = data.weights.copy()
    weights[:, 3:] *= unit
    # Authored even though it equals the fallback: a later schema version's
    # fallback must not reinterpret this file.
    prim.GetAttribute(VERSION).Set(SCHEMA_VERSION)
    prim.GetAttribute(FRAME).Set(gf_matrix(frame))
    prim.GetAttribute(REFERENCE_POINT).Set(Gf.Vec3d(*(data.reference_point * unit).tolist()))
    prim.GetAttribute(RESOLUTION).Set(Gf.Vec2i(ny, nx))
    prim.GetAttribute(POSTERIOR).Set(vec3d_array(data.posterior * unit))
    prim.GetAttribute(ANTERIOR).Set(vec3d_array(data.anterior * unit))
    if data.middle is not None:
        prim.GetAttribute(MIDDLE).Set(vec3d_array(data.middle * unit))
    prim.GetAttribute(CENTERS).Set(vec3d_array(data.centers * unit))
    prim.GetAttribute(SIGMAS).Set(Vt.DoubleArray.FromNumpy(data.sigmas * unit))
    prim.GetAttribute(WEIGHTS).Set(Vt.DoubleArray.FromNumpy(weights.reshape(-1)))
    prim.GetAttribute(JOINT).Set(joint)
    if skeleton_path is not None:
        prim.GetRelationship(SKELETON).SetTargets([Sdf.Path(str(skeleton_path))])
    if mandible_path is not None:
        prim.GetRelationship(MANDIBLE).SetTargets([Sdf.Path(str(mandible_path))])
    prim.SetCustomDataByKey(
        _PROVENANCE,
        {
            _FIT_STATS: _plain(data.fit_stats, "fit_stats"),
            _CORPUS_SHA256: data.corpus_sha256,
            _SOURCE: _plain(data.source, "source"),
        },
    )
    return prim


def read_jaw_rig(prim: Usd.Prim) -> RigData:
    """Read a JawRig prim's data, in mm whatever the stage's ``metersPerUnit``.

    Raises
    ------
    InputError
        When ``prim`` is not a JawRig, has a schema version this usdjaw does
        not know, or its data are inconsistent (sizes, non-finite values,
        widths, sheets, frame); the message lists every problem.
    """
    problems = jaw_rig_problems(prim)
    if problems:
        raise InputError(
            f"{prim.GetPath()}: malformed JawRig: " + "; ".join(f"{p.attribute} {p.message}" for p in problems)
        )
    frame, (ny, nx), arrays = _stored_arrays(prim, millimetres_per_unit(prim.GetStage()))
    grid = (ny + 1, nx + 1, 3)
    provenance = _python(prim.GetCustomDataByKey(_PROVENANCE) or {})
    return RigData(
        frame=frame,
        reference_point=arrays[REFERENCE_POINT],
        posterior=arrays[POSTERIOR].reshape(grid),
        anterior=arrays[ANTERIOR].reshape(grid),
        centers=arrays[CENTERS],
        sigmas=arrays[SIGMAS],
        weights=arrays[WEIGHTS].reshape(-1, 6),
        fit_stats=provenance.get(_FIT_STATS, {}),
        corpus_sha256=provenance.get(_CORPUS_SHA256, ""),
        source=provenance.get(_SOURCE, {}),
        middle=arrays[MIDDLE].reshape(-1, *grid) if len(arrays[MIDDLE]) else None,
    )


def read_rig_skeleton(prim: Usd.Prim) -> UsdSkel.Skeleton:
    """The Skeleton a JawRig's ``jaw:skeleton`` targets.

    Raises
    ------
    InputError
        When the relationship is unauthored, has several targets, or its
        target is missing or not a Skeleton.
    """
    targets = prim.GetRelationship(SKELETON).GetForwardedTargets()
    if len(targets) != 1:
        raise InputError(f"{prim.GetPath()}: {SKELETON} must target one Skeleton, it has {len(targets)} targets")
    skeleton = UsdSkel.Skeleton(prim.GetStage().GetPrimAtPath(targets[0]))
    if not skeleton:
        target = prim.GetStage().GetPrimAtPath(targets[0])
        what = f"a {target.GetTypeName() or 'typeless prim'}" if target else "missing"
        raise InputError(f"{prim.GetPath()}: {SKELETON} targets {targets[0]}, which is {what}, not a Skeleton")
    return skeleton
