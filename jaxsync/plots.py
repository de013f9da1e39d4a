"""Figures (matplotlib only; no jax). Time plots laid out like the paper's Fig. 2/3; heatmaps of a
sweep's results.nc with the Theorem 3 boundary (THEORY §8, §5.3); the semi-global radius plot.

Everything here reads saved data only (``plot_run_dir`` redraws a run directory from its
results.nc), so figures can be redrawn without recomputing. The Theorem 3 margin is computed by
the caller (``bounds.theorem3_margin``) and stored per gain point as ``thm3_margin``; plots just
read it.
"""
from __future__ import annotations

import json
import logging
import re
import textwrap
import warnings
from pathlib import Path

import numpy as np

from .codes import STATUS_GROUPS, Status

__all__ = ["time_plot", "heatmap", "radius_scaling_plot", "plot_run_dir", "PlotResult",
           "status_counts", "zero_contour", "axis_label", "AXIS_LABELS", "COLOR_LABELS"]

_log = logging.getLogger(__name__)


def _mpl():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def time_plot(tr: dict, stem: Path, title: str = "", joint: int = 0, robots=(0, 1)):
    """Top: q_d and q_i for one joint. Bottom: e_11, e_22 and e_12 for that joint over time
    (the layout of the paper's Fig. 2/3). Writes stem.png and stem.pdf."""
    plt = _mpl()
    t = tr["t"]
    q, q_d = tr["q"], tr["q_d"]
    i, j = robots
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True, constrained_layout=True)
    ax1.plot(t, q_d[:, joint], "k--", lw=1.5, label=r"$q_d$")
    for r in range(q.shape[1]):
        ax1.plot(t, q[:, r, joint], lw=1.0, label=fr"$q_{{{r + 1}}}$ (robot {r + 1})")
    ax1.set_ylabel(f"joint {joint + 1} position [rad]")
    ax1.legend(loc="best", fontsize=8)
    ax1.grid(alpha=0.3)
    e_ii = q[:, i, joint] - q_d[:, joint]
    e_jj = q[:, j, joint] - q_d[:, joint]
    e_ij = q[:, i, joint] - q[:, j, joint]
    ax2.plot(t, e_ii, lw=1.0, label=fr"$e_{{{i + 1}{i + 1}}}$")
    ax2.plot(t, e_jj, lw=1.0, label=fr"$e_{{{j + 1}{j + 1}}}$")
    ax2.plot(t, e_ij, lw=1.2, label=fr"$e_{{{i + 1}{j + 1}}}$")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel(f"joint {joint + 1} error [rad]")
    ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    stem = Path(stem)
    fig.savefig(stem.with_suffix(".png"), dpi=120)
    fig.savefig(stem.with_suffix(".pdf"))
    plt.close(fig)
    return stem.with_suffix(".png")


# =================================================================================================
# Heatmaps of a sweep (results.nc, layout in jaxsync/sweep/__init__.py) with the Theorem 3 boundary
# =================================================================================================

#: Axis labels with units, keyed by the sweep's dim (short axis) name. Unknown dims fall back to
#: the name itself.
AXIS_LABELS = {
    "mu1": "μ1 [1/s]",
    "mu2": "μ2 [1/s²]",
    "K_d": "K_d [N m s/rad]",
    "K_p": "K_p [N m/rad]",
    "k": "coupling k [-]",
    "K": "coupling k [-]",
    "coupling": "coupling k [-]",
    "K_coupling": "coupling k [-]",
    "scale": "scale [-]",
    "eta0": "η0 [kg m²/s]",
    "t0": "start time t0 [s]",
    "horizon": "horizon T [s]",
    "ic_radius": "IC radius [error-space units]",
}

#: Colour statistics :func:`heatmap` knows by name (any per-gain-point variable also works).
COLOR_LABELS = {
    "converged_fraction": "fraction of ICs converged (empirical)",
    "median_decay_rate": "median decay rate of ‖s_c‖ over converged ICs [1/s] (empirical)",
    "critical_radius": "critical radius r_c [error-space units] (empirical)",
}

_GREY = "0.78"          # "no data" cells (RELIABILITY §3: drawn explicitly, never as a NaN colour)
_HATCH = "0.1"          # hatch colour on light cells
_HATCH_LIGHT = "0.92"   # ... and on dark cells
_HATCH_PATTERN = "//"
_DPI = 130
#: beyond this many small multiples a figure stops being readable; ask for a ``select``.
MAX_PANELS = 12


class PlotResult(list):
    """The files written (``[stem.png, stem.pdf]``, a plain ``list[Path]``) plus what was drawn.

    Attributes (also reachable as ``res["paths"]``, ``res["data"]``, ``res["figure"]``,
    ``res["axes"]``):
      paths   the written files;
      data    one dict per panel (see :func:`heatmap`);
      figure  the matplotlib Figure (already saved; kept for inspection, not shown);
      axes    the panel Axes, in panel order;
      notes   legend/caption texts (list of str).
    """

    def __init__(self, paths, data=None, figure=None, axes=None, notes=None):
        super().__init__(paths)
        self.data = data if data is not None else []
        self.figure = figure
        self.axes = axes if axes is not None else []
        self.notes = notes if notes is not None else []

    @property
    def paths(self) -> list:
        return list(self)

    def __getitem__(self, key):
        if isinstance(key, str):
            if key in ("paths", "data", "figure", "axes", "notes"):
                return getattr(self, key)
            raise KeyError(key)
        return super().__getitem__(key)


