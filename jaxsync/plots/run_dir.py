"""Redraw the figures of a sweep from its results.nc alone."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .heatmap_data import MAX_PANELS, gain_dims
from .heatmaps import heatmap
from .text import fmt

__all__ = ["plot_run_dir", "ResultsFileError"]

_log = logging.getLogger("jaxsync.plots")


class ResultsFileError(ValueError):
    """results.nc cannot be read as a sweep's results (the CLI reports it as bad input)."""


def _open_results(path: Path):
    """The results.nc of a sweep, loaded (file closed). ResultsFileError (one line naming the
    file) when it is empty, truncated, not netCDF, or holds no per-run ``status``."""
    import xarray as xr
    path = Path(path)
    size = "?"
    try:
        size = path.stat().st_size
        if size == 0:
            raise ResultsFileError(f"{path}: results file is empty")
        with xr.open_dataset(path, engine="scipy") as f:
            ds = f.load()
    except ResultsFileError:
        raise
    except Exception as exc:   # ValueError, TypeError, OSError, EOFError, struct.error, ...
        why = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise ResultsFileError(f"{path}: not a readable results.nc ({size} bytes; "
                               f"{type(exc).__name__}: {why})") from None
    if "status" not in ds.variables:
        raise ResultsFileError(f"{path}: not a jaxsync sweep's results.nc (no 'status' variable)")
    return ds


def plot_run_dir(run_dir: Path, **opts) -> list:
    """Draw the default heatmaps of a finished (or partial) sweep from ``run_dir/results.nc``
    alone, into ``run_dir/figures/``: x, y = the first two swept dims (the sweep file's order),
    the remaining swept dims as panels. Figures can be redrawn without recomputing anything.

    opts: ``colors`` (default: converged_fraction, plus median_decay_rate when decay_rate exists
    and critical_radius when present), ``x``, ``y``, ``select``, ``out_dir`` and any keyword of
    :func:`heatmap`. When the panels would exceed ``max_panels``, one figure is written per value
    of the outermost remaining dims. A sweep with fewer than two grid dims (e.g. a zip sweep)
    has no heatmap: a warning is logged and nothing is written.
    Returns the written paths (PNG and PDF)."""
    run_dir = Path(run_dir)
    ds = _open_results(run_dir / "results.nc")
    out_dir = Path(opts.pop("out_dir", run_dir / "figures"))
    colors = opts.pop("colors", None)
    select = dict(opts.pop("select", None) or {})
    max_panels = opts.get("max_panels", MAX_PANELS)
    gain = [d for d in gain_dims(ds) if d not in select]
    x = opts.pop("x", None) or (gain[0] if len(gain) > 0 else None)
    y = opts.pop("y", None) or ([d for d in gain if d != x][0] if len(gain) > 1 else None)
    if x is None or y is None or x not in ds.dims or y not in ds.dims:
        _log.warning("no heatmap for %s: need two grid dims, have %s", run_dir, gain)
        return []
    if colors is None:
        colors = ["converged_fraction"]
        if "decay_rate" in ds and "status" in ds:
            colors.append("median_decay_rate")
        if "critical_radius" in ds:
            colors.append("critical_radius")
    elif isinstance(colors, str):
        colors = [colors]
    rest = [d for d in gain if d not in (x, y)]
    # outer dims (one figure per value) so the inner ones fit in max_panels
    split = 0
    while split < len(rest) and int(np.prod([ds.sizes[d] for d in rest[split:]])) > max_panels:
        split += 1
    outer = rest[:split]
    paths = []
    for color in colors:
        for idx in np.ndindex(*[ds.sizes[d] for d in outer]):
            sel = dict(select)
            tag = ""
            for d, i in zip(outer, idx):
                v = ds[d].values[i].item()
                sel[d] = v
                tag += f"_{d}={fmt(v)}"
            stem = out_dir / f"heatmap_{color}_{x}_{y}{tag}"
            paths.extend(heatmap(ds, stem, x, y, color=color, select=sel or None, **opts))
    return paths
