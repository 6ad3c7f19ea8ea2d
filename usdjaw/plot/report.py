"""Figures of ``usdjaw report``: paper Fig. 8 (errors per frame), Fig. 10 (Eq. 15 on the envelope), Fig. 12 (retargeting)."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["plot_envelope_bijectivity", "plot_envelope_centers", "plot_error_curves", "plot_retarget"]

# (title, horizontal axis, vertical axis) of skull space: +X left, +Y up, +Z forward.
_VIEWS = (("front", 0, 1), ("left side", 2, 1), ("top", 0, 2))
_AXIS_NAMES = ("x (mm, subject's left)", "y (mm, up)", "z (mm, forward)")
_RIG_COLOURS = {"1dof": "tab:orange", "3dof": "tab:green", "5dof": "tab:blue", "empirical": "goldenrod",
                "full": "tab:blue", "reduced": "tab:red"}
#: (rows, borders) line colours of an envelope's sheets: the rig's own, and the adapted one over it (Fig. 12).
_SHEET_GREY = ("0.6", "0.3")
_SHEET_ADAPTED = ("lightsteelblue", "navy")


def _save(fig: Figure, path: os.PathLike | str) -> None:
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=110)


def _draw_error_curves(ax, errors: dict[str, np.ndarray], title: str) -> None:
    for name, e in errors.items():
        ax.plot(np.arange(len(e)), np.maximum(e, 1e-4), lw=1.0, label=f"{name} (mean {np.mean(e):.3f} mm)",
                color=_RIG_COLOURS.get(name))
    ax.set_yscale("log")
    ax.set_xlabel("frame of the held-out take")
    ax.set_ylabel("weighted vertex error (mm)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)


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
    _draw_error_curves(fig.add_subplot(), errors, title)
    fig.tight_layout()
    _save(fig, path)


def _draw_sheets(ax, envelope, i: int, j: int, colours: tuple[str, str] = _SHEET_GREY, label: str | None = None) -> None:
    for sheet in (envelope.posterior, envelope.anterior):
        for row in sheet:
            ax.plot(row[:, i], row[:, j], color=colours[0], lw=0.5)
        for col in (sheet[:, 0], sheet[:, -1]):
            ax.plot(col[:, i], col[:, j], color=colours[1], lw=0.8, label=label)
            label = None  # one legend entry per envelope


def _draw_views(axes, envelope, draw):
    """The envelope's sheets in the three skull-space views, with ``draw(ax, i, j)`` over each; its last artist."""
    artist = None
    for ax, (name, i, j) in zip(axes, _VIEWS):
        _draw_sheets(ax, envelope, i, j)
        artist = draw(ax, i, j) or artist
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(_AXIS_NAMES[i])
        ax.set_ylabel(_AXIS_NAMES[j])
        ax.set_title(name)
    return artist


def _views(path, envelope, title, draw) -> None:
    fig = Figure(figsize=(13, 4.6))
    axes = fig.subplots(1, 3)
    artist = _draw_views(axes, envelope, draw)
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


def plot_retarget(
    source,
    adapted,
    errors: dict[str, np.ndarray],
    path: os.PathLike | str,
    title: str,
    source_label: str = "reference envelope",
    adapted_label: str = "adapted envelope",
    points: np.ndarray | None = None,
) -> None:
    """Retargeting at a glance (paper Fig. 12).

    Top: the source envelope (grey) and the adapted envelope over it, front,
    side and top views. Bottom: the per-frame weighted vertex error of each
    adapted rig along the target's take.

    Parameters
    ----------
    source, adapted : Envelope
        Skull space of the target, mm (e.g. the reference envelope aligned by ``T_C``, and the bent one).
    errors : dict of name -> ndarray, shape (T,)
        Millimetres per frame, e.g. ``{"full": ..., "reduced": ...}``.
    path : path-like
        PNG to write (exactly this path).
    title : str
    source_label, adapted_label : str
        Legend entries of the two envelopes.
    points : ndarray, shape (K, 3), optional
        The target's measured chin points, marked on the views.
    """
    fig = Figure(figsize=(13, 9.0))
    grid = fig.add_gridspec(2, 3, height_ratios=(1.25, 1.0))
    views = [fig.add_subplot(grid[0, k]) for k in range(3)]

    def draw(ax, i, j):
        _draw_sheets(ax, adapted, i, j, _SHEET_ADAPTED, adapted_label)
        if points is not None:
            ax.scatter(points[:, i], points[:, j], s=18, color="crimson", zorder=3, label="measured chin points")

    _draw_views(views, source, draw)
    # The grey border lines of the source carry no label from _draw_views; name them once, in the legend.
    handles, labels = views[0].get_legend_handles_labels()
    source_handle = views[0].plot([], [], color=_SHEET_GREY[1], lw=0.8)[0]
    views[0].legend([source_handle, *handles], [source_label, *labels], loc="best", fontsize=7)
    frames = max((len(e) for e in errors.values()), default=0)
    _draw_error_curves(fig.add_subplot(grid[1, :]), errors,
                       f"weighted vertex error of the adapted rigs on the target's take ({frames} frames)")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
