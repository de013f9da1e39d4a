"""The differentiable objective of gain optimisation: a sample average of integral costs over a
fixed batch of initial conditions and noise runs (docs/gradients.md).

The time loop here is NOT jaxsync.simulate's: simulate's loops have traced bounds (while loops,
which reverse-mode AD cannot differentiate) and online metrics built for verdicts. This one is a
``lax.scan`` over the output steps with static length, split into blocks that are each under
``jax.checkpoint`` (reverse mode stores the state once per block and recomputes inside it:
memory ~ (n_steps / block + block) states instead of n_steps), and it calls the SAME step
functions, on the array form of the closed loop: ``integrate.rk4_substeps`` with
``closed_loop.FIELDS[controller]`` for the continuous loop (14)-(16), (19), (47), ``sampled.sample_step`` for the sampled-data loop
(docs/sampled.md), ``metrics.observe`` for the errors and ``metrics.Guard`` for blow-ups.

Costs per run r (Weights), integrated per output step dt by the RECTANGLE rule at the step's
end (the value at t_m = m dt times dt, m = 1..n_steps, as metrics.ise does); the torque terms
of the sampled loop are exact integrals of the piecewise-constant torque (a sum over the
samples of Ts times the sample's value), those of the continuous loop the rectangle rule at the
step's start (where RK4's first stage gives tau):

  ise_e       sum_m dt sum_i ||e_ii(t_m)||^2            e_ii = q_i - q_d  [rad^2 s]
  ise_pair    sum_m dt sum_{i<j} ||e_ij(t_m)||^2        e_ij = q_i - q_j  [rad^2 s]
  itae        sum_m dt t_m (sqrt(E2 + eps^2) - eps), E2 = sum_i ||e_ii||^2 + sum_{i<j} ||e_ij||^2,
              eps = ITAE_EPS: a smooth ITAE (|e| has no derivative at 0)  [rad s^2]
  effort      int ||tau||^2 dt                           [N^2 m^2 s]
  saturation  int sum relu(|tau_cmd| - tau_max)^2 dt, tau_cmd the command before the actuator
              limits (0 in the continuous loop or without tau_max)  [N^2 m^2 s]
  observer    sum_m dt sum_i ||q_tilde_i||^2            [rad^2 s]
  velocity    sum_m dt sum_i ||z_i||^2, z = q_dot - v_hat  [rad^2 / s]
  ultimate    mean over the last round(window / dt) output steps of E2: a smooth surrogate of
              the ultimate bound (the verdict's sup over the final window)  [rad^2]

J_r = sum_k weight_k term_k. loss = sum_{r alive} J_r / max(n_alive, 1) + divergence (B -
n_alive) / B.

Randomness: COMMON RANDOM NUMBERS. The batch (ICs and noise run indices, :func:`make_batch`) is
fixed and passed in; run r's measurement noise is that of sampled.measure with run index
batch.run[r], so for a fixed batch the loss is a deterministic function of u: the sample average
of the costs, which a line search (L-BFGS) can work with. A fresh batch is a different function.

Non-smooth parts: the actuator's clip (saturation, rate limit) keeps its almost-everywhere
derivative (0 where clipped); the encoder quantization is replaced in the DERIVATIVE ONLY by a
straight-through surrogate when ``straight_through`` (sampled.measure: forward value the rounded
reading, derivative that of the unrounded one); without it round() has derivative 0 and the
gradient would not see the measurement at all.

Blow-ups (NaN safety): metrics.Guard freezes a run at its last good state inside the scan (the
double where: the next step starts from the frozen, finite state, so no NaN enters the loop);
the run's cost is masked (where(alive, J_r, 0)), so it contributes exactly zero to the loss and
its derivative; the loss is divided by n_alive (no derivative: a count), so a batch with a
diverging run has the same gradient as the batch without it. In forward mode the mask on J_r
also zeroes the dead run's tangent; in reverse mode the dead run's cotangent of its gains is
zeroed again where it leaves the run (:func:`_gated`), so that even a 0 * inf inside its
backward pass cannot reach the other runs.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..backend import ARRAY, stack
from ..closed_loop import FIELDS, make_context
from ..coupling import coupling_matrix_inverse
from ..integrate import rk4_substeps
from ..metrics import Guard, observe
from ..sampled import sample_step
from ..types import State, pytree_dataclass
from .params import Parametrisation, gains_from_x

__all__ = ["Weights", "Batch", "make_batch", "make_loss", "rollout_terms", "TERMS", "ITAE_EPS",
           "default_block"]

#: eps of the smooth ITAE sqrt(E2 + eps^2) - eps [rad]: far below any error an optimiser
#: should care about, large enough that the derivative 1 / (2 eps) at E2 = 0 stays finite.
ITAE_EPS = 1e-6

#: the cost terms, in the order of Weights
TERMS = ("ise_e", "ise_pair", "itae", "effort", "saturation", "observer", "velocity",
         "ultimate")


class Weights(NamedTuple):
    """Weights of the cost terms (floats >= 0; 0 leaves a term out of J_r; module docstring
    for the definitions and units). window [s]: the final window of ``ultimate``;
    divergence: a constant penalty per diverged run (times the fraction of the batch that
    diverged; no derivative)."""

    ise_e: float = 1.0
    ise_pair: float = 1.0
    itae: float = 0.0
    effort: float = 0.0
    saturation: float = 0.0
    observer: float = 0.0
    velocity: float = 0.0
    ultimate: float = 0.0
    window: float = 0.5
    divergence: float = 1e3


@pytree_dataclass
class Batch:
    """The fixed sample of the objective (common random numbers): y0 a State with leading axis
    (B,) of initial states, run (B,) int32 the noise run index of each (sampled loop)."""

    y0: Any
    run: Any


def make_batch(built, ic_spec, root_key, indices, run_offset: int = 0) -> Batch:
    """ICs c in ``indices`` drawn as a sweep draws them (jaxsync.sweep.spec.sample_ic with the
    IC spec's family, radii, scale; ``root_key`` = spec.ic_root_key(ic_spec)), noise run index
    c + run_offset (a sweep's flat run index of gain point 0 is c)."""
    from ..sweep import spec as S
    idx = jnp.asarray(indices, jnp.int32)
    xi, _ = S.sample_ics(ic_spec, root_key, idx, built.p, built.n, built.dtype)
    y0 = jax.vmap(lambda x: S.state_from_xi(built.problem.trajectory, x, ic_spec.family))(xi)
    return Batch(y0=y0, run=(idx + jnp.asarray(run_offset, jnp.int32)).astype(jnp.int32))


def default_block(n_steps: int) -> int:
    """The checkpoint block: about sqrt(n_steps) output steps (memory ~ 2 sqrt(n_steps))."""
    return max(1, int(round(math.sqrt(n_steps))))


def _sumsq(tree_lists):
    a = stack(tree_lists)
    return jnp.sum(a * a)


def rollout_terms(problem, gains, y0: State, dt: float, cap, *, controller: str, n_steps: int,
                  substeps: int, block: int, window_steps: int):
    """The cost terms of ONE run (a dict name -> () over TERMS, module docstring) and whether
    it stayed alive (no blow-up). Static: controller, n_steps, substeps (plant/RK4 steps, a
    Python int), block (checkpoint block in output steps; 0 no checkpointing), window_steps
    (the final window in output steps). The sampled loop's samples per output step is
    int(problem.sampling.k)."""
    M_c_inv = coupling_matrix_inverse(gains.K)
    # The array form of the closed loop (docs/equations.md, "One definition, two backends"),
    # not the component kernel simulate runs for small robots: the same equations, equal to
    # round-off, but the derivative of the unrolled kernel (its JVP / VJP, the checkpoint
    # recomputation) compiled for 6 (forward) and 15 (reverse) minutes on 2 CPU cores.
    ops = ARRAY
    uc = make_context(problem, gains, ops, M_c_inv)
    field = FIELDS[controller]
    dtype = y0.q.dtype
    dt = jnp.asarray(dt, dtype)
    h = dt / substeps
    cap = jnp.asarray(cap, dtype)
    smp = problem.sampling
    Y0 = ops.loop_state(y0)
    zero = jnp.zeros((), dtype)
    if smp is None:
        mem0 = ()
    else:
        # The actuator's output before the first sample is zero (docs/sampled.md).
        mem0 = (jnp.zeros_like(y0.q),)
        k = int(smp.k)
        Ts = dt / k

    def continuous_step(m, t, Y, mem):
        """``substeps`` RK4 steps over [t, t + dt] (as simulate's continuous step)."""
        Y_new, aux = rk4_substeps(field, t, Y, h, uc, substeps)
        return Y_new, mem, aux["tau"], dict(effort=dt * _sumsq(aux["tau"]), saturation=zero)

    def sampled_step(m, t, Y, mem):
        """k sampling periods over [t, t + dt] (jaxsync/sampled.py); the torque terms are
        exact integrals of the held torque."""
        def one(i, carry):
            Y_, tau_last, _, eff, sat = carry
            Y_, tau_out, aux = sample_step(uc, smp, t + i.astype(dtype) * Ts, Y_, tau_last,
                                           (m - 1) * k + i, Ts, substeps, ops)
            tau = aux["tau"]
            eff = eff + Ts * jnp.sum(tau * tau)
            if smp.saturated:
                over = jax.nn.relu(jnp.abs(aux["tau_cmd"]) - smp.tau_max)
                sat = sat + Ts * jnp.sum(over * over)
            return Y_, tau_out, tau, eff, sat
        carry = (Y, mem[0], mem[0], zero, zero)
        if k == 1:
            Y_new, tau_last, tau, eff, sat = one(jnp.zeros((), jnp.int32), carry)
        else:
            Y_new, tau_last, tau, eff, sat = jax.lax.fori_loop(0, k, one, carry)
        return Y_new, (tau_last,), tau, dict(effort=eff, saturation=sat)

    step = continuous_step if smp is None else sampled_step

    def advance(carry, m):
        """Output step m = 1..n_steps: from t = (m - 1) dt to t + dt, then the costs at t + dt."""
        (Y, mem), guard, acc = carry
        t = (m - 1).astype(dtype) * dt
        Y_new, mem_new, tau, torque_terms = step(m, t, Y, mem)
        t1 = t + dt
        guard, Y_keep = guard.step(Y, Y_new, t1, cap)
        mem_keep = jax.tree_util.tree_map(lambda a, b: jnp.where(guard.alive, a, b), mem_new, mem)
        obs = observe(uc, t1, Y_keep, tau, ops)
        e2, ep2 = jnp.sum(obs["e2"]), jnp.sum(obs["e_pair2"])
        E2 = e2 + ep2
        in_window = m > n_steps - window_steps
        inc = dict(ise_e=dt * e2, ise_pair=dt * ep2,
                   itae=dt * t1 * (jnp.sqrt(E2 + ITAE_EPS ** 2) - ITAE_EPS),
                   effort=torque_terms["effort"], saturation=torque_terms["saturation"],
                   observer=dt * jnp.sum(obs["q_tilde2"]), velocity=dt * jnp.sum(obs["z2"]),
                   ultimate=jnp.where(in_window, E2 / window_steps, zero))
        acc = {name: acc[name] + inc[name] for name in TERMS}
        return ((Y_keep, mem_keep), guard, acc), None

    def run_steps(carry, ms):
        return jax.lax.scan(advance, carry, ms)[0]

    carry = ((Y0, mem0), Guard.init(dtype), {name: zero for name in TERMS})
    ms = jnp.arange(1, n_steps + 1, dtype=jnp.int32)
    if block <= 0 or block >= n_steps:
        carry = run_steps(carry, ms)
    else:
        nb, rem = divmod(n_steps, block)
        blk = jax.checkpoint(run_steps, prevent_cse=False)
        carry = jax.lax.scan(lambda c, mb: (blk(c, mb), None), carry,
                             ms[:nb * block].reshape(nb, block))[0]
        if rem:
            carry = blk(carry, ms[nb * block:])
    _, guard, acc = carry
    return acc, guard.alive


def _for_optimiser(problem, straight_through: bool):
    smp = problem.sampling
    if smp is None:
        return problem
    return dataclasses.replace(problem, sampling=dataclasses.replace(
        smp, straight_through=bool(straight_through and smp.quantized)))


def make_loss(built, par: Parametrisation, weights: Weights = Weights(), *, n_steps: int,
              block: int | None = None, straight_through: bool = True):
    """The objective of the module docstring for the base run ``built`` (jaxsync.build.build of
    a run config, continuous or sampled loop) with the free gains ``par``.

    n_steps: output steps of dt = built.dt (static); block: the checkpoint block in output
    steps (None: :func:`default_block`, about sqrt(n_steps); 0: no checkpointing, reverse mode
    then stores every step); straight_through: the quantization surrogate (module docstring).

    Returns loss_fn(u, batch) -> (loss (), aux): u (k,) unconstrained (params.to_x), batch a
    :class:`Batch`; aux: terms (dict name -> (B,) per-run cost terms), per_run (B,) J_r, alive
    (B,) bool, n_alive () float, x (k,) the physical gains. jit-able; differentiable in u in
    forward and reverse mode. ``loss_fn.reverse``: the same function whose reverse-mode
    derivative zeroes a dead run's cotangent where it leaves the run (module docstring; used by
    gradients.value_and_grad in reverse mode; not forward-differentiable). Attributes
    n_params, par, n_steps, block, weights."""
    w = Weights(*weights)
    for name, v in zip(Weights._fields, w):
        if not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"weights.{name}: must be a finite number >= 0, got {v!r}")
    n_steps = int(n_steps)
    if n_steps < 1:
        raise ValueError(f"n_steps: must be >= 1, got {n_steps}")
    block = default_block(n_steps) if block is None else int(block)
    window_steps = min(n_steps, max(1, int(round(w.window / built.dt))))
    problem = _for_optimiser(built.problem, straight_through)
    base, pattern = built.gains, built.pattern
    cap = float(built.thresholds.cap)
    k = len(par.params)
    wt = {name: float(getattr(w, name)) for name in TERMS}

    def row(x, y0, run):
        """One run: (terms, J_r, alive as 0/1 float)."""
        gains = gains_from_x(par, base, pattern, x)
        prob = problem
        if prob.sampling is not None:
            prob = dataclasses.replace(prob, sampling=dataclasses.replace(
                prob.sampling, run=run))
        terms, alive = rollout_terms(prob, gains, y0, built.dt, cap,
                                     controller=built.controller, n_steps=n_steps,
                                     substeps=int(built.substeps), block=block,
                                     window_steps=window_steps)
        J = sum(wt[name] * terms[name] for name in TERMS if wt[name] != 0.0)
        J = jnp.asarray(J, y0.q.dtype)
        alive = alive & jnp.isfinite(J)
        return terms, J, alive.astype(y0.q.dtype)

    rows = jax.vmap(row)

    def finish(u, x, out):
        terms, J, alive_f = out
        alive = alive_f > 0.5
        B = J.shape[0]
        n_alive = jnp.sum(alive_f)
        loss = jnp.sum(jnp.where(alive, J, 0.0)) / jnp.maximum(n_alive, 1.0) \
            + w.divergence * (B - n_alive) / B
        return loss, dict(terms=terms, per_run=J, alive=alive, n_alive=n_alive, x=x)

    def loss_fn(u, batch: Batch):
        x = par.to_x(u)
        X = jnp.broadcast_to(x, (batch.run.shape[0], k))
        return finish(u, x, rows(X, batch.y0, batch.run))

    gated = _gated(rows)

    def loss_reverse(u, batch: Batch):
        x = par.to_x(u)
        X = jnp.broadcast_to(x, (batch.run.shape[0], k))
        return finish(u, x, gated(X, batch.y0, batch.run))

    for f in (loss_fn, loss_reverse):
        f.n_params, f.par, f.n_steps, f.block, f.weights = k, par, n_steps, block, w
    loss_fn.reverse = loss_reverse
    return loss_fn


def _gated(rows):
    """rows(X (B, k), y0, run) -> (terms, J, alive) with a reverse-mode rule that zeroes the
    cotangent of a dead run's gains X[r] (alive[r] == 0) where it leaves the run."""
    @jax.custom_vjp
    def gated(X, y0, run):
        return rows(X, y0, run)

    def fwd(X, y0, run):
        out, vjp = jax.vjp(lambda X_: rows(X_, y0, run), X)
        return out, (vjp, out[2])

    def bwd(res, ct):
        vjp, alive_f = res
        (ct_X,) = vjp(ct)
        ct_X = jnp.where(alive_f[:, None] > 0.5, ct_X, jnp.zeros_like(ct_X))
        return ct_X, None, None

    gated.defvjp(fwd, bwd)
    return gated
