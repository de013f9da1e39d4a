"""Gradients of the objective (jaxsync.optimize.objective) in forward or reverse mode
(docs/gradients.md).

- forward: ``jax.vmap`` of ``jax.jvp`` over the k basis tangents of u: one pass through the
  time loop carrying k tangents beside the primal; memory is flat in the horizon (nothing is
  stored per step), the cost grows with k.
- reverse: ``jax.value_and_grad`` of ``loss_fn.reverse``: the time scan is split into blocks of
  ``block`` output steps, each under ``jax.checkpoint`` (objective.rollout_terms), so the
  backward pass stores one state per block and recomputes inside it; the cost is about that of
  one forward pass, one recomputation and one backward pass, whatever k.
- auto: forward for k <= FORWARD_MAX_PARAMS, reverse above.

Both give the same numbers to round-off (tests/test_optimize_core.py).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["value_and_grad", "FORWARD_MAX_PARAMS", "MODES", "resolve_mode"]

#: auto uses forward mode up to this many free parameters. From benchmarks/optimize_step.py
#: (64 runs x 5 s at 1 ms, sampled loop, quiet 2-core CPU; benchmarks/README.md): one gradient
#: step took 21.8 / 35.8 / 50.9 s in forward mode at k = 2 / 4 / 8 and 19.6 / 18.4 / 17.0 s in
#: reverse mode (checkpointed); forward mode is only ahead below k = 2 (its memory is flat,
#: reverse mode's is one state per checkpoint block: 33 MB there).
FORWARD_MAX_PARAMS = 1

MODES = ("forward", "reverse", "auto")


def resolve_mode(mode: str, n_params: int) -> str:
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {MODES}, got {mode!r}")
    if mode == "auto":
        return "forward" if n_params <= FORWARD_MAX_PARAMS else "reverse"
    return mode


def value_and_grad(loss_fn, mode: str = "auto"):
    """-> f(u, batch) -> ((loss, aux), grad (k,)) for a loss_fn from objective.make_loss.
    mode: "forward" | "reverse" | "auto" (module docstring). jit-able."""
    k = int(loss_fn.n_params)
    mode = resolve_mode(mode, k)
    if mode == "reverse":
        return jax.value_and_grad(getattr(loss_fn, "reverse", loss_fn), has_aux=True)

    def f(u, batch):
        u = jnp.asarray(u)
        fun = lambda v: loss_fn(v, batch)

        def one(t):
            return jax.jvp(fun, (u,), (t,), has_aux=True)

        # the primal does not depend on the tangent: vmap computes it once and broadcasts it
        loss, dloss, aux = jax.vmap(one)(jnp.eye(k, dtype=u.dtype))
        return (loss[0], jax.tree_util.tree_map(lambda a: a[0], aux)), dloss

    return f
