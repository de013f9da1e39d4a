"""Fixed-step RK4 (classical, 4th order) for pytree states, and the step-size rule.

RK4's stability region reaches |h lambda| ~ 2.785 on the real axis and ~ 2.828 on the imaginary
axis; its ACCURACY regime, where a bounded run can be trusted, is taken as h rho <= 0.5 with rho
the spectral radius of the closed-loop linearisation (docs/status.md,
"Step size and the accuracy regime", and rule v2).
"""
from __future__ import annotations

import math

import jax

__all__ = ["rk4_step", "rk4_steps", "ACCURACY_LIMIT", "STABILITY_LIMIT", "choose_substeps"]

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


def rk4_steps(field, t, y, h, ctx, n):
    """``n`` classical RK4 steps of dy/dt = field(t, y, ctx)[0] from t (the same arithmetic
    as ``n`` calls of :func:`rk4_step`, operation for operation); returns (y after n steps,
    aux at t).

    One loop over the 4 n stages with ONE traced copy of ``field`` in its body, where
    unrolled stages put four (or, with a first step split off for aux, eight) copies into
    the program: the field is most of a program, and XLA's compile time grows with the number
    of copies (docs/performance.md, "Compile time"). Every stage's input, time and weight is
    chosen by exact selects (the weights 1 and 2 multiply exactly), and the weighted sum keeps
    rk4_step's order ((k1 + 2 k2) + 2 k3) + k4: the same IEEE operations in the same order.
    XLA fuses the looped program differently, though, and that moved results by round-off
    (measured on the quickstart: final ||s_c|| ~1e-13 absolute, peaks ~1e-16 relative).
    n: a Python int >= 1 or a traced integer >= 1."""
    import jax.numpy as jnp

    tm = jax.tree_util.tree_map
    sel = lambda c, a, b: tm(lambda u, v: jnp.where(c, u, v), a, b)
    k0, aux0 = jax.eval_shape(lambda y_: field(t, y_, ctx), y)
    zeros = lambda s: tm(lambda a: jnp.zeros(a.shape, a.dtype), s)
    h = jnp.asarray(h)
    dtype = h.dtype
    half = 0.5 * h

    def stage(j, carry):
        base, k_prev, acc, aux_t = carry
        i = j % 4                          # the stage within the step
        ts = t + (j // 4).astype(dtype) * h   # simulate's t + i h of substep i
        a = jnp.where(i == 3, h, half)     # rk4_step's 0.5 h, 0.5 h, h
        y_in = sel(i == 0, base, _axpy(a, k_prev, base))
        t_in = jnp.where(i == 0, ts, ts + a)
        k, aux = field(t_in, y_in, ctx)
        w = jnp.where(i == 3, 1.0, 2.0)    # k4's weight 1 (exact), k2, k3's 2
        acc = sel(i == 0, k, tm(lambda s_, k_: s_ + w * k_, acc, k))
        done = tm(lambda yi, s_: yi + (h / 6.0) * s_, base, acc)
        base = sel(i == 3, done, base)
        aux_t = sel(j == 0, aux, aux_t)
        return base, k, acc, aux_t

    carry = (y, zeros(k0), zeros(k0), zeros(aux0))
    y_n, _, _, aux_t = jax.lax.fori_loop(0, 4 * n, stage, carry)
    return y_n, aux_t


def choose_substeps(dt: float, rho: float, limit: float = ACCURACY_LIMIT) -> int:
    """Smallest number of RK4 substeps per dt with (dt/substeps) rho <= limit."""
    if not (rho > 0 and math.isfinite(rho)):
        return 1
    return max(1, math.ceil(dt * rho / limit - 1e-12))
