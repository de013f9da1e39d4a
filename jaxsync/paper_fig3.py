"""The paper's Section VII / Fig. 3 comparison, reproduced IN KIND
(docs/sweeps.md, "The paper's experiment, reproduced in kind").

Two robots under the observer-based controller (47)/(14)/(19): mutual synchronisation with
K12 = K21 = 100 (``configs/paper_fig3_coupled.yaml``) against the uncoupled tracking controller
K12 = K21 = 0 (``configs/paper_fig3_uncoupled.yaml``). The two configs differ only in
``gains.coupling``. The robot model, model mismatch, disturbance, gains, trajectory and initial
errors are ASSUMPTIONS by jaxsync (the CFT transposer data are not public, docs/sweeps.md,
"Things that go wrong", item 20); the config comments give each choice and its reason.

Coupling only matters under a robot-dependent disturbance or a model mismatch
(docs/equations.md, "Error dynamics and what follows from them"; docs/sweeps.md, "Things that
go wrong", item 7). For p = 2, e_12 = (I + K12 + K21)^-1 (s_1 - s_2), so the cross error is
attenuated by about 1 / (1 + K12 + K21) = 1/201 relative to the uncoupled case, less the part
of the observer bias that M_c^-1 does not attenuate (docs/equations.md, "Error dynamics and what
follows from them", "Where coupling matters").

``run_fig3(out_dir)`` runs both configs (a standard run folder each: resolved_config.yaml,
trajectory.npz, summary.json), draws ``fig3.png``/``fig3.pdf`` and writes ``fig3_numbers.json``
with the numbers it returns. Command line: ``python -m jaxsync.paper_fig3 OUT_DIR [a.b=value ...]``
(overrides go to both runs).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

__all__ = ["run_fig3", "draw_fig3", "window_sups", "CONFIG_DIR", "COUPLED_CONFIG",
           "UNCOUPLED_CONFIG", "WINDOW_START"]

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
COUPLED_CONFIG = CONFIG_DIR / "paper_fig3_coupled.yaml"
UNCOUPLED_CONFIG = CONFIG_DIR / "paper_fig3_uncoupled.yaml"
#: The sups are taken over t in [WINDOW_START * T, T] (after the start-up transient).
WINDOW_START = 0.5
CASES = ("coupled", "uncoupled")


def window_sups(tr: dict, joint: int = 0, start: float = WINDOW_START) -> dict:
    """sup |e_11|, |e_22|, |e_12| of one joint over t in [start T, T] of a recorded trajectory
    (t, q (T, p, n), q_d (T, n)); robots 1 and 2."""
    t, q, q_d = np.asarray(tr["t"]), np.asarray(tr["q"]), np.asarray(tr["q_d"])
    w = t >= start * t[-1] - 1e-12
    e = _errors(q, q_d, joint)
    return {k: float(np.max(np.abs(v[w]))) for k, v in e.items()}


def _errors(q, q_d, joint):
    return {"e_11": q[:, 0, joint] - q_d[:, joint], "e_22": q[:, 1, joint] - q_d[:, joint],
            "e_12": q[:, 0, joint] - q[:, 1, joint]}


def _ratio(a, b):
    return a / b if b > 0 else math.inf


def _describe(cfg) -> str:
    """One-line subtitle: robot model, mismatch, disturbance, gains (all from the config)."""
    m, d, g = cfg.model, cfg.disturbance, cfg.gains
    robot = {"pelican": "2x Pelican 2-DOF (Kelly et al. Table 5.1)",
             "cft_standin": "2x CFT stand-in 4-DOF (assumed parameters)",
             "pelican_chain": "2x Pelican (serial chain)"}.get(cfg.robots.family, cfg.robots.family)
    mism = (f"model inertia x{m.mass_scale:g}" if m.mass_scale != 1.0 else "exact inertia")
    if cfg.robots.friction is not None or cfg.robots.family == "cft_standin":
        mism += f", model friction x{m.friction_scale:g}"
    fmt = lambda a: "[" + "; ".join(", ".join(f"{x:g}" for x in row) for row in a) + "]"  # noqa: E731
    dist = (f"d_i = d0 + a sin(w t + phi), d0 = {fmt(d.d0)}, a = {fmt(d.amp)}, "
            f"w = {fmt(d.omega)}, phi = {fmt(d.phase)} N m")
    kp = g.K_p if not isinstance(g.K_p, list) else g.K_p[0]
    kd = g.K_d if not isinstance(g.K_d, list) else g.K_d[0]
    gains = f"K_p = {kp:g}, K_d = {kd:g}, mu1 = {g.mu1:g}, mu2 = {g.mu2:g}"
    return (f"{robot}; {mism}; {dist}\n{gains}; robot model, mismatch, disturbance and gains are "
            "ASSUMPTIONS (CFT data not public)")


def draw_fig3(trajs: dict, cfgs: dict, numbers: dict, stem: Path, joint: int = 0):
    """Fig. 3 layout: e_11 (dashed), e_22 (dotted), e_12 (solid) for one joint over time; left
    column coupled, right column uncoupled; bottom row the same errors as |e| on a log scale.
    Writes stem.png and stem.pdf; returns both paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11.0, 7.0), sharex=True, sharey="row",
                             constrained_layout=True)
    styles = {"e_11": dict(ls="--", color="tab:blue", lw=1.2, label=r"$e_{1,1}$"),
              "e_22": dict(ls=":", color="tab:orange", lw=1.6, label=r"$e_{2,2}$"),
              "e_12": dict(ls="-", color="k", lw=1.4, label=r"$e_{1,2}$")}
    for col, case in enumerate(CASES):
        tr = trajs[case]
        t = np.asarray(tr["t"])
        e = _errors(np.asarray(tr["q"]), np.asarray(tr["q_d"]), joint)
        k = cfgs[case].gains.coupling
        nb = numbers[case]
        t0 = numbers["window"][0]
        for key in ("e_11", "e_22", "e_12"):
            axes[0, col].plot(t, e[key], **styles[key])
            axes[1, col].semilogy(t, np.maximum(np.abs(e[key]), 1e-12), **styles[key])
        title = ("coupled (mutual synchronisation)" if case == "coupled"
                 else "uncoupled (tracking controller)")
        axes[0, col].set_title(f"{title}: $K_{{12}} = K_{{21}} = {k:g}$", fontsize=10)
        axes[0, col].text(
            0.98, 0.97,
            f"sup over t >= {t0:g} s:\n|e11| {nb['sup_e_11']:.2e}\n|e22| {nb['sup_e_22']:.2e}\n"
            f"|e12| {nb['sup_e_12']:.2e} rad", transform=axes[0, col].transAxes, ha="right",
            va="top", fontsize=8, family="monospace",
            bbox=dict(boxstyle="round", fc="white", alpha=0.8))
        for r in (0, 1):
            axes[r, col].axvspan(t0, t[-1], color="0.9", zorder=0)
            axes[r, col].grid(alpha=0.3)
        axes[1, col].set_xlabel("time [s]")
    axes[0, 0].set_ylabel(f"joint {joint + 1} error [rad]")
    axes[1, 0].set_ylabel(f"|error|, joint {joint + 1} [rad]")
    axes[1, 0].set_ylim(bottom=1e-5)
    axes[0, 0].legend(loc="lower right", fontsize=9)
    att = numbers["coupled_e12_over_uncoupled_e12"]
    fig.suptitle(
        "Fig. 3 in kind: synchronisation errors, coupled vs uncoupled (shaded: window of the "
        f"sups); coupled/uncoupled sup|e12| = {att:.3g} (ideal 1/(1+K12+K21) = "
        f"{numbers['ideal_attenuation']:.3g})\n" + _describe(cfgs["coupled"]), fontsize=8.5)
    stem = Path(stem)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    fig.savefig(paths[0], dpi=130)
    fig.savefig(paths[1])
    plt.close(fig)
    return paths


