"""Theorem 3 bound formulas shared by the host-side tuning (numpy) and the jittable margin
(jax.numpy): each takes ``xp`` or works on either array type. Equation numbers are the
paper's; the variants are described in docs/bounds.md.
"""
from __future__ import annotations

import numpy as np

from ..codes import THM3_VARIANTS as VARIANTS

__all__ = ["VARIANTS", "check_variant", "coupling_matrix", "mv_entries", "c0_term",
           "mu1_star_formula", "mu2_star_formula", "pd_formula", "eta0_closed_form"]


def check_variant(variant):
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")


def coupling_matrix(K, p: int, xp=np):
    """K -> (p, p) scalar coupling with a zero diagonal.

    None -> zeros; a scalar k -> k on every off-diagonal pair; (p, p) as is; (p, p, n) per-joint
    diagonal entries -> max over joints (= ||K_ij||_2 of the diagonal matrix K_ij)."""
    if K is None:
        return xp.zeros((p, p))
    K = xp.asarray(K)
    if K.ndim == 0:
        K = K * xp.ones((p, p))
    elif K.ndim == 3:
        K = xp.max(K, axis=-1)
    if K.shape != (p, p):
        raise ValueError(f"K must be scalar, (p, p) or (p, p, n) with p={p}, got {K.shape}")
    return K * (1.0 - xp.eye(p, dtype=K.dtype))


def mv_entries(c, K_d, Kc, variant, xp):
    """M12 (39) per robot and the variant-dependent terms s22 (in M22) and s33 (M33 = eta0 (mu2
    + mu1 s33)); shapes (p,)."""
    V = c.V_M
    VC = V * c.C_M
    if variant == "sign_safe":
        br = c.M_M[:, None] * c.C_M[None, :] / c.M_m[None, :] + c.C_M[:, None]
        coup = xp.sum(Kc * br, axis=1)
        M12 = -0.5 * (K_d + VC + 2.0 * V * coup)
        return M12, -2.0 * VC, -2.0 * VC / c.M_m
    br = c.M_m[:, None] * c.C_M[None, :] / c.M_m[None, :] - c.C_M[:, None]
    coup = xp.sum(Kc * br, axis=1)
    M12 = -0.5 * (K_d - VC + 2.0 * V * coup)
    return M12, 2.0 * VC, 2.0 * VC / c.M_M


def c0_term(c, mu1, s22):
    """c0 = M22 + 2 eta0 = M_m mu1 - M_pM/2 + s22 (docs/bounds.md)."""
    return c.M_m * mu1 - 0.5 * c.M_pM + s22


def mu1_star_formula(c, K_d, M12, s22, eta0):
    """mu1*_i of (43) per robot."""
    return (M12**2 / K_d + 2.0 * eta0 + 0.5 * c.M_pM - s22) / c.M_m


def mu2_star_formula(K_d, M12, s33, c0, mu1, eta0):
    """mu2*_i of (44) per robot, and D2 = K_d M22 - M12^2 (> 0 where it is defined)."""
    M22 = c0 - 2.0 * eta0
    D2 = K_d * M22 - M12**2
    return mu1**2 * M12**2 * M22 / (eta0 * D2) - mu1 * s33, D2


def pd_formula(c, mu1, eta0, variant):
    """The PD term of (25) per robot: as printed, or dimensionally corrected."""
    X = eta0 * mu1 + 2.0 * c.V_M * c.C_M * (mu1 + eta0 / c.M_m)
    if variant == "printed":
        return (eta0**2 - X) / c.M_m**2
    return (eta0**2 - c.M_m * X) / c.M_m**2


def eta0_closed_form(K_d, M12, c0, xp):
    """Per-robot eta0*(mu1) = (c0 - b sqrt(c0/K))/2 and the feasible end eta_max (docs/bounds.md)."""
    b = xp.abs(M12)
    c0p = xp.maximum(c0, 0.0)
    return 0.5 * (c0p - b * xp.sqrt(c0p / K_d)), 0.5 * (c0 - M12**2 / K_d)
