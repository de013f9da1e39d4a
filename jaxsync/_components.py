"""Component-form primitives: small arrays as nested Python lists of 0-d arrays.

``split`` turns an array of static shape into nested lists (``q[i][k]`` is joint k of robot i)
and ``stack`` back; :func:`solve` is the SPD solve and :func:`cdiff` the coupling difference
on such lists. Under ``vmap`` every 0-d array is a batch vector and all of this is
elementwise. Shared by the component kernel (jaxsync.unrolled), the online metrics
(jaxsync.metrics) and the array-form linear algebra (jaxsync._linalg), which all sit above
this module.
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["split", "stack", "solve", "cdiff"]


def split(a):
    """An array of static shape -> nested lists of 0-d arrays (a 0-d array stays itself)."""
    a = jnp.asarray(a)
    if a.ndim == 0:
        return a
    return [split(a[i]) for i in range(a.shape[0])]


def stack(lst):
    """Inverse of :func:`split`."""
    if isinstance(lst, (list, tuple)):
        return jnp.stack([stack(x) for x in lst])
    return lst


def solve(M, b):
    """M^-1 b for one SPD M (n x n lists), closed form for n = 2, unrolled Cholesky else."""
    n = len(b)
    if n == 1:
        return [b[0] / M[0][0]]
    if n == 2:
        m00, m01, m11 = M[0][0], M[0][1], M[1][1]
        det = m00 * m11 - m01 * m01
        return [(m11 * b[0] - m01 * b[1]) / det, (m00 * b[1] - m01 * b[0]) / det]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        L[j][j] = jnp.sqrt(M[j][j] - sum(L[j][k] * L[j][k] for k in range(j)))
        for i in range(j + 1, n):
            L[i][j] = (M[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    z = [None] * n
    for i in range(n):
        z[i] = (b[i] - sum(L[i][k] * z[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (z[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return x


def cdiff(c, x):
    """sum_{j != i} K_ij (x_i - x_j) = Kbar_i x_i - sum_j K_ij x_j (coupling_difference), for
    x p x n lists; ``c`` holds the coupling in list form (``K`` p x p x n, ``Kbar`` p x n, as
    jaxsync.unrolled.UContext)."""
    p, n = len(x), len(x[0])
    return [[c.Kbar[i][l] * x[i][l] - sum(c.K[i][j][l] * x[j][l] for j in range(p))
             for l in range(n)] for i in range(p)]