def _check_precision(cfg):
    import jax
    if cfg.simulation.precision == "float64" and not jax.config.jax_enable_x64:
        raise RuntimeError("float64 runs need jax_enable_x64: call "
                           "jax.config.update('jax_enable_x64', True) first (the library never "
                           "flips it, docs/conventions.md#precision-and-jax-set-up); "
                           "`python -m jaxsync.paper_fig3` does")


def run_fig3(out_dir, overrides: Iterable[str] = (), joint: int = 0,
             start: float = WINDOW_START, coupled_config: Optional[Path] = None,
             uncoupled_config: Optional[Path] = None, run_figures: bool = False) -> dict:
    """Run the coupled and uncoupled configs into ``out_dir/coupled`` and ``out_dir/uncoupled``,
    draw ``out_dir/fig3.png`` / ``.pdf`` and write ``out_dir/fig3_numbers.json``.

    ``overrides`` (``a.b=value``) apply to both runs (e.g. ``simulation.T=6.0``). Returns:
      - ``coupled`` / ``uncoupled``: K (= K12 = K21), ``sup_e_11``, ``sup_e_22``, ``sup_e_12``
        [rad] of joint ``joint`` over t in [start T, T], plus status, h_rho, substeps, peak
        torques [N m] and wall time [s];
      - ``ratio_e12_over_e11`` and ``ratio_e12_over_e22``: {coupled, uncoupled};
      - ``coupled_e12_over_uncoupled_e12`` and ``ideal_attenuation`` = 1 / (1 + K12 + K21);
      - ``window`` [start T, T], ``joint`` (0-based), ``figure`` (png, pdf paths).
    """
    import time

    from .config import dump_yaml, load_run_config
    from .runner import run_to_folder

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"coupled": Path(coupled_config or COUPLED_CONFIG),
             "uncoupled": Path(uncoupled_config or UNCOUPLED_CONFIG)}
    overrides = list(overrides)
    cfgs, trajs, numbers = {}, {}, {}
    for case in CASES:
        cfg = load_run_config(paths[case], overrides)
        _check_precision(cfg)
        if cfg.robots.count != 2:
            raise ValueError(f"{paths[case]}: Fig. 3 compares two robots, robots.count = "
                             f"{cfg.robots.count}")
        if cfg.coupling.topology != "all_to_all":
            raise ValueError(f"{paths[case]}: expected coupling.topology all_to_all (K12 = K21)")
        n = {"pelican": 2, "pelican_chain": 2, "cft_standin": 4}[cfg.robots.family]
        if not 0 <= joint < n:
            raise ValueError(f"joint {joint} out of range for {n}-joint robots")
        t0 = time.perf_counter()
        summary = run_to_folder(cfg, out / case, dump_yaml(cfg), figure=run_figures)
        wall = time.perf_counter() - t0
        with np.load(out / case / "trajectory.npz") as z:
            tr = {k: z[k] for k in ("t", "q", "q_d")}
        sups = window_sups(tr, joint, start)
        integ = summary["integration"]
        numbers[case] = {"K": cfg.gains.coupling, **{f"sup_{k}": v for k, v in sups.items()},
                         "status": summary["status"], "h_rho": integ["h_rho"],
                         "substeps": integ["substeps"], "step_ok": integ["step_ok"],
                         "peak_torque": summary["peak_torque"],
                         "blow_up": summary["blow_up"]["happened"], "wall_s": wall}
        cfgs[case], trajs[case] = cfg, tr
    T = float(trajs["coupled"]["t"][-1])
    c, u = numbers["coupled"], numbers["uncoupled"]
    k = c["K"]
    numbers.update({
        "joint": joint,
        "window": [start * T, T],
        "ratio_e12_over_e11": {"coupled": _ratio(c["sup_e_12"], c["sup_e_11"]),
                               "uncoupled": _ratio(u["sup_e_12"], u["sup_e_11"])},
        "ratio_e12_over_e22": {"coupled": _ratio(c["sup_e_12"], c["sup_e_22"]),
                               "uncoupled": _ratio(u["sup_e_12"], u["sup_e_22"])},
        "coupled_e12_over_uncoupled_e12": _ratio(c["sup_e_12"], u["sup_e_12"]),
        "ideal_attenuation": 1.0 / (1.0 + 2.0 * k) / (1.0 / (1.0 + 2.0 * u["K"])),
    })
    fig_paths = draw_fig3(trajs, cfgs, numbers, out / "fig3", joint=joint)
    numbers["figure"] = [str(p) for p in fig_paths]
    (out / "fig3_numbers.json").write_text(json.dumps(numbers, indent=2))
    return numbers


