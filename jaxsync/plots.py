"""Figures (matplotlib only; no jax). Time plots laid out like the paper's Fig. 2/3."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["time_plot"]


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
