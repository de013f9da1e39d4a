"""The one entry point both ``jaxsync run`` and the sweep engine call: one team, one gain set,
one initial state -> online metrics (and, for ``run``, a decimated trajectory).

Static (compile-key) arguments: controller kind, number of output steps, RK4 substeps per
output step, decimation. Everything else (problem, gains, initial state, dt, thresholds) is
traced, so one compiled program serves every gain set of a sweep.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from ._linalg import spectral_radius
from .closed_loop import FIELDS, make_context
from .integrate import rk4_step
from .metrics import Thresholds, acc_init, acc_update, finalize, observe
from .types import State

__all__ = ["simulate", "closed_loop_rate", "state_finite"]


def _max_abs(y: State):
    return jnp.stack([jnp.max(jnp.abs(leaf)) for leaf in (y.q, y.q_dot, y.q_hat, y.v_hat)])


def state_finite(y: State):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(y)]))


def _bad_blocks(y: State, cap):
    """Per state block (q, q_dot, q_hat, v_hat): True when non-finite or |x| > cap (MuJoCo's
    mju_isBad rule: RK4 blow-ups are often finite, e.g. 6e262)."""
    m = _max_abs(y)
    return ~jnp.isfinite(m) | (m > cap)


def simulate(problem, gains, y0: State, dt, thresholds: Thresholds, *, controller="observer",
             n_steps: int, substeps: int = 1, record_every: int = 0):
    """Integrate the closed loop over [0, n_steps dt] with RK4 at h = dt / substeps.

    Returns (metrics, trajectory). ``trajectory`` is None unless ``record_every > 0`` (then
    n_steps must be a multiple of it): a dict of arrays with a leading time axis of
    n_steps // record_every + 1 samples: t, q, q_dot, q_hat, v_hat, q_d, tau (p, n per sample).

    A run that blows up (non-finite or |x| > cap) is frozen at its last good state (so it
    cannot poison anything downstream) and its metrics say when and where it failed.
    """
    field = FIELDS[controller]
    ctx = make_context(problem, gains)
    dtype = y0.q.dtype
    dt = jnp.asarray(dt, dtype)
    # substeps may be a Python int (static: the inner loop is a scan) or a traced integer (the
    # sweep engine's finer-step confirmations reuse the same compiled program).
    h = dt / (jnp.asarray(substeps).astype(dtype) if not isinstance(substeps, int) else substeps)
    T = dt * n_steps
    cap = jnp.asarray(thresholds.cap, dtype)
    input_ok = state_finite(y0) & jnp.all(jnp.stack(
        [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves((gains, problem))]))
    Mc_ok = jnp.all(jnp.isfinite(ctx.M_c_inv))

    _, aux0 = field(jnp.zeros((), dtype), y0, ctx)
    obs0 = observe(problem, gains, jnp.zeros((), dtype), y0, aux0["tau"])
    acc0 = acc_init(obs0, dtype)

    def one_dt(carry, k):
        y, acc = carry
        t = k.astype(dtype) * dt

        def sub(i, y_):
            y_next, _ = rk4_step(field, t + i.astype(dtype) * h, y_, h, ctx)
            return y_next

        # The first substep's first stage gives tau(t) and the inertia check at t for free
        # (no extra vector-field or model evaluation per output step).
        y_first, aux = rk4_step(field, t, y, h, ctx)
        y_new = jax.lax.fori_loop(1, substeps, sub, y_first)
        bad = _bad_blocks(y_new, cap)
        now_bad = acc.alive & jnp.any(bad)
        alive = acc.alive & ~now_bad
        t1 = t + dt
        t_fail = jnp.where(now_bad, t1, acc.t_fail)
        fail_var = jnp.where(now_bad, jnp.argmax(bad), acc.fail_var)
        # Freeze a failed run at its last good state (the "double where" keeps NaNs out).
        y_keep = jax.tree_util.tree_map(lambda a, b: jnp.where(alive, a, b), y_new, y)
        obs = observe(problem, gains, t1, y_keep, aux["tau"])
        acc = acc_update(acc, obs, t1, dt, T, thresholds, alive, t_fail, fail_var, aux["M_ok"])
        return (y_keep, acc), (y_keep, aux["tau"])

    if record_every and record_every > 0:
        if n_steps % record_every:
            raise ValueError(f"n_steps={n_steps} is not a multiple of record_every={record_every}")
        n_rec = n_steps // record_every

        def block(carry, b):
            carry, ys = jax.lax.scan(one_dt, carry, b * record_every + jnp.arange(record_every))
            return carry, jax.tree_util.tree_map(lambda a: a[-1], ys)

        (y_end, acc), (ys, taus) = jax.lax.scan(block, (y0, acc0), jnp.arange(n_rec))
        t_rec = jnp.arange(n_rec + 1, dtype=dtype) * (dt * record_every)
        cat = lambda a0, a: jnp.concatenate([a0[None], a], axis=0)
        q_d = jax.vmap(lambda t: problem.trajectory.evaluate(t)[0])(t_rec)
        traj = dict(t=t_rec, q=cat(y0.q, ys.q), q_dot=cat(y0.q_dot, ys.q_dot),
                    q_hat=cat(y0.q_hat, ys.q_hat), v_hat=cat(y0.v_hat, ys.v_hat), q_d=q_d,
                    tau=cat(aux0["tau"], taus))
    else:
        def step_only(carry, k):
            carry, _ = one_dt(carry, k)
            return carry, None

        (y_end, acc), _ = jax.lax.scan(step_only, (y0, acc0), jnp.arange(n_steps))
        traj = None
    metrics = finalize(acc, T, thresholds, Mc_ok, input_ok)
    return metrics, traj


simulate_jit = jax.jit(simulate, static_argnames=("controller", "n_steps", "substeps",
                                                 "record_every"))


def closed_loop_rate(problem, gains, y: State, t, controller="observer"):
    """Spectral radius rho [1/s] of the Jacobian of the closed-loop vector field at (t, y)
    (Gelfand upper estimate, a few percent high; see _linalg.spectral_radius):
    the fastest local time scale, used to choose RK4 substeps (h rho <= 0.5) and to decide
    which runs need finer-step confirmation (rule v2)."""
    field = FIELDS[controller]
    ctx = make_context(problem, gains)
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    J = jax.jacfwd(lambda v: jax.flatten_util.ravel_pytree(field(t, unravel(v), ctx)[0])[0])(flat)
    return spectral_radius(J)


import jax.flatten_util  # noqa: E402  (used above; imported here to keep the header short)