def _figure(figsize):
    """A pyplot-free Figure: no global state, no backend switch, nothing to close. savefig picks
    the Agg (PNG) and PDF canvases itself."""
    from matplotlib.figure import Figure
    return Figure(figsize=figsize, layout="constrained")


def _save(fig, out_stem) -> list:
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    # not with_suffix: stems such as "heatmap_K_d=1.0" contain dots
    png = out_stem.parent / (out_stem.name + ".png")
    pdf = out_stem.parent / (out_stem.name + ".pdf")
    fig.savefig(png, dpi=_DPI)
    fig.savefig(pdf)
    return [png, pdf]


def axis_label(dim: str) -> str:
    """'mu1' -> 'μ1 [1/s]'; unknown dims -> the name."""
    return AXIS_LABELS.get(dim, dim)


def _symbol_unit(dim: str):
    lab = axis_label(dim)
    if lab.endswith("]") and " [" in lab:
        sym, unit = lab[:-1].rsplit(" [", 1)
        return sym, ("" if unit == "-" else unit)
    return lab, ""


def _fmt(v) -> str:
    try:
        return f"{float(v):.4g}"
    except (TypeError, ValueError):
        return str(v)


def _fmt_value(dim: str, v) -> str:
    """'K_d', 1.0 -> 'K_d = 1 N m s/rad'."""
    sym, unit = _symbol_unit(dim)
    return f"{sym} = {_fmt(v)}" + (f" {unit}" if unit else "")


def _fmt_gain(v) -> str:
    """A base-gain value from the JSON: scalars, nested lists (equal entries collapse)."""
    if isinstance(v, (list, tuple)):
        flat = np.asarray(v, dtype=object).ravel().tolist()
        try:
            arr = np.asarray(flat, dtype=float)
        except (TypeError, ValueError):
            return str(v)
        if arr.size and np.all(arr == arr.flat[0]):
            return _fmt(arr.flat[0])
        return "[" + ", ".join(_fmt(a) for a in flat) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt_gain(x)}" for k, x in v.items()) + "}"
    return _fmt(v)


def _normalise_status(values) -> np.ndarray:
    """Status as int64: netCDF3 has no uint8, so a store may write int8 (255 -> -1) or int16;
    negatives wrap back, NaN (a masked fill) counts as NOT_RUN."""
    arr = np.asarray(values)
    if arr.dtype.kind == "f":
        arr = np.where(np.isfinite(arr), arr, int(Status.NOT_RUN))
    arr = arr.astype(np.int64)
    return np.where(arr < 0, arr + 256, arr)


def status_counts(status, axis=-1) -> dict:
    """Counts over ``axis`` (the IC axis) of each class of status code:
    converged, bounded, diverged (the *decided* runs); unstable (INTEGRATOR_UNSTABLE and
    UNDER_RESOLVED), undecided, invalid (SINGULAR_*, NONFINITE_INPUT), not_run, other (unknown
    codes). Returns a dict of int arrays."""
    s = _normalise_status(status)
    c = lambda m: np.sum(m, axis=axis).astype(np.int64)  # noqa: E731
    out = {name: c(np.isin(s, [int(x) for x in codes])) for name, codes in STATUS_GROUPS.items()}
    out["other"] = c(~np.isin(s, [int(x) for x in Status]))
    return out


_EXCLUDED = ("unstable", "undecided", "invalid", "not_run", "other")
_EXCLUDED_WORDS = {"unstable": "numerically unstable", "undecided": "undecided",
                   "invalid": "singular/invalid-input", "not_run": "not run",
                   "other": "unknown-status"}


def _is_log(ds, dim, log=None) -> bool:
    if log is not None and dim in log:
        return bool(log[dim])
    if dim not in ds.coords:
        return False
    vals = np.asarray(ds[dim].values, dtype=float)
    return ds[dim].attrs.get("spacing") == "geomspace" and bool(np.all(vals > 0))


def _edges(c, log: bool) -> np.ndarray:
    """Cell edges around sorted centres: midpoints, in log10 space for log axes; the end cells
    extend by half the neighbouring spacing (one value: +-1/2 decade, or +-1/2 unit / 10 %)."""
    c = np.asarray(c, dtype=float)
    u = np.log10(c) if log else c
    if u.size == 1:
        h = 0.5 if log else (0.1 * abs(u[0]) if u[0] != 0 else 0.5)
        e = np.array([u[0] - h, u[0] + h])
    else:
        mid = 0.5 * (u[1:] + u[:-1])
        e = np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
    return 10.0 ** e if log else e


def _nearest_index(ds, dim, value, log) -> int:
    c = np.asarray(ds[dim].values, dtype=float)
    v = float(value)
    if log and v > 0:
        return int(np.argmin(np.abs(np.log(c) - np.log(v))))
    return int(np.argmin(np.abs(c - v)))


