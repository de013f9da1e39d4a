"""Line plots: the time plot of one run (laid out like the paper's Fig. 2/3) and the
semi-global study (critical radius against the joint gain scale)."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from .draw import PlotResult, figure, pyplot, save
from .text import fmt

__all__ = ["time_plot", "radius_scaling_plot"]


def time_plot(tr: dict, stem: Path, title: str = "", joint: int = 0, robots=(0, 1)):
    """Top: q_d and q_i for one joint. Bottom: e_11, e_22 and e_12 for that joint over time
    (the layout of the paper's Fig. 2/3). Writes stem.png and stem.pdf."""
    plt = pyplot()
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
    (docs/sweeps.md): min over directions (the empirical ball) as a line, the outermost two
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

    fig = figure((6.6, 5.4))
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
        ax.axhline(r_max, color="0.3", ls=":", lw=1.2, label=f"search limit r_max = {fmt(r_max)}")
    if ref_slope is not None and ok.any():
        i0 = np.flatnonzero(ok)[0]
        ax.plot(s[ok], rmin[i0] * (s[ok] / s[i0]) ** ref_slope, "--", color="tab:red", lw=1.0,
                label=f"reference ∝ scale^{fmt(ref_slope)}")
    if thm3_scale is not None:
        ax.axvline(thm3_scale, color="tab:green", ls=":", lw=1.4,
                   label=f"Theorem 3 conditions hold from scale {fmt(thm3_scale)}")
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
    paths = save(fig, out_stem)
    data = [dict(scales=s, r_c_min=rmin, quantiles=dict(qs))]
    return PlotResult(paths, data=data, figure=fig, axes=[ax])
