"""The hysteresis report's figure: per-frame errors of the plain and the hysteresis-aware rig, and the condyle paths."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure

from usdjaw.plot.report import _save

__all__ = ["plot_hysteresis"]

_BRANCH = {"opening": "tab:blue", "closing": "tab:red"}


def plot_hysteresis(errors: dict[str, np.ndarray], opening: np.ndarray, paths: dict[str, np.ndarray],
                    branch: np.ndarray, path: os.PathLike | str, title: str) -> None:
    """Errors per frame (left), condyle height against the opening (middle) and the same relative to the plain rig
    (right), where the two branches separate by the hysteresis gap.

    Parameters
    ----------
    errors : dict
        ``condyle_plain``, ``condyle_hysteresis``, ``vertex_plain``, ``vertex_hysteresis``: (T,) mm.
    opening : ndarray, shape (T,)
        The opening coordinate of each take frame (deg), the horizontal axis of the paths.
    paths : dict
        ``truth``, ``plain``, ``hysteresis``: condyle midpoint height (T,) mm, the take's and each rig's.
    branch : ndarray, shape (T,) bool
        True where the take closes (from the truth's motion), False where it opens.
    path : path-like
        PNG to write.
    title : str
    """
    fig = Figure(figsize=(18, 4.8))
    ax = fig.add_subplot(1, 3, 1)
    styles = {"plain": dict(color="goldenrod"), "hysteresis": dict(color="tab:purple")}
    for name in ("plain", "hysteresis"):
        c, v = errors[f"condyle_{name}"], errors[f"vertex_{name}"]
        ax.plot(np.maximum(c, 1e-4), lw=1.0, label=f"{name}: condyle (mean {c.mean():.3f} mm)", **styles[name])
        ax.plot(np.maximum(v, 1e-4), lw=0.8, ls=":", label=f"{name}: weighted vertex (mean {v.mean():.3f} mm)",
                **styles[name])
    ax.set_yscale("log")
    ax.set_xlabel("frame of the held-out take")
    ax.set_ylabel("error (mm)")
    ax.set_title("plain vs hysteresis-aware rig, per frame")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    for k, relative in ((2, False), (3, True)):
        ax = fig.add_subplot(1, 3, k)
        base = paths["plain"] if relative else 0.0
        for label, mask in (("opening", ~branch), ("closing", branch)):
            colour = _BRANCH[label]
            ax.scatter(opening[mask], (paths["truth"] - base)[mask], s=4, color=colour, alpha=0.5,
                       label=f"take, {label}")
            ax.scatter(opening[mask], (paths["hysteresis"] - base)[mask], s=6, marker="x", color=colour,
                       alpha=0.7, lw=0.6, label=f"hysteresis-aware rig, {label}")
        ax.scatter(opening, paths["plain"] - base, s=1, color="0.35", alpha=0.5, label="plain rig (both)")
        ax.set_xlabel("opening (deg, the plain rig's hinge angle)")
        if relative:
            ax.set_ylabel("condyle midpoint height minus the plain rig's (mm)")
            ax.set_title("the two branches: the gap the plain rig averages")
        else:
            ax.set_ylabel("condyle midpoint height (mm, skull y)")
            ax.set_title("condyle paths: opening vs closing")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, markerscale=3)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