def _apply_select(ds, select, log):
    """Nearest-value slices (geometric distance on log axes). A scalar drops the dim, a list keeps
    the chosen values; 'ic_radius' keeps the ICs whose radius is nearest. Returns (ds, notes)."""
    notes = []
    for dim, value in (select or {}).items():
        if dim == "ic_radius" and "ic_radius" in ds.coords and dim not in ds.dims:
            r = np.asarray(ds["ic_radius"].values, dtype=float)
            vals = np.atleast_1d(np.asarray(value, dtype=float))
            keep = np.zeros(r.shape, bool)
            chosen = []
            for v in vals:
                pick = r[np.argmin(np.abs(r - v))]
                keep |= r == pick
                chosen.append(pick)
            ds = ds.isel(ic=np.flatnonzero(keep))
            notes.append("ICs with radius " + ", ".join(_fmt(c) for c in chosen))
            continue
        if dim not in ds.dims:
            raise ValueError(f"select: {dim!r} is not a dim of the results (dims: "
                             f"{list(ds.dims)})")
        if np.ndim(value) == 0:
            i = _nearest_index(ds, dim, value, _is_log(ds, dim, log))
            got = ds[dim].values[i]
            ds = ds.isel({dim: i})
            near = "" if np.isclose(float(got), float(value)) else f" (nearest to {_fmt(value)})"
            notes.append(f"slice {_fmt_value(dim, got)}{near}")
        else:
            idx = sorted({_nearest_index(ds, dim, v, _is_log(ds, dim, log)) for v in value})
            ds = ds.isel({dim: idx})
    return ds, notes


def _gain_dims(ds) -> list:
    if "status" in ds:
        return [d for d in ds["status"].dims if d != "ic"]
    if "thm3_margin" in ds:
        return list(ds["thm3_margin"].dims)
    return [d for d in ds.dims if d in ds.coords and "spacing" in ds[d].attrs]


def _ordered(da, dims):
    """Transpose to ``dims`` first (those present), the rest after, in their order."""
    present = [d for d in dims if d in da.dims]
    return da.transpose(*present, *[d for d in da.dims if d not in present])


