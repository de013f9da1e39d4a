"""Empirical critical radius per direction: geometric bisection (docs/sweeps.md, "Critical
radius"; steps 5 and 6 of docs/sweeps.md, "An honest procedure for empirical regions").

For every gain point a and initial-condition direction d (the sweep's ``initial.count``
directions, drawn exactly like the grid engine's: ``fold_in(root_key, d)``, so direction d here
is direction d of every radius of a ``jaxsync sweep``), find the radius r_c(a, d) at which the
closed loop stops converging, to a relative tolerance ``rtol`` (2-5 %). The empirical ball
estimate at a gain point is min_d r_c, plus quantiles over directions. Everything is
*empirical*, not certified: sampling directions only gives an upper estimate of the true
worst-case ball, and bisection assumes that along one direction convergence is monotone in the
radius (converges below r_c, fails above); it reports the first crossing it finds.

Two layers:

- :func:`bisect_radius` - pure numpy, vectorised over elements, given a ``classify`` callback
  (radii (B,) -> converged (B,) bool, or (converged, uncertain)). Testable without any robot.
- :func:`critical_radius_sweep` - the sweep-level driver: one compiled program
  jit(shard_map(vmap(element))) (or jit(vmap) on one device) whose element takes
  (swept values + radius, direction index, substeps); main runs plus rule-v2 confirmation of
  blow-ups/under-resolved steps through :func:`jaxsync.sweep.engine.compute_chunk` (the radius
  travels as an extra last column of the value matrix, so the engine's confirmation logic is
  reused unchanged). Writes ``out_dir/radius.nc``.

Classification of one run (status after rule v2, ``jaxsync.metrics.Status``):
  CONVERGED                                   -> converging radius;
  DIVERGED, BOUNDED                           -> failing radius (decided);
  UNDECIDED, INTEGRATOR_UNSTABLE, UNDER_RESOLVED, SINGULAR_*, NONFINITE_INPUT
                                              -> *uncertain*: treated as FAILING (so r_c is
     never over-estimated by a run we could not decide: conservative, like step 3 of
     docs/sweeps.md, "An honest procedure for empirical regions": "never count an undecided run
     as converged"), and the element is FLAGGED (bit :data:`BISECT_UNCERTAIN` of
     ``bisect_status``; ``n_uncertain`` counts such runs). A flagged r_c is a lower estimate of
     the decided one (e.g. the demo in docs/sweeps.md#an-honest-procedure-for-empirical-regions: a
     peaking run that a longer horizon shows to be convergent). ``status_at_hi`` says what the
     smallest failing radius actually was.

radius.nc (xarray, netCDF3 via scipy; CF conventions as results.nc: every variable and
coordinate has units and long_name from jaxsync.codes, codes are CF flag variables):
  dims    one per swept axis (grid; short names, as results.nc) or ``point`` (zip); ``direction``;
          ``quantile`` for the per-gain quantiles; ``robot``, ``joint``.
  per (axes..., direction):
          critical_radius  r_c = sqrt(r_lo r_hi) for bisect_status 'ok' or 'max_iter';
                           censored: r_max when even r_max converges ('above_r_max', r_hi = inf),
                           0 when even r_min fails ('below_r_min', r_lo = 0);
          r_lo             largest radius seen to converge (the conservative value);
          r_hi             smallest radius seen to fail (or classified uncertain);
          bisect_status    int8: code (0 ok, 1 above_r_max, 2 below_r_min, 3 max_iter) plus 16
                           when an uncertain run was counted as failing (CF flag_values with
                           flag_masks 15 / 16: decodes to e.g. 'ok+uncertain');
          n_runs, n_uncertain (int16); status_at_lo / status_at_hi (int16 Status codes of the
          runs at r_lo / r_hi, status flags; 255 not_run = none).
  per direction: e0, e_dot0, q_tilde0, z0 (direction, robot, joint): the unit-radius IC
          (the IC at radius r is r times it).
  per gain point (axes...):
          critical_radius_min (min over directions: the empirical ball estimate),
          critical_radius_quantile (quantile, axes...), n_censored_above, n_censored_below,
          n_flagged, thm3_margin, thm3_binding (int8, flags), outside_thm3 (int8, flags).
  attrs   Conventions, rtol, r_min, r_max, max_iter, grow, r_bracket (two numbers), family
          (= ic_family), n_directions, config_yaml (resolved), config (JSON), sweep_id,
          bisect_status_names (JSON, read by the plots), horizon, dt, substeps, n_rounds,
          n_simulations, elapsed_s, thm3_variant, thm3_eta0_optimised (thm3_eta0 when
          fixed), thm3_mu1_star, thm3_mu1_label, base_gains, provenance, note.

Run the scaling study: ``jaxsync radius sweeps/radius_scaling.yaml -o OUT``.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..runtime import atomic_write

log = logging.getLogger("jaxsync.sweep.radius")

__all__ = [
    "BISECT_OK", "BISECT_ABOVE_R_MAX", "BISECT_BELOW_R_MIN", "BISECT_MAX_ITER",
    "BISECT_UNCERTAIN", "BISECT_STATUS_NAMES", "bisect_status_name", "Bisection",
    "bisect_radius", "classify_status", "make_radius_program", "RadiusResult",
    "critical_radius_sweep", "run_radius", "draw_figures", "QUANTILES",
    "DEFAULT_R_MIN", "DEFAULT_R_MAX", "DEFAULT_RTOL",
]

BISECT_OK = 0            #: bracketed to rtol
BISECT_ABOVE_R_MAX = 1   #: converges at r_max: r_c >= r_max (reported as r_max; censored)
BISECT_BELOW_R_MIN = 2   #: fails at r_min: r_c < r_min (reported as 0; censored)
BISECT_MAX_ITER = 3      #: bracketed, but max_iter bisection steps did not reach rtol
BISECT_UNCERTAIN = 16    #: flag bit: an uncertain run (undecided/unstable) was counted as failing
BISECT_STATUS_NAMES = {BISECT_OK: "ok", BISECT_ABOVE_R_MAX: "above_r_max",
                       BISECT_BELOW_R_MIN: "below_r_min", BISECT_MAX_ITER: "max_iter"}

QUANTILES = (0.1, 0.5, 0.9)
DEFAULT_R_MIN = 1e-3
DEFAULT_R_MAX = 64.0
DEFAULT_RTOL = 0.03
_NO_STATUS = 255
#: printed under the table of :meth:`RadiusResult.table` (the same words: docs/sweeps.md)
TABLE_LEGEND = ("columns: r_c min = min over directions (the empirical ball estimate); qNN = "
                "quantiles over directions; >r_max = directions still converging at --r-max "
                "(censored, r_c >= r_max); <r_min = directions failing already at --r-min "
                "(censored, r_c reported 0); flag = directions where an uncertain run "
                "(UNDECIDED, INTEGRATOR_UNSTABLE, UNDER_RESOLVED, bad input) was counted as "
                "failing: their r_c is a lower estimate")


def bisect_flag_attrs() -> dict:
    """CF flags of ``bisect_status``: the code in the low bits (flag_masks 15) and the
    uncertain bit (mask 16); a value decodes to e.g. 'ok+uncertain'."""
    codes = sorted(BISECT_STATUS_NAMES)
    return {"flag_values": codes + [BISECT_UNCERTAIN],
            "flag_masks": [BISECT_UNCERTAIN - 1] * len(codes) + [BISECT_UNCERTAIN],
            "flag_meanings": " ".join([BISECT_STATUS_NAMES[c] for c in codes] + ["uncertain"])}


def bisect_status_name(code: int) -> str:
    """'ok', 'above_r_max', ... with '+uncertain' when the flag bit is set."""
    code = int(code)
    base = BISECT_STATUS_NAMES.get(code & ~BISECT_UNCERTAIN, f"code{code & ~BISECT_UNCERTAIN}")
    return base + ("+uncertain" if code & BISECT_UNCERTAIN else "")


class Bisection(tuple):
    """(r_c, lo, hi, status) - unpacks as a 4-tuple; also ``.n_eval`` (classify calls that
    used each element), ``.n_uncertain`` (uncertain results counted as failing), ``.n_rounds``
    (classify calls in all) and ``.uncertain`` (bool, the flag)."""

    def __new__(cls, r_c, lo, hi, status, n_eval, n_uncertain, n_rounds):
        self = super().__new__(cls, (r_c, lo, hi, status))
        self.n_eval, self.n_uncertain, self.n_rounds = n_eval, n_uncertain, n_rounds
        return self

    r_c = property(lambda self: self[0])
    lo = property(lambda self: self[1])
    hi = property(lambda self: self[2])
    status = property(lambda self: self[3])

    @property
    def uncertain(self):
        return (self[3] & BISECT_UNCERTAIN) != 0

    @property
    def code(self):
        return self[3] & ~BISECT_UNCERTAIN


_MODE_HI, _MODE_LO, _MODE_BIS, _MODE_DONE = 0, 1, 2, 3


def bisect_radius(classify: Callable, r_lo, r_hi, rtol: float = DEFAULT_RTOL,
                  max_iter: int = 30, *, r_min=None, r_max=None, grow: float = 2.0,
                  on_round: Optional[Callable] = None) -> Bisection:
    """Vectorised geometric bisection of the critical radius of B independent elements.

    classify(radii (B,) float64) -> converged (B,) bool, or a pair (converged, uncertain) of
      bool arrays. It is always called with all B radii; elements that are finished (or whose
      radius does not change) are passed the radius they were last evaluated at, so a caching
      classifier (as :func:`critical_radius_sweep`'s) can skip them. An *uncertain* result
      (neither converged nor decidedly failing) is treated as failing - so r_c is never
      over-estimated by a run that could not be decided - and flags the element
      (``status | BISECT_UNCERTAIN``).
    r_lo, r_hi: (B,) or scalars, 0 < r_lo < r_hi: the initial bracket (a guess: both ends are
      checked). r_min (default r_lo / 1024) <= r_lo and r_max (default r_hi * 1024) >= r_hi:
      the search limits.
    Procedure per element: test hi; while it converges, lo <- hi and hi <- min(grow hi, r_max)
      (converging at r_max: 'above_r_max', r_c = r_max, hi = inf). Once hi fails, test lo;
      while it fails, hi <- lo and lo <- max(lo / grow, r_min) (failing at r_min: 'below_r_min',
      r_c = 0, lo = 0). Then bisect at the geometric midpoint sqrt(lo hi) until
      hi / lo - 1 <= rtol ('ok'), or ``max_iter`` bisection steps ('max_iter'); r_c =
      sqrt(lo hi), so |r_c / r_true - 1| <= sqrt(1 + rtol) - 1 for a monotone element whose
      true critical radius r_true lies in [lo, hi].
    on_round(k, mode, radii): optional progress callback before each classify call.
    Returns :class:`Bisection` (r_c, lo, hi, status int8) with extra per-element counters.
    """
    lo = np.array(r_lo, dtype=np.float64, ndmin=1)
    hi = np.array(r_hi, dtype=np.float64, ndmin=1)
    lo, hi = np.broadcast_arrays(lo, hi)
    lo, hi = lo.astype(np.float64).copy(), hi.astype(np.float64).copy()
    B = lo.shape[0]
    if lo.ndim != 1:
        raise ValueError(f"r_lo/r_hi must be scalars or 1-D, got shape {lo.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo > 0)
            and np.all(hi > lo)):
        raise ValueError("need finite 0 < r_lo < r_hi for every element")
    if not (rtol > 0 and math.isfinite(rtol)):
        raise ValueError(f"rtol must be > 0, got {rtol}")
    if not grow > 1:
        raise ValueError(f"grow must be > 1, got {grow}")
    rmin = np.broadcast_to(np.asarray(lo / 1024.0 if r_min is None else r_min, np.float64),
                           (B,)).copy()
    rmax = np.broadcast_to(np.asarray(hi * 1024.0 if r_max is None else r_max, np.float64),
                           (B,)).copy()
    if np.any(~(rmin > 0)) or np.any(rmin > lo) or np.any(~(rmax < np.inf)) or np.any(rmax < hi):
        raise ValueError("need 0 < r_min <= r_lo and r_hi <= r_max < inf")
    if int(max_iter) < 0:
        raise ValueError("max_iter must be >= 0")

    mode = np.full(B, _MODE_HI, np.int8)
    code = np.full(B, BISECT_OK, np.int8)
    flag = np.zeros(B, bool)
    n_eval = np.zeros(B, np.int32)
    n_unc = np.zeros(B, np.int32)
    n_bis = np.zeros(B, np.int32)
    lo_ok = np.zeros(B, bool)  # lo has been seen to converge
    last_r = hi.copy()
    r_c = np.full(B, np.nan)

    def finish_if_tight(sel):
        tight = sel & (mode == _MODE_BIS) & (hi / lo - 1.0 <= rtol)
        mode[tight] = _MODE_DONE
        code[tight] = BISECT_OK
        over = sel & (mode == _MODE_BIS) & (n_bis >= int(max_iter))
        mode[over] = _MODE_DONE
        code[over] = BISECT_MAX_ITER

    rounds = 0
    while np.any(mode != _MODE_DONE):
        mid = np.sqrt(lo * hi)
        r = np.where(mode == _MODE_HI, hi, np.where(mode == _MODE_LO, lo,
                                                    np.where(mode == _MODE_BIS, mid, last_r)))
        active = mode != _MODE_DONE
        if on_round is not None:
            on_round(rounds, mode.copy(), r.copy())
        res = classify(r.copy())
        rounds += 1
        if isinstance(res, tuple):
            conv, unc = res
            conv = np.asarray(conv, bool).reshape(B)
            unc = np.asarray(unc, bool).reshape(B) & ~conv
        else:
            conv = np.asarray(res, bool).reshape(B)
            unc = np.zeros(B, bool)
        last_r = np.where(active, r, last_r)
        n_eval += active
        fail = active & ~conv
        counted_unc = fail & unc
        n_unc += counted_unc
        flag |= counted_unc

        # testing hi
        m = active & (mode == _MODE_HI)
        up = m & conv
        lo[up] = hi[up]
        lo_ok |= up
        at_cap = up & (hi >= rmax)
        mode[at_cap] = _MODE_DONE
        code[at_cap] = BISECT_ABOVE_R_MAX
        go = up & ~at_cap
        hi[go] = np.minimum(hi[go] * grow, rmax[go])
        # hi failed: a failing bound; bisect if lo is known to converge (after expanding), else
        # test lo (it is the caller's guess)
        hf = m & ~conv
        mode[hf & lo_ok] = _MODE_BIS
        mode[hf & ~lo_ok] = _MODE_LO

        # testing lo
        m = active & (mode == _MODE_LO) & ~hf
        ok = m & conv
        lo_ok |= ok
        mode[ok] = _MODE_BIS
        down = m & ~conv
        hi[down] = lo[down]
        at_floor = down & (lo <= rmin)
        mode[at_floor] = _MODE_DONE
        code[at_floor] = BISECT_BELOW_R_MIN
        go = down & ~at_floor
        lo[go] = np.maximum(lo[go] / grow, rmin[go])

        # bisection step
        m = active & (mode == _MODE_BIS) & ~hf & ~ok
        lo[m & conv] = mid[m & conv]
        hi[m & ~conv] = mid[m & ~conv]
        n_bis += m
        finish_if_tight(active)

    ok = (code == BISECT_OK) | (code == BISECT_MAX_ITER)
    r_c[ok] = np.sqrt(lo[ok] * hi[ok])
    above = code == BISECT_ABOVE_R_MAX
    r_c[above] = rmax[above]
    hi[above] = np.inf
    below = code == BISECT_BELOW_R_MIN
    r_c[below] = 0.0
    lo[below] = 0.0
    status = (code | np.where(flag, BISECT_UNCERTAIN, 0)).astype(np.int8)
    return Bisection(r_c, lo, hi, status, n_eval, n_unc, rounds)


# ---------------------------------------------------------------------------- the closed loop

def classify_status(status) -> tuple:
    """(converged, uncertain) from run status codes (after rule v2): CONVERGED converges;
    DIVERGED and BOUNDED fail; anything else (UNDECIDED, INTEGRATOR_UNSTABLE, UNDER_RESOLVED,
    singular or non-finite input, NOT_RUN) is uncertain."""
    from ..codes import Status
    s = np.asarray(status).astype(np.int64)
    conv = s == Status.CONVERGED
    decided_fail = (s == Status.DIVERGED) | (s == Status.BOUNDED)
    return conv, ~conv & ~decided_fail


def make_radius_program(built, pattern, paths, ic_spec, root_key, rho_fric: float,
                        chunk_size: int, devices=None):
    """Like :func:`jaxsync.sweep.engine.make_chunk_program`, but the radius is a per-element
    input: the element takes (vals (n_axes + 1,) = swept values then the radius, direction
    index d, substeps). The IC is ``sample_ic`` of the sweep's family with radii = (1.0,)
    (direction d, unit radius) times the radius. Returns an engine ``ChunkProgram`` whose
    outputs include status, peak_s_c, rho, s_c0, ..., radius (so ``engine.compute_chunk``,
    and its rule-v2 confirmation, apply unchanged)."""
    from . import spec as S
    from .engine import element_consts, element_gains, program_from_setup

    dtype = built.dtype
    p, n = built.p, built.n
    unit = dataclasses.replace(ic_spec, radii=(1.0,))
    n_axes = len(paths)
    consts = element_consts(built, pattern, root_key, rho_fric)

    def setup(vals_r, d, k):
        vals, radius = vals_r[:n_axes], vals_r[n_axes]
        gains = element_gains(k["base"], k["pattern"], dict(zip(paths, vals)))
        xi1, _ = S.sample_ic(unit, k["key"], d, p, n, dtype)  # c = d: radius index 0
        # realistic family: only the (e, e_dot) blocks are used by state_from_xi, and with
        # q_dot_d0 = 0 (sample_ic's default) z = e_dot scales with them: scaling xi is exact.
        return gains, xi1 * radius, radius

    return program_from_setup(setup, built, ic_spec.family, consts, max(1, chunk_size), devices)


@dataclass
class RadiusResult:
    """What :func:`critical_radius_sweep` returns. Gain-shaped arrays have the sweep's grid
    shape without the IC dim (axis lengths, or (n_points,) for zip; () with no axes)."""

    path: Path
    ds: Any                      # the xarray Dataset written to radius.nc
    r_c: np.ndarray              # (gain shape..., n_directions)
    r_c_min: np.ndarray          # (gain shape...)
    quantiles: dict              # {q: (gain shape...)} for q in QUANTILES
    bisect_status: np.ndarray    # (gain shape..., n_directions) int8
    elapsed_s: float = 0.0
    n_simulations: int = 0
    n_rounds: int = 0
    extra: dict = field(default_factory=dict)

    def table(self) -> str:
        """Plain-text table: one line per gain point."""
        ds = self.ds
        gdims = [d for d in ds["critical_radius"].dims if d != "direction"]
        qs = sorted(self.quantiles)
        cols = [(name, gdims.index(c.dims[0])) for name, c in ds.coords.items()
                if len(c.dims) == 1 and c.dims[0] in gdims and "path" in c.attrs]
        head = "".join(f"{name:>12}" for name, _ in cols) + f"{'r_c min':>10}" + "".join(
            f"{'q' + format(100 * q, 'g'):>9}" for q in qs) + f"{'>r_max':>7}{'<r_min':>7}{'flag':>6}"
        lines = [head]
        shape = self.r_c_min.shape
        for idx in np.ndindex(*shape):
            coords = "".join(f"{float(ds[name].values[idx[k]]):>12.4g}" for name, k in cols)
            st = self.bisect_status[idx]
            code, unc = st & ~BISECT_UNCERTAIN, (st & BISECT_UNCERTAIN) != 0
            lines.append(coords + f"{self.r_c_min[idx]:>10.4g}" + "".join(
                f"{self.quantiles[q][idx]:>9.4g}" for q in qs)
                + f"{int(np.sum(code == BISECT_ABOVE_R_MAX)):>7}"
                + f"{int(np.sum(code == BISECT_BELOW_R_MIN)):>7}{int(np.sum(unc)):>6}")
        return "\n".join(lines)


def _initial_bracket(cfg, r_min, r_max):
    radii = sorted(float(r) for r in cfg.initial.radii)
    lo = radii[0]
    hi = radii[-1] if len(radii) > 1 and radii[-1] > lo else 2.0 * lo
    lo = min(max(lo, r_min), r_max / 2.0)
    hi = max(min(hi, r_max), lo * (1.0 + 1e-9))
    if hi <= lo:
        hi = min(2.0 * lo, r_max)
    return lo, hi


def _radius_options(cfg, r_min, r_max, rtol, max_iter):
    """Explicit arguments win; else a ``radius:`` section of the sweep (if the schema has one:
    ``cfg.radius`` with r_min / r_max / rtol / max_iter); else the module defaults."""
    sec = getattr(cfg, "radius", None)

    def pick(v, name, default):
        if v is not None:
            return v
        got = getattr(sec, name, None) if sec is not None else None
        if got is None and isinstance(sec, dict):
            got = sec.get(name)
        return default if got is None else got

    return (float(pick(r_min, "r_min", DEFAULT_R_MIN)), float(pick(r_max, "r_max", DEFAULT_R_MAX)),
            float(pick(rtol, "rtol", DEFAULT_RTOL)), int(pick(max_iter, "max_iter", 30)))


def critical_radius_sweep(cfg, out_dir, *, r_min: Optional[float] = None,
                          r_max: Optional[float] = None, rtol: Optional[float] = None,
                          max_iter: Optional[int] = None, chunk_size: Optional[int] = None,
                          r_bracket: Optional[tuple] = None, devices=None, argv: Sequence = (),
                          stream=None, quantiles: Sequence[float] = QUANTILES) -> RadiusResult:
    """Bisect the critical radius of every (gain point, direction) of sweep ``cfg`` and write
    ``out_dir/radius.nc`` (layout: module docstring). Returns a :class:`RadiusResult`.

    cfg: a :class:`jaxsync.sweep.spec.SweepConfig`. Its axes give the gain points (grid or
      zip, any sweepable path incl. gains.scale), ``initial.family``/``count``/``seed``/
      ``scale`` the directions. ``initial.radii`` only give the initial bracket: [min, max]
      of the radii (one radius r: [r, 2r]); ``r_bracket=(lo, hi)`` overrides it.
    r_min, r_max: search limits (defaults: a ``radius:`` section of the sweep if the schema has
      one, else 1e-3 and 64); rtol: relative bracket width (default 0.03); max_iter: bisection
      steps per element (default 30). chunk_size: elements per compiled call (default
      min(engine.chunk_size, elements), rounded up to the device count; not result-affecting).
    Cost: every round of the bisection is one batched call over the elements still active
      (each element is simulated at most once per radius); ~log2(r_max / r_hi) expansion
      rounds, plus ~log2(log(grow) / log(1 + rtol)) + 2 rounds (7 for rtol 0.03), plus rule-v2
      confirmations of blow-ups at finer steps.
    """
    import jax
    import xarray as xr

    from . import spec as S
    from .engine import (build_base, compute_chunk, ic_vectors, padded_batch,
                         per_gain_theorem3, provenance, rows_per_block, sweep_inputs)
    from .store.cf import axis_attrs, cf_attrs

    stream = stream or sys.stderr
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    r_min, r_max, rtol, max_iter = _radius_options(cfg, r_min, r_max, rtol, max_iter)
    if not (0 < r_min < r_max < math.inf) or not (0 < rtol < 1) or max_iter < 1:
        from ..config import ConfigError
        raise ConfigError(f"radius options: need 0 < r_min < r_max < inf, 0 < rtol < 1 and "
                          f"max_iter >= 1, got r_min={r_min:g}, r_max={r_max:g}, rtol={rtol:g}, "
                          f"max_iter={max_iter}")
    lo0, hi0 = (tuple(float(v) for v in r_bracket) if r_bracket is not None
                else _initial_bracket(cfg, r_min, r_max))
    lo0, hi0 = max(lo0, r_min), min(hi0, r_max)

    built = build_base(cfg)
    paths, pattern, root_key, rho_fric, substeps = sweep_inputs(cfg, built)
    ic_spec = cfg.initial
    nG, nD = S.n_gain_points(cfg), int(ic_spec.count)
    E = nG * nD
    vals = S.gain_values(cfg, np.arange(nG))
    V = (np.stack([vals[p] for p in paths], axis=-1) if paths else np.zeros((nG, 0)))
    V_el = np.repeat(V, nD, axis=0)                       # element e = a * nD + d
    d_el = np.tile(np.arange(nD, dtype=np.int32), nG)
    nd = len(devices) if devices is not None else len(jax.local_devices())
    want = chunk_size or cfg.engine.chunk_size
    C0 = int(min(want, int(math.ceil(E / nd) * nd)))
    prog = make_radius_program(built, pattern, paths, ic_spec, root_key, rho_fric, C0, devices)
    C = prog.chunk_size
    print(f"jaxsync radius {cfg.name}: {nG} gain point(s) x {nD} directions, family "
          f"{ic_spec.family}, bracket [{lo0:g}, {hi0:g}], limits [{r_min:g}, {r_max:g}], "
          f"rtol {rtol:g}; {prog.n_devices} device(s), chunk {C}, dt {built.dt:g} s x "
          f"{substeps} substeps, T {cfg.base.simulation.T:g} s", file=stream, flush=True)

    # the last rounds have few active elements: a second, small program (compiled on first
    # use) avoids simulating a whole padded chunk for them
    programs = {C: prog}
    C_small = padded_batch(max(1, C // 8), prog.n_devices, rows_per_block(built.dtype))

    def program_for(rows):
        if rows > C_small or C_small >= C:
            return prog
        if C_small not in programs:
            programs[C_small] = make_radius_program(built, pattern, paths, ic_spec, root_key,
                                                    rho_fric, C_small, devices)
        return programs[C_small]

    # per element: every (radius -> status) simulated so far (the classifier's cache)
    history: list = [dict() for _ in range(E)]
    counters = dict(sims=0, confirmed=0)

    def classify(radii):
        status = np.empty(E, np.int64)
        todo = []
        for e in range(E):
            s = history[e].get(float(radii[e]))
            if s is None:
                todo.append(e)
            else:
                status[e] = s
        todo = np.asarray(todo, np.int64)
        for start in range(0, todo.size, C):
            sel = todo[start:start + C]
            Vr = np.concatenate([V_el[sel], radii[sel, None]], axis=1)
            out = compute_chunk(program_for(sel.size), Vr, d_el[sel], substeps, built.dt,
                                built.dtype)
            status[sel] = out["status"]
            counters["sims"] += sel.size
            counters["confirmed"] += int(np.sum(out["confirmed"]))
            for k, e in enumerate(sel):
                history[e][float(radii[e])] = int(out["status"][k])
        return classify_status(status)

    def on_round(k, mode, radii):
        act = int(np.sum(mode != _MODE_DONE))
        print(f"jaxsync radius: round {k + 1}: {act}/{E} elements active (testing hi "
              f"{int(np.sum(mode == _MODE_HI))}, lo {int(np.sum(mode == _MODE_LO))}, bisect "
              f"{int(np.sum(mode == _MODE_BIS))}), {counters['sims']} simulations so far, "
              f"{time.perf_counter() - t0:.0f} s", file=stream, flush=True)

    res = bisect_radius(classify, np.full(E, lo0), np.full(E, hi0), rtol, max_iter,
                        r_min=r_min, r_max=r_max, on_round=on_round)
    r_c, lo, hi, bst = res
    st_lo = np.array([history[e].get(float(lo[e]), _NO_STATUS) for e in range(E)], np.int16)
    st_hi = np.array([history[e].get(float(hi[e]), _NO_STATUS) for e in range(E)], np.int16)
    elapsed = time.perf_counter() - t0

    # ---- assemble radius.nc
    gshape = tuple(S.grid_shape(cfg)[:-1]) if cfg.axes else ()
    gdims = ([a.name for a in cfg.axes] if cfg.combine == "grid" else ["point"]) if cfg.axes else []
    shp = gshape + (nD,)
    dims = tuple(gdims) + ("direction",)
    R = r_c.reshape(shp)
    with np.errstate(invalid="ignore"):
        rmin_d = np.min(R, axis=-1)
        qv = {float(q): np.quantile(R, q, axis=-1) for q in quantiles}
    code = (bst & ~BISECT_UNCERTAIN).reshape(shp)
    unc = ((bst & BISECT_UNCERTAIN) != 0).reshape(shp)
    margin, binding, mu1s, mu1_label, _ = per_gain_theorem3(cfg, built, pattern)
    coords = {}
    for ax in cfg.axes:
        cd = ax.name if cfg.combine == "grid" else "point"
        coords[ax.name] = (cd, np.asarray(ax.values, np.float64), axis_attrs(ax.path, ax.spacing))
    coords["direction"] = ("direction", np.arange(nD, dtype=np.int32), cf_attrs("direction"))
    coords["quantile"] = ("quantile", np.asarray([float(q) for q in quantiles]),
                          cf_attrs("quantile"))
    coords["robot"] = ("robot", np.arange(built.p, dtype=np.int32), cf_attrs("robot"))
    coords["joint"] = ("joint", np.arange(built.n, dtype=np.int32), cf_attrs("joint"))
    gd = tuple(gdims)

    def var(name, vdims, values, dtype=None, **extra):
        values = np.asarray(values) if dtype is None else np.asarray(values).astype(dtype)
        at = cf_attrs(name)
        at.update(extra)
        for k in ("flag_values", "flag_masks"):
            if k in at:
                at[k] = np.asarray(at[k]).astype(values.dtype)
        return (vdims, values, at)

    data = {
        "critical_radius": var("critical_radius", dims, R),
        "r_lo": var("r_lo", dims, lo.reshape(shp)),
        "r_hi": var("r_hi", dims, hi.reshape(shp)),
        "bisect_status": var("bisect_status", dims, bst.reshape(shp), np.int8,
                             **bisect_flag_attrs()),
        "n_runs": var("n_runs", dims, res.n_eval.reshape(shp), np.int16),
        "n_uncertain": var("n_uncertain", dims, res.n_uncertain.reshape(shp), np.int16),
        "status_at_lo": var("status_at_lo", dims, st_lo.reshape(shp), np.int16,
                            comment="not_run (255): no run at that radius"),
        "status_at_hi": var("status_at_hi", dims, st_hi.reshape(shp), np.int16,
                            comment="not_run (255): no run at that radius"),
        "critical_radius_min": var("critical_radius_min", gd, rmin_d),
        "critical_radius_quantile": var("critical_radius_quantile", ("quantile",) + gd,
                                        np.stack([qv[float(q)] for q in quantiles])),
        "n_censored_above": var("n_censored_above", gd,
                                np.sum(code == BISECT_ABOVE_R_MAX, -1), np.int16),
        "n_censored_below": var("n_censored_below", gd,
                                np.sum(code == BISECT_BELOW_R_MIN, -1), np.int16),
        "n_flagged": var("n_flagged", gd, np.sum(unc, -1), np.int16),
        "thm3_margin": var("thm3_margin", gd, np.asarray(margin, np.float64).reshape(gshape)),
        "thm3_binding": var("thm3_binding", gd, np.asarray(binding).reshape(gshape), np.int8),
        "outside_thm3": var("outside_thm3", gd, (np.asarray(margin) <= 0).reshape(gshape),
                            np.int8),
    }
    # the unit-radius direction of every direction index (the IC at radius r is r times it;
    # the same directions as results.nc's ICs of radius index 0 scaled to radius 1)
    unit_spec = dataclasses.replace(ic_spec, radii=(1.0,), count=nD)
    unit_cfg = dataclasses.replace(cfg, initial=unit_spec)
    for name, v in ic_vectors(unit_cfg, built).items():
        at = cf_attrs(name)
        at["long_name"] += " of the unit-radius direction"
        data[name] = (("direction", "robot", "joint"), v, at)
    g = cfg.base.gains
    prov = provenance(S.sweep_fingerprint(cfg), argv, ic_spec.seed, cfg.base.simulation.precision)
    if cfg.thm3.eta0 is not None:
        extra_attrs = {"thm3_eta0": float(cfg.thm3.eta0)}
    else:
        extra_attrs = {}
    attrs = dict(
        Conventions="CF-1.8",
        title=("empirical critical radius per direction (steps 5-6 of "
               "docs/sweeps.md#an-honest-procedure-for-empirical-regions; not certified)"),
        note=("r_c from geometric bisection per direction; uncertain runs (UNDECIDED, "
              "INTEGRATOR_UNSTABLE, UNDER_RESOLVED, bad input) count as failing and are "
              "flagged (bisect_status + 16); without torque/velocity saturation large radii are "
              "physically meaningless (docs/sweeps.md#things-that-go-wrong, item 22)"),
        rtol=float(rtol), r_min=float(r_min), r_max=float(r_max), max_iter=int(max_iter),
        grow=2.0, r_bracket=np.asarray([lo0, hi0], np.float64), family=ic_spec.family,
        ic_family=ic_spec.family, n_directions=nD, seed=int(ic_spec.seed),
        sweep_id=S.sweep_fingerprint(cfg), config_yaml=S.dump_sweep_yaml(cfg),
        config=json.dumps(S.config_dict(cfg), sort_keys=True),
        bisect_status_names=json.dumps({**BISECT_STATUS_NAMES, BISECT_UNCERTAIN: "uncertain (flag)"}),
        horizon=float(cfg.base.simulation.T), dt=float(built.dt), substeps=int(substeps),
        n_rounds=int(res.n_rounds), n_simulations=int(counters["sims"]),
        n_confirmed=int(counters["confirmed"]), elapsed_s=float(elapsed),
        thm3_variant=cfg.thm3.variant, thm3_eta0_optimised=int(cfg.thm3.eta0 is None),
        thm3_mu1_star=float(mu1s), thm3_mu1_label=mu1_label,
        base_gains=json.dumps(dict(K_p=g.K_p, K_d=g.K_d, mu1=g.mu1, mu2=g.mu2,
                                   coupling=g.coupling, topology=cfg.base.coupling.topology)),
        provenance=json.dumps(prov, sort_keys=True, default=str),
        **extra_attrs,
    )
    ds = xr.Dataset({k: xr.Variable(*v) for k, v in data.items()},
                    coords={k: xr.Variable(*v) for k, v in coords.items()}, attrs=attrs)
    path = out_dir / "radius.nc"
    atomic_write(path, ds.to_netcdf(None, engine="scipy", format="NETCDF3_64BIT"))
    result = RadiusResult(path=path, ds=ds, r_c=R, r_c_min=rmin_d, quantiles=qv,
                          bisect_status=bst.reshape(shp), elapsed_s=elapsed,
                          n_simulations=int(counters["sims"]), n_rounds=int(res.n_rounds),
                          extra=dict(substeps=substeps, chunk_size=C, thm3_margin=margin))
    print(f"jaxsync radius: {counters['sims']} simulations in {res.n_rounds} rounds "
          f"({counters['confirmed']} confirmed at finer steps), {elapsed:.1f} s; wrote {path}",
          file=stream, flush=True)
    return result


# ---------------------------------------------------------------------------- study + figures

def _thm3_scale(scales, margin):
    """Smallest scale from which Theorem 3's margin stays positive (None if never)."""
    s, m = np.asarray(scales, float), np.asarray(margin, float)
    order = np.argsort(s)
    s, m = s[order], m[order]
    ok = np.isfinite(m) & (m > 0)
    if not ok.any() or not ok[-1]:
        return None
    k = len(ok) - 1
    while k > 0 and ok[k - 1]:
        k -= 1
    return float(s[k])


def _power_slope(s, r):
    s, r = np.asarray(s, float), np.asarray(r, float)
    ok = np.isfinite(r) & (r > 0) & (s > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(s[ok]), np.log(r[ok]), 1)[0])


