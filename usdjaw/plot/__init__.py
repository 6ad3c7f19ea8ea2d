"""Plots (matplotlib, no pyplot state): the report's figures."""

from usdjaw.plot.report import plot_envelope_bijectivity, plot_envelope_centers, plot_error_curves

__all__ = ["plot_error_curves", "plot_envelope_bijectivity", "plot_envelope_centers"]
