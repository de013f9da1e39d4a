"""Fixed-step RK4 (classical, 4th order) for pytree states, and the step-size rule.

RK4's stability region reaches |h lambda| ~ 2.785 on the real axis and ~ 2.828 on the imaginary
axis; its ACCURACY regime, where a bounded run can be trusted, is taken as h rho <= 0.5 with rho
the spectral radius of the closed-loop linearisation (docs/status.md,
"Step size and the accuracy regime", and rule v2).
"""
from __future__ import annotations

import math

import jax

__all__ = ["rk4_step", "rk4_substeps", "ACCURACY_LIMIT", "STABILITY_LIMIT", "choose_substeps"]

#: h rho above which a run is outside RK4's accuracy regime (confirmation needed, rule v2).
ACCURACY_LIMIT = 0.5
#: h rho above which RK4 is unstable on the real axis (|R(z)| = 1 at z = -2.785).
STABILITY_LIMIT = 2.785


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(field, t, y, h, ctx):
    """One classical RK4 step of dy/dt = field(t, y, ctx)[0]; returns (y_next, aux at t).

    ``aux`` (the torques etc.) is the field's second output at the step's start."""
    k1, aux = field(t, y, ctx)
    k2, _ = field(t + 0.5 * h, _axpy(0.5 * h, k1, y), ctx)
    k3, _ = field(t + 0.5 * h, _axpy(0.5 * h, k2, y), ctx)
    k4, _ = field(t + h, _axpy(h, k3, y), ctx)
    y_next = jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d), y, k1, k2, k3, k4)
    return y_next, aux


def rk4_substeps(field, t, y, h, ctx, n, aux_like=None):
    """``n`` RK4 steps of size h from t (step i starts at t + i h), in ONE loop; returns
    (y after n steps, aux at t: the field's second output at the first step's start).

    One loop over the steps, not the first step split off for its aux (which would put
    rk4_step, four traced copies of ``field``, into the program twice: XLA's compile time
    grows with the copies, docs/performance.md, "Compile time"). Step 0 starts at t + 0 h = t
    exactly, so the arithmetic is that of the split form, operation for operation.
    n: a Python int >= 1 or a traced integer >= 1. aux_like: a pytree with aux's structure,
    shapes and dtypes (values unused; traced from ``field`` when None)."""
    import jax.numpy as jnp

    tm = jax.tree_util.tree_map
    if aux_like is None:
        aux_like = jax.eval_shape(lambda: field(t, y, ctx)[1])
    dtype = jnp.result_type(h)

    def step(i, carry):
        y_, aux_ = carry
        y_n, aux_i = rk4_step(field, t + i.astype(dtype) * h, y_, h, ctx)
        return y_n, tm(lambda a, b: jnp.where(i == 0, a, b), aux_i, aux_)

    aux0 = tm(lambda a: jnp.zeros(a.shape, a.dtype), aux_like)
    return jax.lax.fori_loop(0, n, step, (y, aux0))


def choose_substeps(dt: float, rho: float, limit: float = ACCURACY_LIMIT) -> int:
    """Smallest number of RK4 substeps per dt with (dt/substeps) rho <= limit."""
    if not (rho > 0 and math.isfinite(rho)):
        return 1
    return max(1, math.ceil(dt * rho / limit - 1e-12))
