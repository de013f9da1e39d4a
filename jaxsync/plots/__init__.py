"""Figures (matplotlib only; no jax). Time plots laid out like the paper's Fig. 2/3; heatmaps of a
sweep's results.nc with the Theorem 3 boundary; the semi-global radius plot.

Everything here reads saved data only (``plot_run_dir`` redraws a run directory from its
results.nc or radius.nc), so figures can be redrawn without recomputing. The Theorem 3 margin is computed by
the caller (``bounds.theorem3_margin``) and stored per gain point as ``thm3_margin``; plots just
read it.

Modules: ``heatmap_data`` (the numbers and texts of a heatmap, numpy only), ``heatmaps`` (the
heatmap figure), ``draw`` (matplotlib helpers), ``text`` (labels and formatting), ``lines``
(time plot, radius scaling plot), ``profiles`` (line plot of a 1-D sweep), ``run_dir`` (redraw
a sweep or radius folder).
"""
from __future__ import annotations

from .draw import PlotResult
from .heatmap_data import MAX_PANELS, HeatmapData, heatmap_data, status_counts, zero_contour
from .heatmaps import heatmap
from .lines import radius_scaling_plot, run_page, run_title, time_plot
from .profiles import line_plot, threshold_crossings
from .run_dir import PlotRequestError, ResultsFileError, available_colors, open_run_dir, plot_run_dir
from .text import AXIS_LABELS, COLOR_LABELS, axis_label

__all__ = ["time_plot", "run_page", "run_title", "heatmap", "heatmap_data", "HeatmapData", "radius_scaling_plot",
           "plot_run_dir", "open_run_dir", "available_colors", "ResultsFileError",
           "PlotRequestError", "line_plot", "threshold_crossings", "PlotResult", "status_counts", "zero_contour", "axis_label",
           "AXIS_LABELS", "COLOR_LABELS", "MAX_PANELS"]
