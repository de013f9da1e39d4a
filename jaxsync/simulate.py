"""The one entry point both ``jaxsync run`` and the sweep engine call: one team, one gain set,
one initial state -> online metrics (and, for ``run``, a decimated trajectory).

Static (compile-key) arguments: controller kind, number of output steps, RK4 substeps per
output step, decimation. Everything else (problem, gains, initial state, dt, thresholds) is
traced, so one compiled program serves every gain set of a sweep.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

import numpy as np

from .backend import COMPONENT, split, stack
from .closed_loop import KERNELS, make_context
from .coupling import coupling_matrix_inverse
from .integrate import rk4_step
from .metrics import N_ENV, Thresholds, acc_init, acc_update, envelope_bins, finalize, observe
from .types import State

__all__ = ["simulate", "simulate_jit", "state_finite", "state_to_lists", "lists_to_state"]


def state_finite(y: State):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(y)]))


def _bad_blocks(Y, cap):
    """Per state block (q, q_dot, q_hat, v_hat): True when any component is non-finite or
    |x| > cap (MuJoCo's mju_isBad rule: RK4 blow-ups are often finite, e.g. 6e262).
    ``|x| <= cap`` is False for NaN, so one comparison per component covers both."""
    out = []
    for block in Y:
        ok = None
        for row in block:
            for v in row:
                o = jnp.abs(v) <= cap
                ok = o if ok is None else ok & o
        out.append(~ok)
    return out


def state_to_lists(y: State):
    """A State -> the kernel state (q, q_dot, q_hat, v_hat) of p x n lists of 0-d arrays."""
    return (split(y.q), split(y.q_dot), split(y.q_hat), split(y.v_hat))


def lists_to_state(Y) -> State:
    return State(q=stack(Y[0]), q_dot=stack(Y[1]), q_hat=stack(Y[2]), v_hat=stack(Y[3]))


def _stepper(controller, uc):
    """RK4 step of the component kernel: (t, Y, h) -> (Y_next, tau at t (p x n lists), M_ok
    at t)."""
    field = KERNELS[controller]

    def step(t, Y, h):
        Y1, aux = rk4_step(field, t, Y, h, uc)
        return Y1, aux["tau"], aux["M_ok"]
    return step


def simulate(problem, gains, y0: State, dt, thresholds: Thresholds, *, controller="observer",
             n_steps: int, substeps=1, record_every: int = 0):
    """Integrate the closed loop over [0, n_steps dt] with RK4 at h = dt / substeps.

    substeps: a Python int (static), or a traced integer scalar that is the same for every
    element of a batch (the sweep engine's finer-step confirmations reuse one compiled program
    with it; because it is not batched, the stage times, q_d(t) and the disturbance are
    computed once per batch, not once per trajectory).

    Returns (metrics, trajectory). ``trajectory`` is None unless ``record_every > 0`` (then
    n_steps must be a multiple of it): a dict of arrays with a leading time axis of
    n_steps // record_every + 1 samples: t, q, q_dot, q_hat, v_hat, q_d, tau (p, n per sample).

    A run that blows up (non-finite or |x| > cap) is frozen at its last good state (so it
    cannot poison anything downstream) and its metrics say when and where it failed.
    """
    M_c_inv = coupling_matrix_inverse(gains.K)
    uc = make_context(problem, gains, COMPONENT, M_c_inv)
    step = _stepper(controller, uc)
    dtype = y0.q.dtype
    dt = jnp.asarray(dt, dtype)
    static_sub = isinstance(substeps, int)
    h = dt / (substeps if static_sub else jnp.asarray(substeps).astype(dtype))
    T = dt * n_steps
    cap = jnp.asarray(thresholds.cap, dtype)
    input_ok = state_finite(y0) & jnp.all(jnp.stack(
        [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves((gains, problem))]))
    Mc_ok = jnp.all(jnp.isfinite(M_c_inv))

    Y0 = state_to_lists(y0)
    _, tau0, _ = step(jnp.zeros((), dtype), Y0, h)
    obs0 = observe(uc, jnp.zeros((), dtype), Y0, tau0)
    acc0 = acc_init(obs0, dtype)

    def advance(Y, acc, m):
        """Step m = 1..n_steps: from t = (m - 1) dt to t + dt. Returns (Y, acc, tau at t)."""
        t = (m - 1).astype(dtype) * dt
        # The first substep's first stage gives tau(t) and the inertia check at t for free.
        Y_first, tau, M_ok = step(t, Y, h)
        Y_new = jax.lax.fori_loop(1, substeps,
                                  lambda i, Y_: step(t + i.astype(dtype) * h, Y_, h)[0], Y_first)
        bad = _bad_blocks(Y_new, cap)
        any_bad = bad[0] | bad[1] | bad[2] | bad[3]
        now_bad = acc.alive & any_bad
        alive = acc.alive & ~now_bad
        t1 = t + dt
        t_fail = jnp.where(now_bad, t1, acc.t_fail)
        first_bad = jnp.where(bad[0], 0, jnp.where(bad[1], 1, jnp.where(bad[2], 2, 3)))
        fail_var = jnp.where(now_bad, first_bad, acc.fail_var).astype(jnp.int32)
        # Freeze a failed run at its last good state (the "double where" keeps NaNs out).
        Y_keep = jax.tree_util.tree_map(lambda a, b: jnp.where(alive, a, b), Y_new, Y)
        obs = observe(uc, t1, Y_keep, tau)
        acc = acc_update(acc, obs, t1, dt, T, thresholds, alive, t_fail, fail_var, M_ok)
        return Y_keep, acc, tau

    lo, hi = envelope_bins(n_steps)
    if record_every and record_every > 0:
        if n_steps % record_every:
            raise ValueError(f"n_steps={n_steps} is not a multiple of record_every={record_every}")
        n_rec = n_steps // record_every
        bin_of = jnp.asarray(np.minimum(N_ENV - 1, (N_ENV * np.arange(n_steps + 1)) // n_steps),
                             jnp.int32)

        def one(carry, m):
            Y, acc, env = carry
            Y, acc, tau = advance(Y, acc, m)
            env = env.at[bin_of[m]].max(acc.final["s_c"])
            return (Y, acc, env), (Y, tau)

        def block(carry, b):
            carry, ys = jax.lax.scan(one, carry, b * record_every + 1 + jnp.arange(record_every))
            return carry, jax.tree_util.tree_map(lambda a: a[-1], ys)

        env0 = jnp.zeros((N_ENV,), dtype).at[0].set(obs0["s_c"])
        (Y_end, acc, env), (Ys, taus) = jax.lax.scan(block, (Y0, acc0, env0), jnp.arange(n_rec))
        # Each recorded component has the sample axis last after stacking: move it first.
        time_first = lambda a: jnp.moveaxis(a, -1, 0)
        ys = jax.tree_util.tree_map(time_first, lists_to_state(Ys))
        taus = time_first(stack(taus))
        t_rec = jnp.arange(n_rec + 1, dtype=dtype) * (dt * record_every)
        cat = lambda a0, a: jnp.concatenate([a0[None], a], axis=0)
        q_d = jax.vmap(lambda t: problem.trajectory.evaluate(t)[0])(t_rec)
        traj = dict(t=t_rec, q=cat(y0.q, ys.q), q_dot=cat(y0.q_dot, ys.q_dot),
                    q_hat=cat(y0.q_hat, ys.q_hat), v_hat=cat(y0.v_hat, ys.v_hat), q_d=q_d,
                    tau=cat(stack(tau0), taus))
    else:
        # Envelope bins as an outer loop: a running bin maximum in the carry, written once per
        # bin (no per-step scatter into the (N_ENV,) array).
        def bin_body(carry, b_lo_hi):
            Y, acc = carry
            b, lo_b, hi_b = b_lo_hi
            start = jnp.where(b == 0, obs0["s_c"], jnp.zeros((), dtype))

            def inner(m, c):
                Y_, acc_, mx = c
                Y_, acc_, _ = advance(Y_, acc_, m)
                return Y_, acc_, jnp.maximum(mx, acc_.final["s_c"])

            Y, acc, mx = jax.lax.fori_loop(lo_b, hi_b, inner, (Y, acc, start))
            return (Y, acc), mx

        (Y_end, acc), env = jax.lax.scan(
            bin_body, (Y0, acc0), (jnp.arange(N_ENV), jnp.asarray(lo), jnp.asarray(hi)))
        traj = None
    metrics = finalize(acc, env, T, thresholds, Mc_ok, input_ok)
    return metrics, traj


simulate_jit = jax.jit(simulate, static_argnames=("controller", "n_steps", "substeps",
                                                 "record_every"))
