"""Small dense linear algebra written out in jnp, with no LAPACK custom calls.

For n = 2 the closed form is used: ``jnp.linalg.solve`` on 2 x 2 systems was measured 4-5x
slower than component form on CPU (docs/sweeps.md, "Why the kernel is written the way it is").
Larger n use an unrolled Cholesky (M is SPD, P1).
LAPACK custom calls (eigvals, inv, cholesky) are also avoided because, run concurrently on
several CPU host devices, they hung the sweep engine (jax 0.10.2, measured: a sharded batch
with ``jnp.linalg.eigvals`` deadlocked in most tries, the same batch without it never).
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["spd_solve", "unrolled_spd_solve", "inertia_ok", "inv_diag_dominant", "spectral_radius"]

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
    return _cholesky_solve(M, b)


def unrolled_spd_solve(M, b):
    """M^-1 b for one SPD M given by components (anything indexable as M[i][j]: nested lists or
    a tile, see jaxsync/backend.py) and b (n components): closed form for n <= 2, unrolled
    Cholesky M = L L^T and two triangular solves otherwise. Returns a list of n components."""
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


def _cholesky_solve(M, b):
    """Unrolled Cholesky on the entries of M (n, n) and b (n,) (n static and small)."""
    n = M.shape[-1]
    return jnp.stack(unrolled_spd_solve([[M[i, j] for j in range(n)] for i in range(n)],
                                        [b[i] for i in range(n)]))


def inv_diag_dominant(A):
    """Inverse of a strictly diagonally dominant (…, m, m) matrix by Gauss-Jordan elimination
    without pivoting (stable for such matrices; M_c is one, Lemma 1). m static and small."""
    m = A.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(m, dtype=A.dtype), A.shape)
    W = jnp.concatenate([A, eye], axis=-1)
    for k in range(m):
        W = W.at[..., k, :].set(W[..., k, :] / W[..., k, k:k + 1])
        for i in range(m):
            if i != k:
                W = W.at[..., i, :].set(W[..., i, :] - W[..., i, k:k + 1] * W[..., k, :])
    return W[..., m:]


#: repeated squarings in :func:`spectral_radius`: rho <= ||J^m||^(1/m) with m = 2^6 = 64
#: overestimates rho by at most cond(V)^(1/64) (V the eigenvectors of J): a few percent.
SPECTRAL_SQUARINGS = 6


def _matmul_fixed_order(A, B):
    """A @ B for small square matrices as a Python-unrolled sum over k of rank-1 products:
    every entry is accumulated k = 0, 1, ... in that order whatever the batch shape. Under
    vmap a matmul becomes a batched dot_general, and a jnp.sum a reduce, whose blocking and
    order XLA picks per batch shape: their rounding then depends on the chunk size (tests B7
    and E1 of docs/reliability.md, "Test catalogue"). Elementwise code does not."""
    acc = A[:, 0:1] * B[0:1, :]
    for k in range(1, A.shape[-1]):
        acc = acc + A[:, k:k + 1] * B[k:k + 1, :]
    return acc


def _row_sum_norm(A):
    """max_i sum_j |A_ij| (the infinity norm), summed j = 0, 1, ... in order (see above)."""
    a = jnp.abs(A)
    rows = a[:, 0]
    for j in range(1, A.shape[-1]):
        rows = rows + a[:, j]
    m = rows[0]
    for i in range(1, A.shape[0]):
        m = jnp.maximum(m, rows[i])
    return m


def spectral_radius(J, squarings: int = SPECTRAL_SQUARINGS):
    """Upper estimate of the spectral radius of J (d, d) by Gelfand's formula,
    rho(J) <= ||J^m||^(1/m), m = 2^squarings, with renormalisation at every squaring so
    nothing overflows. No LAPACK, no reductions whose order depends on the batch shape;
    jit/vmap friendly. A zero J gives 0, a non-finite J NaN."""
    n0 = _row_sum_norm(J)
    safe = jnp.where(n0 > 0, n0, 1.0)
    B = J / safe
    c = jnp.log(safe)
    for _ in range(squarings):
        B = _matmul_fixed_order(B, B)
        nb = _row_sum_norm(B)
        nb_safe = jnp.where(nb > 0, nb, 1.0)
        B = B / nb_safe
        c = 2.0 * c + jnp.log(nb_safe)
    rho = jnp.exp(c / (2.0 ** squarings))
    # J = 0 -> 0; a non-finite J (bad input) -> NaN, not 0 (n0 > 0 is False for NaN).
    return jnp.where(n0 > 0, rho, jnp.where(jnp.isfinite(n0), 0.0, jnp.nan))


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
