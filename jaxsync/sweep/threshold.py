"""Smallest converging gain: a vectorised bisection on one gain per gain point of the other
axes (docs/sweeps.md, "Finding a threshold: `jaxsync threshold`").

"What is the smallest mu2 that still converges at mu1 = 50?": for every gain point a of the
sweep's other axes, find the threshold t(a) of gain G (any sweepable path: gains.mu2, mu1, K_p,
K_d, coupling, scale) such that the closed loop *converges* for G >= t and not below, to a
relative tolerance ``rtol``. "Converges" at a gain value means: the fraction of the sweep's
initial conditions (all of ``initial.radii`` x ``initial.count``, drawn exactly as the grid
engine draws them) whose run is CONVERGED (after rule v2) is at least ``level`` (default 1:
every IC). Runs that are not decided (UNDECIDED, INTEGRATOR_UNSTABLE, UNDER_RESOLVED, bad
input) count as not converged, and flag the point (bit THRESHOLD_UNCERTAIN) when the predicate
failed with such runs present: the threshold is then an upper estimate of the decided one.

Monotonicity assumption: along G, the predicate is false below t and true above (more gain
does not hurt). The bisection finds *a* crossing inside the bracket, the smallest one only when
that holds. The bracket [lo, hi] is checked, never extended: lo must fail and hi must converge;
otherwise the point is flagged THRESHOLD_LO_CONVERGES (threshold <= lo, reported as lo) or
THRESHOLD_HI_FAILS (no converging value up to hi, reported NaN). ``probe`` extra log-spaced
values per point test the assumption after the bisection: a failing value above the threshold
or a converging one below it sets THRESHOLD_NONMONOTONE.

Machinery: :func:`jaxsync.sweep.radius.bisect_radius` (vectorised geometric bisection of
elements that converge *below* a critical value) on u = 1/G, and the grid engine's chunk
program and rule-v2 confirmation (:func:`jaxsync.sweep.engine.compute_chunk`), one batched call
per round over every active (gain point, IC) pair; each (gain point, value) is simulated once.

The Theorem 3 threshold drawn beside it: at every gain point, the smallest G from which
``thm3_margin`` (the sweep's thm3 variant and eta0) stays positive, on a dense log grid from
THM3_DECADES_BELOW decades below lo to THM3_DECADES_ABOVE above hi, the zero crossing
interpolated linearly in log G (NaN where the margin is not positive at the grid's top).

threshold.nc (netCDF3, CF conventions as results.nc): dims = the other axes (none: scalars);
threshold, gain_lo (largest value seen to fail), gain_hi (smallest seen to converge),
threshold_status (flags with masks), n_runs, converged_fraction_lo/_hi, thm3_threshold; the
coordinates of the other axes; attrs gain (path), lo, hi, rtol, level, max_iter, probe,
n_ic, ic_family, horizon, dt, substeps, thm3_variant, config_yaml, sweep_id, provenance.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ..runtime import atomic_write

__all__ = ["THRESHOLD_OK", "THRESHOLD_LO_CONVERGES", "THRESHOLD_HI_FAILS", "THRESHOLD_MAX_ITER",
           "THRESHOLD_UNCERTAIN", "THRESHOLD_NONMONOTONE", "THRESHOLD_STATUS_NAMES",
           "threshold_status_name", "bisect_threshold", "probe_monotone", "thm3_threshold", "ThresholdResult",
           "threshold_study", "run_threshold", "resolve_gain", "DEFAULT_RTOL", "DEFAULT_LEVEL"]

THRESHOLD_OK = 0              #: bracketed to rtol
THRESHOLD_LO_CONVERGES = 1    #: converges already at lo: threshold <= lo (reported lo)
THRESHOLD_HI_FAILS = 2        #: fails still at hi: no threshold in the bracket (reported NaN)
THRESHOLD_MAX_ITER = 3        #: bracketed, but max_iter steps did not reach rtol
THRESHOLD_UNCERTAIN = 16      #: flag bit: undecided runs were counted as not converged
THRESHOLD_NONMONOTONE = 32    #: flag bit: a probe contradicts the monotonicity assumption
THRESHOLD_STATUS_NAMES = {THRESHOLD_OK: "ok", THRESHOLD_LO_CONVERGES: "lo_converges",
                          THRESHOLD_HI_FAILS: "hi_fails", THRESHOLD_MAX_ITER: "max_iter"}
DEFAULT_RTOL = 0.03
DEFAULT_LEVEL = 1.0
DEFAULT_MAX_ITER = 30
#: the Theorem 3 threshold is searched from this many decades below lo ...
THM3_DECADES_BELOW = 3
#: ... to this many above hi (the printed bounds sit decades above the empirical thresholds)
THM3_DECADES_ABOVE = 6
#: points of that dense log grid per gain point (a step of ~2 % in G for a 10-decade range)
THM3_GRID = 1201
#: a fraction counts as reaching ``level`` up to this round-off (fractions are k / n_ic)
LEVEL_SLACK = 1e-12


def threshold_status_name(code: int) -> str:
    """'ok', 'lo_converges', ... with '+uncertain' / '+nonmonotone' for the flag bits."""
    code = int(code)
    base = THRESHOLD_STATUS_NAMES.get(code & 15, f"code{code & 15}")
    return base + ("+uncertain" if code & THRESHOLD_UNCERTAIN else "") + (
        "+nonmonotone" if code & THRESHOLD_NONMONOTONE else "")


def threshold_flag_attrs() -> dict:
    codes = sorted(THRESHOLD_STATUS_NAMES)
    return {"flag_values": codes + [THRESHOLD_UNCERTAIN, THRESHOLD_NONMONOTONE],
            "flag_masks": [15] * len(codes) + [THRESHOLD_UNCERTAIN, THRESHOLD_NONMONOTONE],
            "flag_meanings": " ".join([THRESHOLD_STATUS_NAMES[c] for c in codes]
                                      + ["uncertain", "nonmonotone"])}


# ------------------------------------------------------------------------ the bisection

@dataclass
class Bracketed:
    """What :func:`bisect_threshold` returns, per element (arrays of length B)."""

    threshold: np.ndarray        # sqrt(gain_lo gain_hi); lo when lo converges; NaN when hi fails
    gain_lo: np.ndarray          # largest value seen to fail (NaN: none)
    gain_hi: np.ndarray          # smallest value seen to converge (NaN: none)
    status: np.ndarray           # int8 code | flag bits
    n_eval: np.ndarray           # predicate evaluations per element
    n_rounds: int = 0


def bisect_threshold(predicate, lo, hi, rtol: float = DEFAULT_RTOL,
                     max_iter: int = DEFAULT_MAX_ITER, on_round=None) -> Bracketed:
    """Vectorised geometric bisection of the smallest value where ``predicate`` holds, for B
    independent elements (monotone: false below the threshold, true above).

    predicate(values (B,) float64) -> ok (B,) bool, or (ok, uncertain): called with all B
      values (finished elements get the value they were last evaluated at, so a caching
      predicate can skip them). An *uncertain* false result flags the element.
    lo, hi: (B,) or scalars, 0 < lo < hi < inf: the bracket, checked and never extended:
      lo must fail (else THRESHOLD_LO_CONVERGES, threshold = lo), hi must hold (else
      THRESHOLD_HI_FAILS, threshold NaN). Then bisection at sqrt(lo hi) until hi/lo - 1 <=
      rtol (ok) or max_iter steps (max_iter); threshold = sqrt(gain_lo gain_hi), within a
      factor sqrt(1 + rtol) of the true one for a monotone element.
    It is :func:`jaxsync.sweep.radius.bisect_radius` on u = 1/value with r_min = 1/hi and
    r_max = 1/lo (a value converging above the threshold is a radius converging below it);
    the bracket's ends are evaluated at exactly lo and hi."""
    from .radius import (BISECT_ABOVE_R_MAX, BISECT_BELOW_R_MIN, BISECT_MAX_ITER,
                         BISECT_UNCERTAIN, bisect_radius)
    lo = np.array(lo, np.float64, ndmin=1)
    hi = np.array(hi, np.float64, ndmin=1)
    lo, hi = (np.array(a, np.float64) for a in np.broadcast_arrays(lo, hi))
    if lo.ndim != 1 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
                            and np.all(lo > 0) and np.all(hi > lo)):
        raise ValueError("need finite 0 < lo < hi for every element")
    u_lo, u_hi = 1.0 / hi, 1.0 / lo

    def to_value(u):
        u = np.asarray(u, np.float64)
        with np.errstate(divide="ignore"):
            v = 1.0 / u
        return np.where(u == u_hi, lo, np.where(u == u_lo, hi, v))

    def classify(u):
        res = predicate(to_value(u))
        return res

    def rounds(k, mode, u):
        if on_round is not None:
            on_round(k, mode, to_value(u))

    b = bisect_radius(classify, u_lo, u_hi, rtol, max_iter, r_min=u_lo, r_max=u_hi,
                      grow=2.0, on_round=rounds)
    r_c, ulo, uhi, st = b
    code = st & ~BISECT_UNCERTAIN
    with np.errstate(divide="ignore", invalid="ignore"):
        g_hi = np.where(ulo > 0, to_value(ulo), np.nan)        # converging end
        g_lo = np.where(np.isfinite(uhi), to_value(uhi), np.nan)  # failing end
        thr = np.sqrt(g_lo * g_hi)
    out = np.full(lo.shape, THRESHOLD_OK, np.int8)
    lo_conv = code == BISECT_ABOVE_R_MAX
    hi_fail = code == BISECT_BELOW_R_MIN
    out[lo_conv] = THRESHOLD_LO_CONVERGES
    out[hi_fail] = THRESHOLD_HI_FAILS
    out[code == BISECT_MAX_ITER] = THRESHOLD_MAX_ITER
    thr[lo_conv], g_hi[lo_conv], g_lo[lo_conv] = lo[lo_conv], lo[lo_conv], np.nan
    thr[hi_fail], g_lo[hi_fail], g_hi[hi_fail] = np.nan, hi[hi_fail], np.nan
    out |= np.where((st & BISECT_UNCERTAIN) != 0, THRESHOLD_UNCERTAIN, 0).astype(np.int8)
    return Bracketed(threshold=thr, gain_lo=g_lo, gain_hi=g_hi, status=out,
                     n_eval=np.asarray(b.n_eval), n_rounds=int(b.n_rounds))


