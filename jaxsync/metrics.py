"""Online metrics of one closed-loop run (no stored trajectories) and the per-run status code.

The accumulator lives in the scan carry and is updated once per output step dt. Its memory is
O(1) in the horizon, so sweeps keep O(chunk) memory.

Classification follows THEORY §8 (3) and RELIABILITY §3:
  CONVERGED     finite, sup ||s_c|| <= GROWTH_CAP max(1, ||s_c(0)||) and ||s_c|| <= tol_abs +
                tol_rel ||s_c(0)|| over the final window;
  BOUNDED       finite and not converged, and the tail is not decaying;
  UNDECIDED     finite, not converged, but the tail is still decaying (a longer horizon would
                decide) or the finer-step confirmations disagree (rule v2 'mixed');
  DIVERGED      a blow-up (non-finite, or |state| > cap, or excess growth) confirmed at finer steps;
  INTEGRATOR_UNSTABLE  a blow-up that disappears at both finer confirmation steps;
  UNDER_RESOLVED       bounded but outside RK4's accuracy regime and the metrics change > 1 %
                       at finer steps;
  SINGULAR_INERTIA, SINGULAR_COUPLING, NONFINITE_INPUT: bad data, contained.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .codes import Status

__all__ = ["Status", "Thresholds", "Acc", "observe", "acc_init", "acc_update", "finalize",
           "envelope_bins", "N_ENV", "GROWTH_CAP", "pair_indices"]


#: sup ||s_c|| above GROWTH_CAP * max(1, ||s_c(0)||) is treated like a blow-up (THEORY §8 (i)).
GROWTH_CAP = 1e3
#: number of time bins of the log-envelope used for the decay-rate fit.
N_ENV = 64
#: a decay-rate fit needs R^2 above this to be reported (THEORY §8 (4)).
R2_MIN = 0.95


class Thresholds(NamedTuple):
    """Traced verdict parameters (floats): convergence tolerance and blow-up cap."""

    tol_abs: Any
    tol_rel: Any
    window: Any
    cap: Any


def pair_indices(p: int):
    return [(i, j) for i in range(p) for j in range(i + 1, p)]


def observe(uc, t, Y, tau, ops=None):
    """Instantaneous error measures at time t (Y, tau: the kernel's p x n lists, uc its
    Context), written once in array notation for either backend (jaxsync/backend.py; default
    the component kernel). Returns a dict of arrays: SQUARED norms e2 (p,) ||q_i - q_d||^2,
    e_pair2 (P,) ||q_i - q_j||^2 for i < j, q_tilde2 (p,), z2 (p,) observer errors; tau (p,)
    max_k |tau_ik|; s_c () ||[s_dot; w; s; q_tilde]|| (34) with w = z - mu1 q_tilde (the
    velocity error of the observer written in the s_c coordinates, docs/equations.md),
    s = M_c e and s_dot = M_c e_dot.

    Peaks are kept of the squares and the square root taken once at the end: sqrt is monotone
    and correctly rounded, so sqrt(max a^2) = max sqrt(a^2) exactly, and the per-step cost is
    one sqrt (for s_c, compared against the tolerance every step)."""
    from .backend import COMPONENT
    ops = COMPONENT if ops is None else ops
    q, q_dot, q_hat, v_hat = ops.state_in(Y)
    p = q.shape[0]
    q_d, q_dot_d, _ = ops.desired(uc.trajectory, t)
    K = _CouplingView(ops, uc)
    e = q - q_d
    e_dot = q_dot - q_dot_d
    q_tilde = q - q_hat
    z = q_dot - v_hat
    s = e + ops.cdiff(K, e)
    s_dot = e_dot + ops.cdiff(K, e_dot)
    w = z - ops.view(uc.mu1) * q_tilde
    rows = ops.stack_rows
    return dict(e2=rows(ops.sumsq_rows(e)),
                e_pair2=rows(ops.sumsq_rows(ops.rows(q, pair_indices(p)))),
                q_tilde2=rows(ops.sumsq_rows(q_tilde)), z2=rows(ops.sumsq_rows(z)),
                tau=rows(ops.absmax_rows(ops.tile(tau))),
                s_c=ops.sqrt(ops.sumsq_blocks(s_dot, w, s, q_tilde)))


class _CouplingView:
    """The coupling gains of a Context as backend values (what ops.cdiff reads)."""

    def __init__(self, ops, uc):
        self.K, self.Kbar = ops.view(uc.K), ops.view(uc.Kbar)


class Acc(NamedTuple):
    """Running accumulator (scan carry). The envelope of ||s_c|| per time bin is kept by the
    time loop of simulate.py (a running bin maximum, written once per bin)."""

    peak: dict          # running max of each observation
    final: dict         # last observation
    ise: Any            # integral of sum_i ||e_ii||^2 dt [rad^2 s]
    s_c0: Any           # ||s_c(0)||
    last_above: Any     # last time ||s_c|| > tol_abs + tol_rel ||s_c(0)|| [s]
    window_max: Any     # max ||s_c|| on the final window [T - window, T]
    alive: Any          # bool: no blow-up so far
    t_fail: Any         # time of the blow-up (inf if none)
    fail_var: Any       # first bad state block: 0 q, 1 q_dot, 2 q_hat, 3 v_hat (-1 none)
    inertia_ok: Any     # bool: M(q) numerically SPD at every step


def acc_init(obs0, dtype):
    z = jnp.zeros((), dtype)
    return Acc(peak=obs0, final=obs0, ise=z, s_c0=obs0["s_c"], last_above=z,
               window_max=jnp.zeros((), dtype), alive=jnp.array(True),
               t_fail=jnp.array(jnp.inf, dtype), fail_var=jnp.array(-1, jnp.int32),
               inertia_ok=jnp.array(True))


def acc_update(acc: Acc, obs, t, dt, T, thr: Thresholds, alive, t_fail, fail_var, M_ok):
    tol = thr.tol_abs + thr.tol_rel * acc.s_c0
    s_c = obs["s_c"]
    in_window = t >= T - thr.window - 0.5 * dt
    return Acc(
        peak=jax.tree_util.tree_map(jnp.maximum, acc.peak, obs),
        final=obs,
        ise=acc.ise + dt * jnp.sum(obs["e2"]),
        s_c0=acc.s_c0,
        last_above=jnp.where(s_c > tol, t, acc.last_above),
        window_max=jnp.where(in_window, jnp.maximum(acc.window_max, s_c), acc.window_max),
        alive=alive, t_fail=t_fail, fail_var=fail_var,
        inertia_ok=acc.inertia_ok & M_ok,
    )


def envelope_bins(n_steps: int):
    """Time bins of the ||s_c|| envelope: step m = 1..n_steps (end time m dt) goes to bin
    min(N_ENV - 1, (N_ENV m) // n_steps); the initial value s_c(0) to bin 0. Returns numpy
    (lo, hi) of shape (N_ENV,): bin b holds steps lo[b] <= m < hi[b] (empty when n_steps <
    N_ENV for some b)."""
    m = np.arange(1, n_steps + 1)
    b = np.minimum(N_ENV - 1, (N_ENV * m) // n_steps)
    lo = np.searchsorted(b, np.arange(N_ENV), side="left") + 1
    hi = np.searchsorted(b, np.arange(N_ENV), side="right") + 1
    return lo.astype(np.int32), hi.astype(np.int32)


def decay_rate(env, s_c0, T, floor):
    """Least-squares slope of log(envelope) on the bins after it first drops below 0.1 s_c(0)
    and while above ``floor``: returns (rate [1/s] of ||s_c||, R^2, number of bins used)."""
    centers = (jnp.arange(N_ENV, dtype=env.dtype) + 0.5) * (T / N_ENV)
    below = env <= 0.1 * s_c0
    started = jnp.cumsum(below) > 0
    use = started & (env > floor) & jnp.isfinite(env)
    w = use.astype(env.dtype)
    nw = jnp.sum(w)
    y = jnp.log(jnp.where(use, env, 1.0))
    xm = jnp.sum(w * centers) / jnp.maximum(nw, 1)
    ym = jnp.sum(w * y) / jnp.maximum(nw, 1)
    sxx = jnp.sum(w * (centers - xm) ** 2)
    sxy = jnp.sum(w * (centers - xm) * (y - ym))
    syy = jnp.sum(w * (y - ym) ** 2)
    slope = sxy / jnp.where(sxx > 0, sxx, 1.0)
    r2 = jnp.where((sxx > 0) & (syy > 0), sxy**2 / jnp.where((sxx > 0) & (syy > 0), sxx * syy, 1.0), 0.0)
    ok = nw >= 3
    return jnp.where(ok, -slope, jnp.nan), jnp.where(ok, r2, jnp.nan), nw


def finalize(acc: Acc, env, T, thr: Thresholds, Mc_ok, input_ok):
    """Metrics dict and the raw status code (before finer-step confirmation). env: (N_ENV,)
    max ||s_c|| per time bin."""
    tol = thr.tol_abs + thr.tol_rel * acc.s_c0
    dtype = acc.s_c0.dtype
    floor = 1e3 * jnp.finfo(dtype).eps * jnp.maximum(1.0, acc.peak["s_c"])
    rate, r2, nbins = decay_rate(env, acc.s_c0, T, floor)
    excess = acc.peak["s_c"] > GROWTH_CAP * jnp.maximum(1.0, acc.s_c0)
    blown = (~acc.alive) | excess
    converged = (~blown) & (acc.window_max <= tol)
    # Tail still decaying: last two non-empty envelope bins decrease by a clear factor.
    tail_decaying = (env[-1] < 0.5 * env[-N_ENV // 8]) & (env[-1] > tol)
    status = jnp.where(converged, Status.CONVERGED,
                       jnp.where(blown, Status.DIVERGED,
                                 jnp.where(tail_decaying, Status.UNDECIDED, Status.BOUNDED)))
    status = jnp.where(acc.inertia_ok, status, Status.SINGULAR_INERTIA)
    status = jnp.where(Mc_ok, status, Status.SINGULAR_COUPLING)
    status = jnp.where(input_ok, status, Status.NONFINITE_INPUT).astype(jnp.uint8)
    def unsquare(obs):
        return {(k[:-1] if k.endswith("2") else k): (jnp.sqrt(v) if k.endswith("2") else v)
                for k, v in obs.items()}
    out = {f"peak_{k}": v for k, v in unsquare(acc.peak).items()}
    out.update({f"final_{k}": v for k, v in unsquare(acc.final).items()})
    out.update(ise=acc.ise, s_c0=acc.s_c0, last_above=acc.last_above, window_max=acc.window_max,
               decay_rate=jnp.where(r2 > R2_MIN, rate, jnp.nan), decay_r2=r2, env=env,
               blown_up=blown, t_fail=acc.t_fail, fail_var=acc.fail_var, status=status,
               tol=tol)
    return out
