"""The one entry point both ``jaxsync run`` and the sweep engine call: one team, one gain set,
one initial state -> online metrics (and, for ``run``, a decimated trajectory).

Static (compile-key) arguments: controller kind, number of output steps and what to record
(:class:`Record`). Everything else (problem, gains, initial state, dt, thresholds, the RK4
substeps per output step) is traced, so one compiled program serves every gain set of a
sweep and every finer-step confirmation of ``jaxsync run``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .backend import ARRAY, COMPONENT, split, stack
from .closed_loop import FIELDS, KERNELS, make_context
from .coupling import coupling_matrix_inverse
from .integrate import rk4_substeps
from .metrics import (DEFAULT_METRICS, N_ENV, Guard, StepInfo, Thresholds, classify, envelope_bins,
                      observe)
from .rate import COMPONENT_MAX_N
from .sampled import sample_step
from .types import State

__all__ = ["simulate", "simulate_jit", "Record", "state_finite", "state_to_lists",
           "lists_to_state", "kernel_backend"]


def state_finite(y: State):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(y)]))


def state_to_lists(y: State):
    """A State -> the kernel state (q, q_dot, q_hat, v_hat) of p x n lists of 0-d arrays."""
    return (split(y.q), split(y.q_dot), split(y.q_hat), split(y.v_hat))


def lists_to_state(Y) -> State:
    return State(q=stack(Y[0]), q_dot=stack(Y[1]), q_hat=stack(Y[2]), v_hat=stack(Y[3]))


@dataclass(frozen=True)
class Record:
    """What to save of the trajectory (static): the state and the applied torque every
    ``every`` output steps (0: nothing, metrics only)."""

    every: int = 0

    def __bool__(self):
        return self.every > 0


def simulate(problem, gains, y0: State, dt, thresholds: Thresholds, *, controller="observer",
             n_steps: int, substeps=1, record: Record | int = Record()):
    """Integrate the closed loop over [0, n_steps dt] with RK4 at h = dt / substeps.

    substeps: a Python int, or a traced integer scalar that is the same for every element of
    a batch (because it is not batched, the stage times, q_d(t) and the disturbance are
    computed once per batch, not once per trajectory).

    Returns (RunMetrics, trajectory). ``trajectory`` is None unless ``record`` is set (then
    n_steps must be a multiple of ``record.every``): a dict of arrays with a leading time axis
    of n_steps // every + 1 samples: t, q, q_dot, q_hat, v_hat, q_d, tau (p, n per sample).

    A run that blows up (non-finite or |x| > cap) is frozen at its last good state (so it
    cannot poison anything downstream) and its metrics say when and where it failed.

    One time loop: an outer scan over the N_ENV envelope bins of the horizon (the running
    maximum of ||s_c|| in a bin is written once per bin, no per-step scatter), an inner loop
    over the output steps of the bin; each output step is ``substeps`` RK4 steps, then the
    guard, the observations and the metric updates.
    """
    record = record if isinstance(record, Record) else Record(int(record))
    if record and n_steps % record.every:
        raise ValueError(f"n_steps={n_steps} is not a multiple of record.every={record.every}")
    M_c_inv = coupling_matrix_inverse(gains.K)
    # The component kernel (jaxsync/backend.py) up to COMPONENT_MAX_N joints per robot; above,
    # the array form of the same equations: the unrolled kernel grows as n^3 scalar terms
    # (Christoffel symbols) and took minutes to trace and compile at n = 6.
    ops = kernel_backend(y0.q.shape[1])
    uc = make_context(problem, gains, ops, M_c_inv)
    field = (KERNELS if ops is COMPONENT else FIELDS)[controller]
    metrics = DEFAULT_METRICS
    dtype = y0.q.dtype
    dt = jnp.asarray(dt, dtype)
    static_sub = isinstance(substeps, int)
    h = dt / (substeps if static_sub else jnp.asarray(substeps).astype(dtype))
    T = dt * n_steps
    cap = jnp.asarray(thresholds.cap, dtype)
    smp = problem.sampling
    checked = (gains, problem if smp is None else dataclasses.replace(problem, sampling=None))
    input_ok = state_finite(y0) & jnp.all(jnp.stack(
        [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(checked)]))
    if smp is not None:
        # the actuator limits may be inf (no limit), never NaN; the rest must be finite
        input_ok = input_ok & jnp.all(jnp.isfinite(smp.noise_std)) & jnp.all(
            jnp.isfinite(smp.enc_step)) & ~jnp.any(jnp.isnan(smp.tau_max)) & ~jnp.any(
            jnp.isnan(smp.rate_max))
    Mc_ok = jnp.all(jnp.isfinite(M_c_inv))

    Y0 = ops.loop_state(y0)
    t0 = jnp.zeros((), dtype)
    if smp is None:
        aux_t0 = field(t0, Y0, uc)[1]
        tau0 = aux_t0["tau"]
        mem0 = ()
    else:
        # The actuator's output before the first sample is zero (docs/sampled.md).
        mem0 = (jnp.zeros_like(y0.q),)
        tau0 = ops.untile(ops.from_array(mem0[0]))
        k = smp.k if isinstance(smp.k, int) else jnp.asarray(smp.k, jnp.int32)
        Ts = dt / (k if isinstance(k, int) else k.astype(dtype))
    obs0 = observe(uc, t0, Y0, tau0, ops)
    n_rec = n_steps // record.every if record else 0

    def continuous_step(m, t, Y, mem):
        """``substeps`` RK4 steps of the continuous loop over [t, t + dt]."""
        # The first substep's first stage gives tau(t) and the inertia check at t for free.
        Y_new, aux = rk4_substeps(field, t, Y, h, uc, substeps, aux_t0)
        return Y_new, mem, aux["tau"], aux["M_ok"], jnp.zeros((), dtype)

    def sampled_step(m, t, Y, mem):
        """k sampling periods over [t, t + dt] (jaxsync/sampled.py); tau: the torque applied
        over the last one; sat: the fraction of the k samples that saturated."""
        def one(i, carry):
            Y_, tau_last, _, ok, n_sat = carry
            Y_, tau_out, aux = sample_step(uc, smp, t + i.astype(dtype) * Ts, Y_, tau_last,
                                           (m - 1) * k + i, Ts, substeps, ops)
            return Y_, tau_out, aux["tau"], ok & aux["M_ok"], n_sat + aux["sat"]
        Y_new, tau_last, tau, ok, n_sat = jax.lax.fori_loop(
            0, k, one, (Y, mem[0], mem[0], jnp.array(True), jnp.zeros((), dtype)))
        kk = k if isinstance(k, int) else k.astype(dtype)
        return Y_new, (tau_last,), ops.untile(ops.from_array(tau)), ok, n_sat / kk

    step = continuous_step if smp is None else sampled_step

    def advance(m, carry):
        """Output step m = 1..n_steps: from t = (m - 1) dt to t + dt."""
        (Y, mem), ms, guard, mx, rec = carry
        t = (m - 1).astype(dtype) * dt
        Y_new, mem_new, tau, M_ok, sat = step(m, t, Y, mem)
        t1 = t + dt
        guard, Y_keep = guard.step(Y, Y_new, t1, cap)
        mem_keep = jax.tree_util.tree_map(lambda a, b: jnp.where(guard.alive, a, b), mem_new, mem)
        obs = observe(uc, t1, Y_keep, tau, ops)
        ms = metrics.update(ms, obs, StepInfo(t=t1, dt=dt, T=T, thr=thresholds, M_ok=M_ok,
                                              sat=sat))
        if record:
            # Samples m = every, 2 every, ... go to rows 0, 1, ...; other steps to a spare row.
            row = jnp.where(m % record.every == 0, m // record.every - 1, n_rec)
            rec = jax.tree_util.tree_map(lambda buf, v: buf.at[row].set(v), rec,
                                         (Y_keep, tau))
        return (Y_keep, mem_keep), ms, guard, jnp.maximum(mx, obs["s_c"]), rec

    def bin_body(carry, b_lo_hi):
        Y, ms, guard, rec = carry
        b, lo_b, hi_b = b_lo_hi
        start = jnp.where(b == 0, obs0["s_c"], jnp.zeros((), dtype))
        Y, ms, guard, mx, rec = jax.lax.fori_loop(lo_b, hi_b, advance, (Y, ms, guard, start, rec))
        return (Y, ms, guard, rec), mx

    rec0 = (jax.tree_util.tree_map(lambda a: jnp.zeros((n_rec + 1,) + a.shape, a.dtype),
                                   (Y0, tau0)) if record else ())
    lo, hi = envelope_bins(n_steps)
    (_, ms, guard, rec), env = jax.lax.scan(
        bin_body, ((Y0, mem0), metrics.init(obs0), Guard.init(dtype), rec0),
        (jnp.arange(N_ENV), jnp.asarray(lo), jnp.asarray(hi)))
    result = classify(metrics.finalize(ms), guard, env, T, thresholds, Mc_ok, input_ok)
    return result, (_trajectory(problem, y0, tau0, rec, dt, record, n_rec, ops) if record
                    else None)


def kernel_backend(n: int):
    """The backend :func:`simulate` integrates with for n joints per robot: the component
    kernel up to COMPONENT_MAX_N, the array form above (docs/equations.md, "One definition,
    two backends")."""
    return COMPONENT if n <= COMPONENT_MAX_N else ARRAY


def _trajectory(problem, y0, tau0, rec, dt, record: Record, n_rec: int, ops=COMPONENT) -> dict:
    """The recorded samples (the spare row dropped) with the initial state prepended."""
    Ys, taus = jax.tree_util.tree_map(lambda a: a[:n_rec], rec)
    if ops is COMPONENT:
        # Each recorded component has the sample axis first; stacking puts it last: move it
        # first.
        ys = State(*(jnp.moveaxis(stack(b), -1, 0) for b in Ys))
        taus = jnp.moveaxis(stack(taus), -1, 0)
    else:
        ys = Ys
    t_rec = jnp.arange(n_rec + 1, dtype=y0.q.dtype) * (dt * record.every)
    cat = lambda a0, a: jnp.concatenate([a0[None], a], axis=0)
    q_d = jax.vmap(lambda t: problem.trajectory.evaluate(t)[0])(t_rec)
    return dict(t=t_rec, q=cat(y0.q, ys.q), q_dot=cat(y0.q_dot, ys.q_dot),
                q_hat=cat(y0.q_hat, ys.q_hat), v_hat=cat(y0.v_hat, ys.v_hat), q_d=q_d,
                tau=cat(stack(tau0), taus))


def _simulate_substeps_traced(problem, gains, y0, dt, thresholds, *, controller="observer",
                              n_steps: int, substeps=1, record_every: int = 0):
    return simulate(problem, gains, y0, dt, thresholds, controller=controller, n_steps=n_steps,
                    substeps=jnp.asarray(substeps, jnp.int32), record=Record(record_every))


#: Compiled :func:`simulate`, the substeps TRACED (a confirmation at finer steps reuses the
#: program); record_every (static): save the trajectory every so many output steps (0: none).
simulate_jit = jax.jit(_simulate_substeps_traced,
                       static_argnames=("controller", "n_steps", "record_every"))