def probe_monotone(predicate, gain_lo, gain_hi, lo: float, hi: float, n: int) -> np.ndarray:
    """Elements (bool (B,)) where one of ``n`` log-spaced values strictly inside (lo, hi)
    contradicts monotonicity: the predicate fails above the smallest converging value seen
    (gain_hi) or holds below the largest failing one (gain_lo). NaN ends are not tested."""
    gain_lo, gain_hi = np.asarray(gain_lo, float), np.asarray(gain_hi, float)
    bad = np.zeros(gain_lo.shape, bool)
    for x in np.geomspace(lo, hi, int(n) + 2)[1:-1] if n else ():
        res = predicate(np.full(gain_lo.shape, x))
        ok = np.asarray(res[0] if isinstance(res, tuple) else res, bool)
        with np.errstate(invalid="ignore"):
            bad |= (~ok & (x > gain_hi)) | (ok & (x < gain_lo))
    return bad


# ------------------------------------------------------------------------ Theorem 3

def thm3_threshold(values, margin) -> np.ndarray:
    """Per row of ``margin`` (..., N) on the ascending positive grid ``values`` (N,): the
    smallest value from which the margin stays positive to the grid's end, its zero crossing
    interpolated linearly in log(value); NaN when the margin is not positive at the end,
    values[0] when it is positive everywhere (the bound lies at or below the grid)."""
    x = np.log(np.asarray(values, np.float64))
    m = np.asarray(margin, np.float64)
    flat = m.reshape(-1, m.shape[-1])
    out = np.full(flat.shape[0], np.nan)
    for r, row in enumerate(flat):
        pos = np.isfinite(row) & (row > 0)
        if not pos[-1]:
            continue
        k = len(pos) - 1
        while k > 0 and pos[k - 1]:
            k -= 1
        if k == 0:
            out[r] = math.exp(x[0])
            continue
        m0, m1 = row[k - 1], row[k]
        w = (0.0 - m0) / (m1 - m0) if np.isfinite(m0) and m1 != m0 else 1.0
        out[r] = math.exp(x[k - 1] + min(max(w, 0.0), 1.0) * (x[k] - x[k - 1]))
    return out.reshape(m.shape[:-1])