def _cell_stats(sub, x, y, color):
    """Per-cell arrays (ny, nx) of one panel. Returns a dict (see :func:`heatmap`)."""
    out = {}
    if "status" in sub:
        st = _ordered(sub["status"], (y, x, "ic"))
        if st.ndim != 3:
            raise ValueError(f"status has dims {sub['status'].dims} in this panel; expected "
                             f"({y}, {x}, ic)")
        counts = status_counts(st.values, axis=-1)
    else:
        counts = None
    out["counts"] = counts
    if color == "converged_fraction":
        if counts is None:
            raise ValueError("color='converged_fraction' needs a status variable")
        decided = counts["converged"] + counts["bounded"] + counts["diverged"]
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(decided > 0, counts["converged"] / np.maximum(decided, 1), np.nan)
        out["fraction"] = frac
        value = frac
    elif color == "median_decay_rate":
        if counts is None or "decay_rate" not in sub:
            raise ValueError("color='median_decay_rate' needs status and decay_rate variables")
        st = _normalise_status(_ordered(sub["status"], (y, x, "ic")).values)
        rate = np.asarray(_ordered(sub["decay_rate"], (y, x, "ic")).values, dtype=float)
        use = (st == Status.CONVERGED) & np.isfinite(rate)
        r = np.where(use, rate, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells -> NaN, masked
            value = np.nanmedian(r, axis=-1)
        value = np.where(use.any(axis=-1), value, np.nan)
        out["n_rate"] = use.sum(axis=-1)
    else:
        if color not in sub:
            have = sorted(str(v) for v in sub.data_vars)
            raise ValueError(f"color={color!r}: no such variable in the results (variables: "
                             f"{have}); known statistics: {sorted(COLOR_LABELS)}")
        da = _ordered(sub[color], (y, x))
        if da.dims[:2] != (y, x):
            raise ValueError(f"{color} has dims {sub[color].dims}; it needs {x} and {y}")
        vals = np.asarray(da.values, dtype=float)
        extra = tuple(range(2, vals.ndim))
        if extra:
            # e.g. critical_radius (axes..., direction): the empirical ball is the min over
            # directions (THEORY §8 (5)); min over "ic" likewise
            out["reduced_over"] = list(da.dims[2:])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                vals = np.nanmin(vals, axis=extra)
        value = vals
    value = np.asarray(value, dtype=float)
    out["value"] = value
    out["masked"] = ~np.isfinite(value)
    if counts is not None:
        excluded = sum(counts[k] for k in _EXCLUDED)
        out["hatched"] = excluded > 0
    else:
        out["hatched"] = np.zeros(value.shape, bool)
    out["color"] = np.ma.masked_array(value, mask=out["masked"])
    return out


def _bilinear(uc, vc, Z, pu, pv):
    """Bilinear interpolation of Z (len(vc), len(uc)) at points (pu, pv), clipped to the grid."""
    pu = np.clip(pu, uc[0], uc[-1])
    pv = np.clip(pv, vc[0], vc[-1])
    i = np.clip(np.searchsorted(uc, pu) - 1, 0, uc.size - 2)
    j = np.clip(np.searchsorted(vc, pv) - 1, 0, vc.size - 2)
    t = (pu - uc[i]) / (uc[i + 1] - uc[i])
    s = (pv - vc[j]) / (vc[j + 1] - vc[j])
    return ((1 - t) * (1 - s) * Z[j, i] + t * (1 - s) * Z[j, i + 1]
            + (1 - t) * s * Z[j + 1, i] + t * s * Z[j + 1, i + 1])


def zero_contour(xc, yc, margin, logx: bool, logy: bool) -> list:
    """The zero level of ``margin`` (len(yc), len(xc)), contoured in the plotted coordinates
    (log10 on log axes, so the line does not bend between grid points on a log plot).

    Returns a list of (k, 2) vertex arrays in data units, each oriented so that margin > 0 lies
    to its LEFT (the side the ticks of the drawn boundary point to)."""
    import contourpy  # a matplotlib dependency

    xc = np.asarray(xc, float)
    yc = np.asarray(yc, float)
    Z = np.asarray(margin, float)
    if xc.size < 2 or yc.size < 2 or not np.any(np.isfinite(Z)):
        return []
    uc = np.log10(xc) if logx else xc
    vc = np.log10(yc) if logy else yc
    gen = contourpy.contour_generator(x=uc, y=vc, z=np.ma.masked_invalid(Z),
                                      line_type="Separate")
    su, sv = uc[-1] - uc[0], vc[-1] - vc[0]
    segs = []
    for seg in gen.lines(0.0):
        seg = np.asarray(seg, float)
        if seg.shape[0] < 2:
            continue
        # orientation: sample the margin just left and right of each piece (axes-normalised
        # units so "left" is left on screen)
        a, b = seg[:-1], seg[1:]
        m = 0.5 * (a + b)
        d = (b - a) / np.array([su, sv])
        n = np.stack([-d[:, 1], d[:, 0]], axis=1)
        nn = np.linalg.norm(n, axis=1, keepdims=True)
        ok = nn[:, 0] > 0
        n = np.where(ok[:, None], n / np.where(nn > 0, nn, 1.0), 0.0)
        eps = 0.02
        left = _bilinear(uc, vc, Z, m[:, 0] + eps * n[:, 0] * su, m[:, 1] + eps * n[:, 1] * sv)
        right = _bilinear(uc, vc, Z, m[:, 0] - eps * n[:, 0] * su, m[:, 1] - eps * n[:, 1] * sv)
        if np.nansum(left - right) < 0:
            seg = seg[::-1]
        out = seg.copy()
        if logx:
            out[:, 0] = 10.0 ** out[:, 0]
        if logy:
            out[:, 1] = 10.0 ** out[:, 1]
        segs.append(out)
    return segs


def _margin_state(margin) -> str:
    m = np.asarray(margin, float)
    fin = m[np.isfinite(m)]
    if fin.size == 0:
        return "nan"
    if np.all(fin > 0):
        return "all"
    if np.all(fin <= 0):
        return "none"
    return "crossing"


def _panel_list(ds, panel_dims, max_panels):
    if not panel_dims:
        return [({}, ds)]
    sizes = [ds.sizes[d] for d in panel_dims]
    n = int(np.prod(sizes))
    if n > max_panels:
        raise ValueError(
            f"{n} panels ({' x '.join(f'{d}: {s}' for d, s in zip(panel_dims, sizes))}) exceed "
            f"max_panels={max_panels}; pass select={{{panel_dims[0]!r}: value}} to slice")
    out = []
    for idx in np.ndindex(*sizes):
        isel = dict(zip(panel_dims, idx))
        sub = ds.isel(isel)
        out.append(({d: sub[d].values.item() for d in panel_dims}, sub))
    return out


def _grid_shape(n):
    ncols = n if n <= 3 else 2 if n == 4 else 3 if n <= 9 else 4
    return int(np.ceil(n / ncols)), ncols


def _json_attr(ds, name):
    raw = ds.attrs.get(name)
    if raw is None:
        return None
    if isinstance(raw, (bytes, np.bytes_)):
        raw = raw.decode()
    if isinstance(raw, str):
        try:
            return json.loads(raw)
        except ValueError:
            return raw
    return raw


def _subtitle(ds, ds_full, select_notes) -> list:
    """Lines under the title: fixed gains; ICs and horizon; slices."""
    lines = []
    swept = set(_gain_dims(ds_full))
    paths = {d: str(ds_full[d].attrs.get("path", d)) for d in swept if d in ds_full.coords}
    swept_names = swept | {p.rsplit(".", 1)[-1] for p in paths.values()}
    base = _json_attr(ds, "base_gains")
    if isinstance(base, dict):
        items = [f"{k} = {_fmt_gain(v)}" for k, v in base.items() if k not in swept_names]
        if items:
            lines.append("fixed gains: " + ", ".join(items))
    elif base is not None:
        lines.append(f"fixed gains: {base}")
    parts = []
    fam = ds.attrs.get("ic_family")
    n_ic = ds.sizes.get("ic", 0)
    ic_txt = f"ICs: {n_ic} per gain point" if n_ic else "ICs"
    if fam is not None:
        ic_txt += f", family '{fam}'"
    if "ic_radius" in ds.coords:
        r = np.unique(np.asarray(ds["ic_radius"].values, dtype=float))
        if r.size == 1:
            ic_txt += f", radius {_fmt(r[0])}"
        elif r.size <= 5:
            ic_txt += ", radii " + ", ".join(_fmt(v) for v in r)
        else:
            ic_txt += f", radii {_fmt(r[0])}–{_fmt(r[-1])} ({r.size} values)"
        ic_txt += " [error-space units]"
    parts.append(ic_txt)
    hor = ds.attrs.get("horizon")
    if hor is not None:
        parts.append(f"horizon T = {_fmt(hor)} s")
    parts.extend(select_notes)
    lines.append("; ".join(parts))
    return [_wrap_parts(s, 110) for s in lines]


def _wrap_parts(text: str, width: int) -> str:
    """Wrap at '; ' and ', ' only, so 'K_d = 1 N m s/rad' never splits inside a value."""
    out, line = [], ""
    for tok in re.split(r"(?<=[;,]) ", text):
        if line and len(line) + 1 + len(tok) > width:
            out.append(line)
            line = tok
        else:
            line = f"{line} {tok}" if line else tok
    out.append(line)
    return "\n".join(out)


def heatmap(ds, out_stem: Path, x: str, y: str, color: str = "converged_fraction",
            select: dict | None = None, thm3: bool = True, *, title: str | None = None,
            log: dict | None = None, max_panels: int = MAX_PANELS, cmap: str = "viridis",
            vmin: float | None = None, vmax: float | None = None) -> PlotResult:
    """Heatmap(s) of a sweep over two swept axes, with the Theorem 3 boundary. Writes
    ``out_stem.png`` (dpi 130) and ``out_stem.pdf``.

    ds: the results Dataset (layout: ``jaxsync/sweep/__init__.py``), read only.
    x, y: dim names of two grid axes. Axes whose coord has attrs spacing == 'geomspace' are drawn
      on log scales (override per dim with ``log={'mu2': False}``); cell edges are midpoints in
      the plotted (log or linear) coordinate.
    color:
      'converged_fraction'  converged / (converged + bounded + diverged) over dim ``ic`` per cell,
                            fixed 0-1 colour scale. Unstable (INTEGRATOR_UNSTABLE,
                            UNDER_RESOLVED), UNDECIDED, singular/invalid and not-run runs are
                            excluded from the fraction (RELIABILITY §3 "aggregates over OK
                            elements");
      'median_decay_rate'   median of decay_rate over the converged runs with a rate fit [1/s];
      'critical_radius'     the variable critical_radius (dims beyond x, y and the panel dims,
                            e.g. a direction dim, are reduced by min: the empirical ball);
      any other per-gain-point variable (e.g. 'thm3_margin') is drawn as is.
      A cell with at least one excluded run is hatched '//'; a cell with no value (e.g. every run
      excluded) is grey ("no data") and, if runs were excluded, hatched as well.
    select: nearest-value slices, e.g. {'K_d': 1.0} (a list keeps several values as panels;
      'ic_radius' keeps the ICs of the nearest radius). Remaining swept dims become panels (small
      multiples with a shared colour bar; at most ``max_panels``).
    thm3: draw the zero contour of thm3_margin (per gain point) with ticks pointing to margin > 0,
      where Theorem 3 guarantees convergence for small enough initial errors, labelled with
      attrs thm3_variant; and μ1* of (43) (attrs thm3_mu1_star) as a dashed line when x or y is
      mu1. When the margin does not change sign in a panel, the legend (and the panel) says so.

    Returns a :class:`PlotResult`: the written paths (a list) with ``.figure``, ``.axes``,
    ``.notes`` and ``.data``: one dict per panel with
      panel      {dim: value} of the panel dims;
      x, y       sorted centres; x_edges, y_edges; logx, logy;
      value      (ny, nx) float, NaN where no data; color: the same as the masked array drawn;
      fraction   (ny, nx) (converged_fraction only);
      counts     {converged, bounded, diverged, unstable, undecided, invalid, not_run, other}:
                 (ny, nx) int counts over ic (None without status);
      hatched    (ny, nx) bool; masked (ny, nx) bool;
      margin     (ny, nx) or None; margin_state 'crossing' | 'all' | 'none' | 'nan' | None;
      boundary   list of (k, 2) vertex arrays [data units], margin > 0 on their left;
      mu1_star   float or None.
    Arrays are indexed [iy, ix] (as matplotlib's pcolormesh).
    """
    from matplotlib import colors as mcolors
    from matplotlib import patheffects as pe
    from matplotlib.collections import PatchCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    if x == y:
        raise ValueError(f"x and y must be different dims, both are {x!r}")
    for d in (x, y):
        if d not in ds.dims:
            raise ValueError(f"{d!r} is not a dim of the results (dims: {list(ds.dims)}); "
                             "a zip sweep (dim 'point') has no grid to draw")
    if select and (x in select or y in select):
        raise ValueError("select must not slice the plotted axes x and y")
    ds_full = ds
    ds, select_notes = _apply_select(ds, select, log)
    logx, logy = _is_log(ds, x, log), _is_log(ds, y, log)
    ds = ds.sortby([x, y])
    gain_dims = _gain_dims(ds)
    panel_dims = [d for d in gain_dims if d not in (x, y)]
    panels = _panel_list(ds, panel_dims, max_panels)

    xc = np.asarray(ds[x].values, dtype=float)
    yc = np.asarray(ds[y].values, dtype=float)
    xe, ye = _edges(xc, logx), _edges(yc, logy)

    variant = ds.attrs.get("thm3_variant", "variant unknown")
    mu1_star = ds.attrs.get("thm3_mu1_star")
    try:
        mu1_star = float(mu1_star) if mu1_star is not None else None
    except (TypeError, ValueError):
        mu1_star = None
    has_margin = thm3 and "thm3_margin" in ds

    data = []
    for pvals, sub in panels:
        d = _cell_stats(sub, x, y, color)
        d.update(panel=pvals, x=xc, y=yc, x_edges=xe, y_edges=ye, logx=logx, logy=logy,
                 margin=None, margin_state=None, boundary=[], mu1_star=None)
        if has_margin:
            m = np.asarray(_ordered(sub["thm3_margin"], (y, x)).values, dtype=float)
            d["margin"] = m
            d["margin_state"] = _margin_state(m)
            d["boundary"] = zero_contour(xc, yc, m, logx, logy)
        if thm3 and mu1_star is not None and np.isfinite(mu1_star) and "mu1" in (x, y):
            d["mu1_star"] = mu1_star
        data.append(d)

    # ---- colour scale, shared by the panels
    if color == "converged_fraction":
        lo, hi = 0.0, 1.0
    else:
        allv = np.concatenate([d["value"][np.isfinite(d["value"])] for d in data])
        lo = float(allv.min()) if allv.size else 0.0
        hi = float(allv.max()) if allv.size else 1.0
        if hi <= lo:
            lo, hi = lo - 0.5 * max(abs(lo), 1.0), hi + 0.5 * max(abs(hi), 1.0)
    lo = lo if vmin is None else vmin
    hi = hi if vmax is None else vmax
    if color == "critical_radius" and lo > 0 and hi / lo > 20:
        norm = mcolors.LogNorm(vmin=lo, vmax=hi)
    else:
        norm = mcolors.Normalize(vmin=lo, vmax=hi)
    cm = plt_cmap(cmap).with_extremes(bad=_GREY)

    n = len(data)
    nrows, ncols = _grid_shape(n)
    if n == 1:
        figsize = (7.2, 6.8)
    else:
        figsize = (2.75 * ncols + 1.5, 2.45 * nrows + 3.0)
    fig = _figure(figsize)
    axs = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    flat = axs.ravel()
    for ax in flat[n:]:
        ax.set_visible(False)
    flat = flat[:n]

    small = 8 if n > 1 else 9
    outline = [pe.withStroke(linewidth=3.4, foreground="black")]
    ticks = pe.withTickedStroke(angle=90, spacing=9, length=0.9, linewidth=1.3)
    boundary_style = dict(color="white", lw=1.8, path_effects=outline + [ticks])
    mesh = None
    for k, (ax, d) in enumerate(zip(flat, data)):
        ax.set_facecolor("white")
        mesh = ax.pcolormesh(xe, ye, d["color"], cmap=cm, norm=norm, shading="flat")
        # hatch in black on light cells and in white on dark ones, so it shows on every colour
        rgba = cm(norm(d["color"]))
        lum = 0.299 * rgba[..., 0] + 0.587 * rgba[..., 1] + 0.114 * rgba[..., 2]
        for dark, hcol in ((False, _HATCH), (True, _HATCH_LIGHT)):
            hy, hx = np.nonzero(d["hatched"] & ((lum < 0.4) == dark))
            if hy.size:
                rects = [Rectangle((xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i])
                         for i, j in zip(hy, hx)]
                ax.add_collection(PatchCollection(rects, facecolor="none", edgecolor=hcol,
                                                  hatch=_HATCH_PATTERN, linewidth=0.0,
                                                  zorder=2))
        for seg in d["boundary"]:
            ax.plot(seg[:, 0], seg[:, 1], zorder=4, **boundary_style)
        if d["mu1_star"] is not None:
            line = ax.axvline if x == "mu1" else ax.axhline
            lim = (xe[0], xe[-1]) if x == "mu1" else (ye[0], ye[-1])
            if min(lim) <= d["mu1_star"] <= max(lim):
                line(d["mu1_star"], color="black", lw=1.6, ls=(0, (5, 3)), zorder=5,
                     path_effects=[pe.withStroke(linewidth=3.2, foreground="white")])
        if logx:
            ax.set_xscale("log")
        if logy:
            ax.set_yscale("log")
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        row, col = divmod(k, ncols)
        if row == nrows - 1 or k + ncols >= n:
            ax.set_xlabel(axis_label(x))
            ax.xaxis.set_tick_params(labelbottom=True)
        if col == 0:
            ax.set_ylabel(axis_label(y))
        if d["panel"]:
            ax.set_title(", ".join(_fmt_value(dd, v) for dd, v in d["panel"].items()),
                         fontsize=small + 1)
        if n > 1 and d["margin_state"] in ("all", "none", "nan"):
            txt = {"all": "Thm 3 margin > 0\neverywhere here",
                   "none": "Thm 3 margin ≤ 0\neverywhere here",
                   "nan": "Thm 3 margin\nundefined here"}[d["margin_state"]]
            ax.text(0.97, 0.03, txt, transform=ax.transAxes, ha="right", va="bottom",
                    fontsize=small - 1, bbox=dict(boxstyle="round,pad=0.25", fc="white",
                                                  ec="0.5", alpha=0.85), zorder=6)
        ax.tick_params(labelsize=small)

    cbar = fig.colorbar(mesh, ax=list(flat), shrink=0.9 if n == 1 else 0.8, pad=0.02)
    clabel = COLOR_LABELS.get(color, color)
    if color == "critical_radius" and data and data[0].get("reduced_over"):
        clabel = (f"critical radius r_c, min over {', '.join(data[0]['reduced_over'])} "
                  "[error-space units] (empirical)")
    cbar.set_label(clabel, fontsize=small + 1)
    cbar.ax.tick_params(labelsize=small)

    # ---- legend: boundary, μ1*, hatching, no data, and what could not be drawn
    handles, labels = [], []
    blank = Patch(visible=False)
    states = [d["margin_state"] for d in data]
    if thm3 and not has_margin:
        handles.append(blank)
        labels.append("Theorem 3: no thm3_margin in the results, boundary not drawn")
    elif has_margin:
        pnames = lambda st: "; ".join(  # noqa: E731
            ", ".join(_fmt_value(dd, v) for dd, v in d["panel"].items())
            for d in data if d["margin_state"] == st)
        if any(d["boundary"] for d in data):
            handles.append(Line2D([], [], **boundary_style))
            labels.append(f"Theorem 3 boundary ({variant}): margin = 0; ticks point to margin > 0,"
                          "\nwhere Theorem 3 guarantees convergence for small enough initial "
                          "errors")
        where = "in this window" if n == 1 else None
        for st, txt in (("none", "margin ≤ 0 at every gain point {w}: no Theorem 3 guarantee"),
                        ("all", "margin > 0 at every gain point {w}: Theorem 3 guarantees "
                                "convergence\nfor small enough initial errors throughout"),
                        ("nan", "margin undefined (NaN) at every gain point {w}")):
            if st in states:
                w = where or ("in this window" if all(s == st for s in states)
                              else f"in panel(s) {pnames(st)}")
                handles.append(blank)
                labels.append(f"Theorem 3 ({variant}): " + txt.format(w=w))
    if thm3 and mu1_star is not None and "mu1" in (x, y) and np.isfinite(mu1_star):
        lim = (xe[0], xe[-1]) if x == "mu1" else (ye[0], ye[-1])
        lab = f"μ1* (43) = {_fmt(mu1_star)} 1/s"
        if min(lim) <= mu1_star <= max(lim):
            handles.append(Line2D([], [], color="black", lw=1.6, ls=(0, (5, 3)),
                                  path_effects=[pe.withStroke(linewidth=3.2, foreground="white")]))
        else:
            handles.append(blank)
            lab += " (outside the plotted range)"
        labels.append(lab)

    tot = {k: int(sum(np.sum(d["counts"][k]) for d in data)) if data[0]["counts"] is not None
           else 0 for k in ("converged", "bounded", "diverged") + _EXCLUDED}
    n_hatched = int(sum(np.sum(d["hatched"]) for d in data))
    if n_hatched:
        parts = [f"{tot[k]} {_EXCLUDED_WORDS[k]}" for k in _EXCLUDED if tot[k]]
        if len(parts) > 1:
            txt = ", ".join(parts[:-1]) + ", " + parts[-1]
        else:
            txt = parts[0]
        handles.append(Patch(facecolor="white", edgecolor=_HATCH, hatch=_HATCH_PATTERN, lw=0.0))
        labels.append(f"hatched: {txt} runs in {n_hatched} cell{'s' if n_hatched != 1 else ''}"
                      "\n(excluded from the colour statistic)")
    n_masked = int(sum(np.sum(d["masked"]) for d in data))
    if n_masked:
        why = {"converged_fraction": "no decided run",
               "median_decay_rate": "no converged run with a rate fit"}.get(color, "no value")
        handles.append(Patch(facecolor=_GREY, edgecolor="0.5", lw=0.5))
        labels.append(f"grey: no data ({why}) in {n_masked} cell{'s' if n_masked != 1 else ''}")

    # ---- caption: run counts (decided runs split by class), the outside_thm3 tag
    cap = []
    if data[0]["counts"] is not None:
        n_runs = sum(tot.values())
        n_gain = sum(d["value"].size for d in data)
        cap.append(f"{n_runs} runs ({n_gain} gain points × {ds.sizes.get('ic', 0)} ICs); "
                   f"decided: {tot['converged']} converged, {tot['bounded']} bounded, "
                   f"{tot['diverged']} diverged")
    if "outside_thm3" in ds and thm3:
        o = np.asarray(ds["outside_thm3"].values).astype(bool)
        cap.append(f"outside_thm3 (Theorem 3 conditions fail): {int(o.sum())} of {o.size} "
                   "gain points")
    cap.append("empirical (simulation), not certified")
    caption = "; ".join(cap)
    notes = list(labels) + [caption]

    # wrap the caption to the figure width (about 0.6 em per character)
    width = int(0.92 * figsize[0] * 72 / (0.6 * small))
    wrapped = ["\n".join(_wrap_parts(line, width) for line in lab.split("\n"))
               for lab in labels]
    fig.legend(handles, wrapped, loc="outside lower center", ncols=1, fontsize=small,
               frameon=False, handlelength=2.6, handleheight=1.1,
               title=_wrap_parts(caption, width), title_fontsize=small, alignment="left")

    if title is None:
        what = {"converged_fraction": "converged fraction",
                "median_decay_rate": "median decay rate",
                "critical_radius": "critical radius"}.get(color, color)
        title = f"Empirical convergence: {what} over {_symbol_unit(x)[0]} × {_symbol_unit(y)[0]}"
        sid = ds.attrs.get("sweep_id")
        if sid:
            title += f" (sweep {sid})"
        comp = ds.attrs.get("complete")
        if comp is not None and not bool(comp):
            title += " [INCOMPLETE sweep]"
    sub = _subtitle(ds, ds_full, select_notes)
    fig.suptitle("\n".join([title] + sub), fontsize=small + 1)

    paths = _save(fig, out_stem)
    return PlotResult(paths, data=data, figure=fig, axes=list(flat), notes=notes)


def plt_cmap(name):
    import matplotlib
    return matplotlib.colormaps[name]


# =================================================================================================
# Semi-global study: critical radius against the joint gain scale
# =================================================================================================

def _quantile_key(k) -> float:
    if isinstance(k, str):
        s = k.strip().lower().lstrip("q").rstrip("%")
        v = float(s)
        return v / 100.0 if v > 1 else v
    v = float(k)
    return v / 100.0 if v > 1 else v


def radius_scaling_plot(scales, r_c_min, r_c_quantiles: dict, out_stem: Path, *,
                        title: str | None = None, subtitle: str | None = None,
                        r_max: float | None = None, ref_slope: float | None = None,
                        thm3_scale: float | None = None) -> PlotResult:
    """Critical radius r_c against the joint scale factor of (K_d, μ1, μ2), log-log
    (THEORY §8 (6)): min over directions (the empirical ball) as a line, the outermost two
    quantiles as a band, the median (if given) as a line, other quantiles as thin lines.

    scales: (m,) positive scale factors. r_c_min: (m,). r_c_quantiles: {q: (m,)} with q a float in
      (0, 1) or a percentage or a string like 'q10', '0.9', '50%'.
    r_max: the search limit of the bisection (dotted line; r_c at or above it is censored).
    ref_slope: draws a reference power law ∝ scale^ref_slope through the first finite min point.
    thm3_scale: the scale at which Theorem 3's conditions start to hold (vertical dotted line).
    Non-finite or non-positive values are left out (said in the legend).
    Returns a :class:`PlotResult` (paths, .figure, .axes, .data = [dict of the arrays]).
    """
    s = np.asarray(scales, dtype=float)
    rmin = np.asarray(r_c_min, dtype=float)
    if s.ndim != 1 or rmin.shape != s.shape:
        raise ValueError(f"scales and r_c_min must be 1-D of equal length, got {s.shape} and "
                         f"{rmin.shape}")
    qs = sorted(((_quantile_key(k), np.asarray(v, dtype=float)) for k, v in
                 (r_c_quantiles or {}).items()), key=lambda t: t[0])
    for q, v in qs:
        if v.shape != s.shape:
            raise ValueError(f"quantile {q}: shape {v.shape} != scales {s.shape}")
    order = np.argsort(s)
    s, rmin = s[order], rmin[order]
    qs = [(q, v[order]) for q, v in qs]
    good = lambda a: np.isfinite(a) & (a > 0) & np.isfinite(s) & (s > 0)  # noqa: E731

    fig = _figure((6.6, 5.4))
    ax = fig.subplots()
    dropped = int(np.sum(~good(rmin)))
    if len(qs) >= 2:
        (qlo, vlo), (qhi, vhi) = qs[0], qs[-1]
        ok = good(vlo) & good(vhi)
        ax.fill_between(s[ok], vlo[ok], vhi[ok], color="tab:blue", alpha=0.22, lw=0,
                        label=f"quantiles {qlo:.0%}–{qhi:.0%} over directions")
    for q, v in qs:
        ok = good(v)
        if np.isclose(q, 0.5):
            ax.plot(s[ok], v[ok], "-", color="tab:blue", lw=1.6, label="median over directions")
        elif len(qs) > 2 and q not in (qs[0][0], qs[-1][0]):
            ax.plot(s[ok], v[ok], "-", color="tab:blue", lw=0.7, alpha=0.7,
                    label=f"quantile {q:.0%}")
    ok = good(rmin)
    ax.plot(s[ok], rmin[ok], "o-", color="black", lw=1.6, ms=4,
            label="min over directions (empirical ball estimate)")
    if r_max is not None:
        ax.axhline(r_max, color="0.3", ls=":", lw=1.2, label=f"search limit r_max = {_fmt(r_max)}")
    if ref_slope is not None and ok.any():
        i0 = np.flatnonzero(ok)[0]
        ax.plot(s[ok], rmin[i0] * (s[ok] / s[i0]) ** ref_slope, "--", color="tab:red", lw=1.0,
                label=f"reference ∝ scale^{_fmt(ref_slope)}")
    if thm3_scale is not None:
        ax.axvline(thm3_scale, color="tab:green", ls=":", lw=1.4,
                   label=f"Theorem 3 conditions hold from scale {_fmt(thm3_scale)}")
    if dropped:
        ax.plot([], [], " ", label=f"{dropped} scale(s) without a finite min r_c not drawn")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("joint scale factor of (K_d, μ1, μ2) [-]")
    ax.set_ylabel("critical radius r_c [error-space units]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="best")
    head = title or "Semi-global check: critical radius vs joint gain scale (empirical)"
    fig.suptitle(head + (f"\n{textwrap.fill(subtitle, 100)}" if subtitle else ""), fontsize=10)
    paths = _save(fig, out_stem)
    data = [dict(scales=s, r_c_min=rmin, quantiles=dict(qs))]
    return PlotResult(paths, data=data, figure=fig, axes=[ax])


# =================================================================================================
# A run directory: redraw from results.nc alone
# =================================================================================================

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
        raise ResultsFileError(f"{path}: not a readable results.nc ({size} bytes; {type(exc).__name__}: {why})") from None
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
    gain = [d for d in _gain_dims(ds) if d not in select]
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
                tag += f"_{d}={_fmt(v)}"
            stem = out_dir / f"heatmap_{color}_{x}_{y}{tag}"
            paths.extend(heatmap(ds, stem, x, y, color=color, select=sel or None, **opts))
    return paths