def main(argv=None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m jaxsync.paper_fig3",
                                 description="Fig. 3 in kind: coupled vs uncoupled pair")
    ap.add_argument("out_dir")
    ap.add_argument("overrides", nargs="*", help="a.b=value overrides applied to both runs")
    ap.add_argument("--joint", type=int, default=1, help="joint to plot, 1-based (default 1)")
    args = ap.parse_args(argv)
    from .config import ConfigError
    from .runtime import setup_jax
    setup_jax()
    try:
        r = run_fig3(args.out_dir, args.overrides, joint=args.joint - 1)
    except ConfigError as exc:
        print(f"jaxsync.paper_fig3: error: {exc}", file=sys.stderr)
        return 2
    for case in CASES:
        n = r[case]
        print(f"{case:9s} K = {n['K']:g}: sup|e11| {n['sup_e_11']:.3e}  sup|e22| "
              f"{n['sup_e_22']:.3e}  sup|e12| {n['sup_e_12']:.3e} rad  (t in "
              f"[{r['window'][0]:g}, {r['window'][1]:g}] s; h_rho {n['h_rho']:.3g}, "
              f"{n['status']}, {n['wall_s']:.1f} s)")
    print(f"e12/e11: coupled {r['ratio_e12_over_e11']['coupled']:.3g}, uncoupled "
          f"{r['ratio_e12_over_e11']['uncoupled']:.3g};  coupled/uncoupled e12 "
          f"{r['coupled_e12_over_uncoupled_e12']:.3g} (ideal {r['ideal_attenuation']:.3g})")
    print(f"wrote {r['figure'][0]}, {r['figure'][1]}, {Path(args.out_dir) / 'fig3_numbers.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