# ------------------------------------------------------------------------ the study

def resolve_gain(gain: str) -> str:
    """'mu2' or 'gains.mu2' -> 'gains.mu2'; ConfigError (exit 2) for anything else."""
    from ..codes import SWEEPABLE
    from ..config import ConfigError
    path = gain if gain.startswith("gains.") else f"gains.{gain}"
    gains = [p for p in SWEEPABLE if p.startswith("gains.")]   # more gain is assumed to help
    if path not in gains:
        raise ConfigError(f"--gain {gain!r}: not a sweepable gain; choose one of "
                          + ", ".join(p.split(".", 1)[1] for p in gains))
    return path


@dataclass
class ThresholdResult:
    path: Path
    ds: Any
    gain: str
    threshold: np.ndarray        # (gain shape...) of the other axes; () without
    status: np.ndarray
    thm3: np.ndarray
    elapsed_s: float = 0.0
    n_simulations: int = 0
    n_rounds: int = 0
    extra: dict = field(default_factory=dict)

    def table(self) -> str:
        ds = self.ds
        name = self.gain.split(".", 1)[1]
        gdims = list(ds["threshold"].dims)
        head = "".join(f"{d:>12}" for d in gdims) + (
            f"{name + ' thr':>12}{'fails at':>12}{'conv. at':>12}{'frac@hi':>9}"
            f"{'Thm3 ' + name:>12}  status")
        lines = [head]
        shape = self.threshold.shape
        for idx in np.ndindex(*shape):
            row = "".join(f"{float(ds[d].values[idx[k]]):>12.4g}" for k, d in enumerate(gdims))
            row += (f"{self.threshold[idx]:>12.4g}{float(ds['gain_lo'].values[idx]):>12.4g}"
                    f"{float(ds['gain_hi'].values[idx]):>12.4g}"
                    f"{float(ds['converged_fraction_hi'].values[idx]):>9.3g}"
                    f"{self.thm3[idx]:>12.4g}  {threshold_status_name(self.status[idx])}")
            lines.append(row)
        return "\n".join(lines)


