"""Coupling gains K_ij and the coupling matrix M_c ((12) and Lemma 1;
docs/equations.md, "The coupling matrix M_c (12) and Lemma 1").

K has shape (p, p, n): K[i, j, l] >= 0 is the l-th diagonal entry of K_ij, the gain with which
robot i (the receiver) is coupled to robot j; K[i, i] = 0.

Because every K_ij is diagonal, M_c = I_np + L_K splits joint by joint into p x p matrices
M_c^(l) = I_p + L^(l); we store those as (n, p, p), factor (invert) them once per gain set and
solve M_c x = y per joint.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._linalg import inv_diag_dominant
from .codes import TOPOLOGIES

__all__ = ["topology_pattern", "coupling_gains", "coupling_difference", "coupling_matrix",
           "coupling_matrix_inverse", "solve_coupled"]


def topology_pattern(topology: str, p: int, master: int = 0, matrix=None) -> np.ndarray:
    """0/1 (or explicit, >= 0) p x p pattern A with A[i, j] the weight of j in robot i's
    references. Zero diagonal.

    all_to_all: every pair; ring: i <-> i+1 mod p; chain: i <-> i+1 without closing;
    master_slave (Remark 1): every slave i != master couples to the master, K_master,j = 0;
    none: p independent tracking controllers; explicit: ``matrix`` (p, p) or (p, p, n).
    """
    A = np.zeros((p, p))
    if topology == "all_to_all":
        A[:] = 1.0
    elif topology == "ring":
        for i in range(p):
            A[i, (i + 1) % p] = A[i, (i - 1) % p] = 1.0
    elif topology == "chain":
        for i in range(p - 1):
            A[i, i + 1] = A[i + 1, i] = 1.0
    elif topology == "master_slave":
        if not 0 <= master < p:
            raise ValueError(f"master index {master} out of range for p = {p}")
        A[:, master] = 1.0
    elif topology == "explicit":
        A = np.array(matrix, dtype=float)
        if A.shape[:2] != (p, p):
            raise ValueError(f"explicit coupling matrix must be ({p}, {p}[, n]), got {A.shape}")
        if np.any(A < 0):
            raise ValueError("explicit coupling matrix has negative entries (Lemma 1 needs K_ij >= 0)")
    elif topology == "none":
        pass
    else:
        raise ValueError(f"unknown topology {topology!r}; choose from {TOPOLOGIES}")
    idx = np.arange(p)
    A[idx, idx] = 0.0
    return A


def coupling_gains(pattern, gain, n: int):
    """K (p, p, n) = gain * pattern, broadcast over joints. ``gain`` is traced (sweepable)."""
    pattern = jnp.asarray(pattern)
    if pattern.ndim == 2:
        pattern = jnp.broadcast_to(pattern[:, :, None], pattern.shape + (n,))
    return gain * pattern


def coupling_difference(K, x):
    """sum_{j != i} K_ij (x_i - x_j) for every i: (p, n). Used by (6), (15), (16) and (9)."""
    return jnp.sum(K, axis=1) * x - jnp.einsum("ijl,jl->il", K, x)


def coupling_matrix(K):
    """Per-joint blocks of M_c (12): (n, p, p), M_c^(l) = I_p + diag(sum_j K_ij) - K_ij."""
    p = K.shape[0]
    Kl = jnp.transpose(K, (2, 0, 1))  # (n, p, p)
    eye = jnp.eye(p, dtype=K.dtype)
    return eye + eye * jnp.sum(Kl, axis=2)[:, :, None] - Kl


def coupling_matrix_inverse(K):
    """(M_c^(l))^-1 for every joint, (n, p, p). M_c is a nonsingular M-matrix for K >= 0
    (Lemma 1) but not symmetric when K_ij != K_ji, so not Cholesky: strictly diagonally
    dominant, so Gauss-Jordan without pivoting is stable (and needs no LAPACK call).
    Computed once per gain set: M_c is constant (docs/sweeps.md, "Things that go wrong",
    item 18)."""
    return inv_diag_dominant(coupling_matrix(K))


def solve_coupled(M_c_inv, y):
    """x with M_c x = y, per joint: y, x (p, n); M_c_inv (n, p, p)."""
    return jnp.einsum("lij,jl->il", M_c_inv, y)
