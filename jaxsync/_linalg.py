"""Small dense solves for the n x n inertia matrices.

For n = 2 the closed form is used: ``jnp.linalg.solve`` on 2 x 2 systems was measured 4-5x
slower than component form on CPU (issue 4). Larger n use a Cholesky solve (M is SPD, P1).
"""
from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

__all__ = ["spd_solve", "inertia_ok"]

#: det(M)/trace(M)^n below this counts as a singular inertia matrix (SINGULAR_INERTIA): the
#: smallest eigenvalue relative to the scale of M is then below ~1e-12, so M^-1 loses all digits.
SINGULAR_RTOL = 1e-12


def spd_solve(M, b):
    """x = M^-1 b for one symmetric positive-definite M (n, n) and b (n,)."""
    n = M.shape[-1]
    if n == 1:
        return b / M[..., 0, :]
    if n == 2:
        m00, m01, m11 = M[0, 0], M[0, 1], M[1, 1]
        det = m00 * m11 - m01 * m01
        return jnp.stack([m11 * b[0] - m01 * b[1], m00 * b[1] - m01 * b[0]]) / det
    return cho_solve(cho_factor(M, lower=True), b)


def inertia_ok(M):
    """True when M (n, n) is numerically positive definite: finite and with
    det(M) / (trace(M)/n)^n > SINGULAR_RTOL (a cheap proxy for lambda_min/lambda_max)."""
    n = M.shape[-1]
    tr = jnp.trace(M) / n
    if n == 2:
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    else:
        det = jnp.linalg.det(M)
    ok = jnp.all(jnp.isfinite(M)) & (tr > 0) & (det > SINGULAR_RTOL * tr**n)
    return ok