#: printed under the table (the same words: docs/sweeps.md)
TABLE_LEGEND = ("columns: thr = smallest converging value to rtol (geometric middle of 'fails "
                "at' and 'conv. at'); frac@hi = fraction of ICs CONVERGED at 'conv. at'; Thm3 = "
                "smallest value from which the Theorem 3 margin is positive (nan: none in the "
                "searched range); status: ok, lo_converges (threshold <= lo), hi_fails (none up "
                "to hi), max_iter; +uncertain: undecided runs counted as not converged (the "
                "threshold is an upper estimate); +nonmonotone: a probe contradicts "
                "monotonicity")


def _other_config(cfg, gpath):
    """The sweep without the bisected gain's axis (grid; a zip of one other axis becomes a
    grid). ConfigError for a zip of several other axes."""
    from ..config import ConfigError
    others = tuple(a for a in cfg.axes if a.path != gpath)
    if cfg.combine == "zip" and len(others) > 1:
        raise ConfigError("jaxsync threshold needs combine: grid (the other axes give the gain "
                          "points; a zip of several axes has no line to plot against)",
                          key="combine")
    return dataclasses.replace(cfg, axes=others, combine="grid")


def _gain_axis(gpath, values, spacing="geomspace"):
    from .spec import Axis
    v = np.asarray(values, np.float64)
    v.setflags(write=False)
    return Axis(path=gpath, name=gpath.split(".", 1)[1], values=v, spacing=spacing,
                args=(float(v[0]), float(v[-1]), int(v.size)))