def draw_figures(result: RadiusResult, out_dir, cfg=None) -> list:
    """Figures from a :class:`RadiusResult` into ``out_dir/figures``: the r_c-vs-scale plot
    when the sweep has a single ``scale`` axis (gains.scale), else a heatmap of min_d r_c for
    two grid axes. Returns the written paths."""
    from .. import plots
    ds = result.ds
    fig_dir = Path(out_dir) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    gdims = [d for d in ds["critical_radius"].dims if d != "direction"]
    paths = []
    scale_coord = None
    if len(gdims) == 1:  # grid: the dim's own coord; zip: any coord on the point dim
        for name, c in ds.coords.items():
            if c.dims == (gdims[0],) and str(c.attrs.get("path", "")) == "gains.scale":
                scale_coord = name
    if scale_coord is not None:
        s = np.asarray(ds[scale_coord].values, float)
        q = {float(k): result.quantiles[k] for k in result.quantiles}
        code = np.asarray(ds["bisect_status"].values) & ~BISECT_UNCERTAIN
        clean = ~np.any(code == BISECT_ABOVE_R_MAX, axis=-1)  # min not censored at r_max
        slope = _power_slope(s[clean], np.asarray(result.r_c_min)[clean])
        bg = json.loads(ds.attrs["base_gains"])
        kd = bg["K_d"][0] if isinstance(bg["K_d"], list) else bg["K_d"]
        sub = (f"{ds.sizes['direction']} directions ('{ds.attrs['family']}'), T = "
               f"{ds.attrs['horizon']:g} s, rtol {ds.attrs['rtol']:g}; at scale 1: K_d = "
               f"{kd:g}, μ1 = {bg['mu1']:g}, μ2 = {bg['mu2']:g}; uncertain runs count as "
               f"failing ({int(np.sum(ds['n_flagged'].values))} of "
               f"{ds['critical_radius'].size} elements flagged)"
               + (f"; slope of uncensored min r_c: {slope:.2f}" if slope is not None else ""))
        margin = np.asarray(ds["thm3_margin"].values, float)
        holds = [f"{v:g}" for v, m in zip(s, margin) if np.isfinite(m) and m > 0]
        sub += (f"; Theorem 3 ({ds.attrs['thm3_variant']}) holds at scale "
                + (", ".join(holds) if holds else "none"))
        pr = plots.radius_scaling_plot(s, result.r_c_min, q, fig_dir / "radius_scaling",
                                       subtitle=sub, r_max=float(ds.attrs["r_max"]),
                                       thm3_scale=_thm3_scale(s, ds["thm3_margin"].values))
        paths.extend(pr.paths)
    elif len(gdims) >= 2 and "point" not in gdims:
        x, y = gdims[0], gdims[1]
        sel = {d: float(ds[d].values[0]) for d in gdims[2:]} or None
        pr = plots.heatmap(ds, fig_dir / f"heatmap_critical_radius_{x}_{y}", x, y,
                           color="critical_radius", select=sel)
        paths.extend(pr.paths)
    return [Path(p) for p in paths]


