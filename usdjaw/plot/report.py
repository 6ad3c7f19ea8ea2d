"""Figures of ``usdjaw report``: paper Fig. 8 (errors per frame) and Fig. 10 (Eq. 15 on the envelope)."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["plot_error_curves", "plot_envelope_bijectivity", "plot_envelope_centers"]

# (title, horizontal axis, vertical axis) of skull space: +X left, +Y up, +Z forward.
_VIEWS = (("front", 0, 1), ("left side", 2, 1), ("top", 0, 2))
_AXIS_NAMES = ("x (mm, subject's left)", "y (mm, up)", "z (mm, forward)")
_RIG_COLOURS = {"1dof": "tab:orange", "3dof": "tab:green", "5dof": "tab:blue", "empirical": "goldenrod"}


def _save(fig: Figure, path: os.PathLike | str) -> None:
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=110)


def plot_error_curves(errors: dict[str, np.ndarray], path: os.PathLike | str, title: str) -> None:
    """Per-frame weighted vertex error of each rig (paper Fig. 8).

    Parameters
    ----------
    errors : dict of name -> ndarray, shape (T,)
        Millimetres per frame.
    path : path-like
        PNG to write (exactly this path).
    title : str
    """
    fig = Figure(figsize=(10, 4.2))
    ax = fig.add_subplot()
    for name, e in errors.items():
        ax.plot(np.arange(len(e)), np.maximum(e, 1e-4), lw=1.0, label=f"{name} (mean {np.mean(e):.3f} mm)",
                color=_RIG_COLOURS.get(name))
    ax.set_yscale("log")
    ax.set_xlabel("frame of the held-out take")
    ax.set_ylabel("weighted vertex error (mm)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _draw_sheets(ax, envelope, i: int, j: int) -> None:
    for sheet in (envelope.posterior, envelope.anterior):
        for row in sheet:
            ax.plot(row[:, i], row[:, j], color="0.6", lw=0.5)
        for col in (sheet[:, 0], sheet[:, -1]):
            ax.plot(col[:, i], col[:, j], color="0.3", lw=0.8)


def _views(path, envelope, title, draw) -> None:
    fig = Figure(figsize=(13, 4.6))
    axes = fig.subplots(1, 3)
    artist = None
    for ax, (name, i, j) in zip(axes, _VIEWS):
        _draw_sheets(ax, envelope, i, j)
        artist = draw(ax, i, j) or artist
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(_AXIS_NAMES[i])
        ax.set_ylabel(_AXIS_NAMES[j])
        ax.set_title(name)
    if artist is not None:
        fig.colorbar(artist, ax=axes, shrink=0.8, label="Eq. 15 bijectivity measure d (mm)")
    fig.suptitle(title)
    _save(fig, path)


def plot_envelope_bijectivity(envelope, chin: np.ndarray, measure: np.ndarray, path, title: str) -> None:
    """The corpus's chin points on the envelope, coloured by Eq. 15 (paper Fig. 10)."""
    order = np.argsort(measure)  # draw the ambiguous points last, on top

    def draw(ax, i, j):
        return ax.scatter(chin[order, i], chin[order, j], c=measure[order], s=2, cmap="coolwarm",
                          vmin=0.0, vmax=max(float(measure.max()), 1e-6))

    _views(path, envelope, title, draw)


def plot_envelope_centers(envelope, centers: np.ndarray, path, title: str) -> None:
    """The envelope's sheets with the RBF centres."""

    def draw(ax, i, j):
        ax.scatter(centers[:, i], centers[:, j], s=8, color="crimson", label="RBF centres")

    _views(path, envelope, title, draw)