def bracket_for(cfg, gpath, lo, hi):
    """(lo, hi): the given ones, else the min / max of the sweep's axis on the gain;
    ConfigError when neither is there or they are not 0 < lo < hi < inf."""
    from ..config import ConfigError
    ax = next((a for a in cfg.axes if a.path == gpath), None)
    if lo is None or hi is None:
        if ax is None:
            raise ConfigError(f"give --lo and --hi: the sweep has no axis on {gpath} to take "
                              f"the bracket from")
        lo = float(np.min(ax.values)) if lo is None else lo
        hi = float(np.max(ax.values)) if hi is None else hi
    lo, hi = float(lo), float(hi)
    if not (0 < lo < hi < math.inf):
        raise ConfigError(f"threshold bracket: need 0 < lo < hi < inf, got lo={lo:g}, hi={hi:g}")
    return lo, hi


def threshold_study(cfg, gain: str, out_dir, *, lo: Optional[float] = None,
                    hi: Optional[float] = None, rtol: float = DEFAULT_RTOL,
                    level: float = DEFAULT_LEVEL, max_iter: int = DEFAULT_MAX_ITER,
                    probe: int = 0, chunk_size: Optional[int] = None, devices=None,
                    argv: Sequence = (), stream=None) -> ThresholdResult:
    """Bisect the threshold of ``gain`` at every gain point of the sweep's other axes and
    write ``out_dir/threshold.nc`` (layout: module docstring). Bad options: ConfigError."""
    import jax
    import xarray as xr

    from ..codes import GAIN_AXIS_UNITS
    from ..config import ConfigError
    from . import spec as S
    from .engine import (build_base, compute_chunk, make_chunk_program, per_gain_theorem3,
                         provenance, sweep_inputs)
    from .radius import classify_status
    from .store.cf import axis_attrs, cf_attrs

    stream = stream or sys.stderr
    t0 = time.perf_counter()
    gpath = resolve_gain(gain)
    lo, hi = bracket_for(cfg, gpath, lo, hi)
    if not (0 < rtol < 1) or not (0 < level <= 1) or max_iter < 1 or probe < 0:
        raise ConfigError(f"threshold options: need 0 < rtol < 1, 0 < level <= 1, max_iter >= 1 "
                          f"and probe >= 0, got rtol={rtol:g}, level={level:g}, "
                          f"max_iter={max_iter}, probe={probe}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg_o = _other_config(cfg, gpath)
    # substeps (auto) chosen over the bracket: the other axes x 8 log-spaced values of G
    cfg_probe = dataclasses.replace(cfg_o, axes=cfg_o.axes + (
        _gain_axis(gpath, np.geomspace(lo, hi, 8)),))
    built = build_base(cfg)
    paths, pattern, root_key, rho_fric, substeps = sweep_inputs(cfg_probe, built)
    nG, n_ic = S.n_gain_points(cfg_o), S.n_ic(cfg_o)
    vals = S.gain_values(cfg_o, np.arange(nG))
    V_o = (np.stack([vals[a.path] for a in cfg_o.axes], axis=-1) if cfg_o.axes
           else np.zeros((nG, 0)))
    nd = len(devices) if devices is not None else len(jax.local_devices())
    want = int(chunk_size or cfg.engine.chunk_size)
    C0 = int(min(want, int(math.ceil(nG * n_ic / nd) * nd)))
    prog = make_chunk_program(built, pattern, paths, cfg.initial, root_key, rho_fric, C0,
                              devices)
    C = prog.chunk_size
    print(f"jaxsync threshold {cfg.name}: smallest {gpath} in [{lo:g}, {hi:g}] with a "
          f"CONVERGED fraction >= {level:g} of {n_ic} ICs, at {nG} gain point(s), rtol "
          f"{rtol:g}; {prog.n_devices} device(s), chunk {C}, dt {built.dt:g} s x {substeps} "
          f"substeps, T {cfg.base.simulation.T:g} s", file=stream, flush=True)

    history: list = [dict() for _ in range(nG)]   # value -> (fraction, uncertain, statuses)
    counters = dict(sims=0, confirmed=0)

    def evaluate(values):
        """(fraction CONVERGED, any uncertain) per element at values (nG,), cached."""
        todo = [e for e in range(nG) if float(values[e]) not in history[e]]
        if todo:
            e_idx = np.repeat(np.asarray(todo, np.int64), n_ic)
            c_idx = np.tile(np.arange(n_ic, dtype=np.int32), len(todo))
            V = np.concatenate([V_o[e_idx], np.asarray(values, np.float64)[e_idx, None]], 1)
            status = np.empty(e_idx.size, np.int64)
            for s0 in range(0, e_idx.size, C):
                sl = slice(s0, s0 + C)
                out = compute_chunk(prog, V[sl], c_idx[sl], substeps, built.dt, built.dtype)
                status[sl] = out["status"]
                counters["sims"] += int(out["status"].size)
                counters["confirmed"] += int(np.sum(out["confirmed"]))
            for k, e in enumerate(todo):
                st = status[k * n_ic:(k + 1) * n_ic]
                conv, unc = classify_status(st)
                history[e][float(values[e])] = (float(np.mean(conv)), bool(np.any(unc)), st)
        frac = np.array([history[e][float(values[e])][0] for e in range(nG)])
        unc = np.array([history[e][float(values[e])][1] for e in range(nG)])
        return frac, unc

    def predicate(values):
        frac, unc = evaluate(values)
        ok = frac >= level - LEVEL_SLACK
        return ok, unc & ~ok

    def on_round(k, mode, values):
        from .radius import _MODE_DONE
        act = int(np.sum(mode != _MODE_DONE))
        print(f"jaxsync threshold: round {k + 1}: {act}/{nG} gain point(s) active, "
              f"{counters['sims']} simulations so far, {time.perf_counter() - t0:.0f} s",
              file=stream, flush=True)

    res = bisect_threshold(predicate, np.full(nG, lo), np.full(nG, hi), rtol, max_iter,
                           on_round=on_round)
    thr, g_lo, g_hi, st = res.threshold, res.gain_lo, res.gain_hi, res.status.copy()
    st[probe_monotone(predicate, g_lo, g_hi, lo, hi, probe)] |= THRESHOLD_NONMONOTONE

    def frac_at(v):
        return np.array([history[e].get(float(v[e]), (np.nan,))[0] if np.isfinite(v[e])
                         else np.nan for e in range(nG)])

    # Theorem 3 threshold on a dense log grid of the gain at every gain point
    print(f"jaxsync threshold: Theorem 3 threshold of {gpath} on {THM3_GRID} values x {nG} "
          f"gain point(s) (model constants by sampling: may take a minute)...", file=stream,
          flush=True)
    dense = np.geomspace(lo / 10.0 ** THM3_DECADES_BELOW, hi * 10.0 ** THM3_DECADES_ABOVE,
                         THM3_GRID)
    cfg_thm = dataclasses.replace(cfg_o, axes=cfg_o.axes + (_gain_axis(gpath, dense),))
    margin, _, _, _, _ = per_gain_theorem3(cfg_thm, built, pattern)
    t3 = thm3_threshold(dense, np.asarray(margin).reshape(nG, THM3_GRID))
    elapsed = time.perf_counter() - t0

    # ---- threshold.nc
    gshape = tuple(len(a) for a in cfg_o.axes)
    gdims = tuple(a.name for a in cfg_o.axes)
    units = GAIN_AXIS_UNITS[gpath]

    def var(name, values, dtype=None, u=None, **extra):
        values = np.asarray(values).reshape(gshape)
        if dtype is not None:
            values = values.astype(dtype)
        at = cf_attrs(name, units=u)
        at.update(extra)
        for k in ("flag_values", "flag_masks"):
            if k in at:
                at[k] = np.asarray(at[k]).astype(values.dtype)
        return xr.Variable(gdims, values, at)

    name = gpath.split(".", 1)[1]
    data = {
        "threshold": var("threshold", thr, u=units,
                         long_name=f"smallest {name} whose CONVERGED fraction over the ICs is "
                                   f">= {level:g} (to rtol {rtol:g}; see threshold_status)"),
        "gain_lo": var("gain_lo", g_lo, u=units, long_name=f"largest {name} seen to fail"),
        "gain_hi": var("gain_hi", g_hi, u=units, long_name=f"smallest {name} seen to converge"),
        "threshold_status": var("threshold_status", st, np.int8, **threshold_flag_attrs()),
        "n_runs": var("n_runs", res.n_eval * n_ic, np.int32,
                      long_name="simulations made for the gain point"),
        "converged_fraction_lo": var("converged_fraction_lo", frac_at(g_lo)),
        "converged_fraction_hi": var("converged_fraction_hi", frac_at(g_hi)),
        "thm3_threshold": var("thm3_threshold", t3, u=units,
                              long_name=f"smallest {name} from which the Theorem 3 margin "
                                        f"({cfg.thm3.variant}) is positive (NaN: none in the "
                                        f"searched range)"),
    }
    coords = {a.name: xr.Variable((a.name,), np.asarray(a.values, np.float64),
                                  axis_attrs(a.path, a.spacing)) for a in cfg_o.axes}
    prov = provenance(S.sweep_fingerprint(cfg), argv, cfg.initial.seed,
                      cfg.base.simulation.precision)
    attrs = dict(
        Conventions="CF-1.8",
        title=f"jaxsync threshold {cfg.name}: smallest converging {gpath} (empirical)",
        note=("vectorised geometric bisection per gain point; assumes convergence is monotone "
              "in the gain (fails below, converges above); the bracket is checked, not "
              "extended (docs/sweeps.md, finding a threshold)"),
        gain=gpath, lo=float(lo), hi=float(hi), rtol=float(rtol), level=float(level),
        max_iter=int(max_iter), probe=int(probe), n_ic=int(n_ic), ic_family=cfg.initial.family,
        seed=int(cfg.initial.seed), horizon=float(cfg.base.simulation.T), dt=float(built.dt),
        substeps=int(substeps), n_rounds=int(res.n_rounds),
        n_simulations=int(counters["sims"]), n_confirmed=int(counters["confirmed"]),
        elapsed_s=float(elapsed), thm3_variant=cfg.thm3.variant,
        thm3_eta0_optimised=int(cfg.thm3.eta0 is None),
        thm3_search=np.asarray([dense[0], dense[-1]], np.float64),
        sweep_id=S.sweep_fingerprint(cfg), config_yaml=S.dump_sweep_yaml(cfg),
        provenance=json.dumps(prov, sort_keys=True, default=str),
    )
    if cfg.thm3.eta0 is not None:
        attrs["thm3_eta0"] = float(cfg.thm3.eta0)
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    path = out_dir / "threshold.nc"
    atomic_write(path, ds.to_netcdf(None, engine="scipy", format="NETCDF3_64BIT"))
    print(f"jaxsync threshold: {counters['sims']} simulations in {res.n_rounds} rounds "
          f"({counters['confirmed']} confirmed at finer steps), {elapsed:.1f} s; wrote {path}",
          file=stream, flush=True)
    return ThresholdResult(path=path, ds=ds, gain=gpath, threshold=thr.reshape(gshape),
                           status=st.reshape(gshape), thm3=t3.reshape(gshape),
                           elapsed_s=elapsed, n_simulations=int(counters["sims"]),
                           n_rounds=int(res.n_rounds),
                           extra=dict(history=history, substeps=substeps))


def draw_figure(result: ThresholdResult, out_dir) -> list:
    """The threshold against the first other axis (one line per value of a second one, at
    most 8) with the Theorem 3 threshold, into out_dir/figures/threshold_<gain>_<x>.png/pdf;
    nothing without another axis. Returns the paths."""
    from ..plots.lines import threshold_plot
    ds = result.ds
    gdims = list(ds["threshold"].dims)
    if not gdims:
        return []
    fig_dir = Path(out_dir) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    name = result.gain.split(".", 1)[1]
    pr = threshold_plot(ds, fig_dir / f"threshold_{name}_{gdims[0]}")
    return [Path(p) for p in pr]


def run_threshold(cfg, gain: str, out_dir, *, plot: bool = True, stream=None, **kw) -> int:
    """CLI entry point (``jaxsync threshold SWEEP --gain G``): :func:`threshold_study`, the
    table, the figure. Returns 0. Not resumable (threshold.nc is replaced atomically)."""
    stream = stream or sys.stderr
    res = threshold_study(cfg, gain, out_dir, stream=stream, **kw)
    print(res.table(), file=stream, flush=True)
    print(TABLE_LEGEND, file=stream, flush=True)
    if plot:
        for pth in draw_figure(res, out_dir):
            print(f"jaxsync threshold: figure {pth}", file=stream, flush=True)
    return 0