def run_radius(cfg, out_dir, *, r_min: Optional[float] = None, r_max: Optional[float] = None,
               rtol: Optional[float] = None, max_iter: Optional[int] = None,
               chunk_size: Optional[int] = None, plot: bool = True, argv: Sequence = (),
               devices=None, stream=None) -> int:
    """CLI entry point (``jaxsync radius SWEEP -o OUT``): :func:`critical_radius_sweep`, the
    table on ``stream``, the figures into ``out_dir/figures`` (unless ``plot`` is False).
    Returns the exit code (0). Bad options raise ConfigError (exit 2). jax must already be
    set up (x64, CPU device count: :func:`jaxsync.runtime.setup_jax` /
    :func:`~jaxsync.runtime.default_xla_flags`).
    Not resumable: an interrupted study writes nothing (radius.nc is replaced atomically)."""
    stream = stream or sys.stderr
    res = critical_radius_sweep(cfg, out_dir, r_min=r_min, r_max=r_max, rtol=rtol,
                                max_iter=max_iter, chunk_size=chunk_size, argv=argv,
                                devices=devices, stream=stream)
    print(res.table(), file=stream, flush=True)
    print(TABLE_LEGEND, file=stream, flush=True)
    if plot:
        for pth in draw_figures(res, out_dir, cfg):
            print(f"jaxsync radius: figure {pth}", file=stream, flush=True)
    return 0
