"""``fit.json`` and ``fit.npz``: a traditional fit's result for outside tools (names are a contract)."""

from __future__ import annotations

import io as _io
import json
from pathlib import Path

import numpy as np

from usdjaw._version import __version__
from usdjaw.io.atomic import atomic_outputs
from usdjaw.solve.evaluation import RigEvaluation
from usdjaw.solve.vertex_error import FRONT_WEIGHT

__all__ = ["FIT_JSON", "FIT_NPZ", "fit_output_paths", "write_fit_outputs"]

FIT_JSON = "fit.json"
FIT_NPZ = "fit.npz"


def fit_output_paths(out_dir: Path) -> list[Path]:
    return [out_dir / FIT_JSON, out_dir / FIT_NPZ]


def write_fit_outputs(
    out_dir: Path, result: RigEvaluation, provenance: dict, force: bool = False
) -> list[Path]:
    """Write ``fit.json`` (rig, origin, error summary) and ``fit.npz`` (poses, params, errors).

    Parameters
    ----------
    out_dir : Path
    result : RigEvaluation
    provenance : dict
        Inputs (paths, hashes) recorded in ``fit.json``.
    force : bool

    Returns
    -------
    paths : list of Path
    """
    fit = result.fit
    summary = {
        "rig": fit.rig,
        "frames": int(len(fit.params)),
        "origin_mm": [float(v) for v in fit.origin],
        "origin_init_mm": [float(v) for v in fit.origin_init],
        "frame": [[float(v) for v in row] for row in fit.frame],
        "error": result.stats.to_dict(),
        "error_metric": f"weighted mean vertex distance, weight 1 at the condyles to {FRONT_WEIGHT:g} at the chin",
        "cost": fit.cost if np.isfinite(fit.cost) else None,
        "solver": fit.report,
        "usdjaw": __version__,
        "inputs": provenance,
        "rejected_frames": [dict(r) for r in fit.rejected_frames],
    }
    buffer = _io.BytesIO()
    np.savez(buffer, poses=fit.poses, params=fit.params, errors=result.errors)
    paths = fit_output_paths(out_dir)
    with atomic_outputs(paths, force=force) as (tmp_json, tmp_npz):
        tmp_json.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        tmp_npz.write_bytes(buffer.getvalue())
    return paths
