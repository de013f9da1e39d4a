"""The paper's Section V gain tuning on the host (numpy/scipy): mu1* of (43), mu2* of (44) at
the chosen mu1, the PD term of (25), each maximised over robots; the least-conservative eta0
and the global optimum over (mu1, eta0). See docs/bounds.md.
"""
from __future__ import annotations

import math

import numpy as np

from .constants import as_numpy_constants
from .formulas import (c0_term, check_variant, coupling_matrix, eta0_closed_form,
                       mu1_star_formula, mu2_star_formula, mv_entries, pd_formula)

__all__ = ["DEFAULT_ETA0", "DEFAULT_MU1_FACTOR", "mv_matrix", "mu1_star", "mu1_inf", "mu2_star",
           "pd_term", "eta0_max", "optimal_eta0", "global_optimum", "tune_gains"]

#: Defaults of the Section V procedure (a x1.1-2 margin on mu1* is suggested; docs/bounds.md).
DEFAULT_ETA0 = 0.02
DEFAULT_MU1_FACTOR = 2.0
#: Relative x-tolerance of the host-side bounded scalar minimisations (scipy 'bounded').
_XATOL_REL = 1e-12


def _prep(constants, K_d, K, variant):
    check_variant(variant)
    c = as_numpy_constants(constants)
    p = c.p
    K_d = np.broadcast_to(np.asarray(K_d, dtype=np.float64), (p,)).copy()
    Kc = coupling_matrix(K, p, np).astype(np.float64)
    M12, s22, s33 = mv_entries(c, K_d, Kc, variant, np)
    return c, K_d, Kc, M12, s22, s33


def mv_matrix(constants, K_d, mu1, mu2, eta0, K=None, variant="printed") -> np.ndarray:
    """M_vi of (37) for every robot, (p, 3, 3), with entries (38)-(41) of ``variant``."""
    c, K_d, Kc, M12, s22, s33 = _prep(constants, K_d, K, variant)
    M22 = c0_term(c, mu1, s22) - 2.0 * eta0
    M33 = eta0 * (mu2 + mu1 * s33)
    z = np.zeros_like(M12)
    return np.stack([np.stack([K_d, M12, mu1 * M12], -1), np.stack([M12, M22, z], -1),
                     np.stack([mu1 * M12, z, M33], -1)], -2)


def mu1_star(constants, K_d, K=None, eta0=DEFAULT_ETA0, variant="printed") -> np.ndarray:
    """mu*_{1,i} of (43) per robot, (p,) [1/s]; the condition (24) is mu1 > max of these."""
    c, K_d, Kc, M12, s22, _ = _prep(constants, K_d, K, variant)
    return mu1_star_formula(c, K_d, M12, s22, eta0)


def mu1_inf(constants, K_d, K=None, variant="printed") -> np.ndarray:
    """mu*_{1,i} in the limit eta0 -> 0, (p,): the smallest mu1 for which some eta0 > 0 works."""
    return mu1_star(constants, K_d, K, 0.0, variant)


def mu2_star(constants, K_d, mu1, K=None, eta0=DEFAULT_ETA0, variant="printed") -> np.ndarray:
    """mu*_{2,i} of (44) at the chosen mu1, (p,) [1/s^2]; +inf where mu1 <= mu*_{1,i} (Delta2
    <= 0, no mu2 makes M_v positive definite)."""
    c, K_d, Kc, M12, s22, s33 = _prep(constants, K_d, K, variant)
    m2, D2 = mu2_star_formula(K_d, M12, s33, c0_term(c, mu1, s22), mu1, eta0)
    return np.where((D2 > 0) & (eta0 > 0), m2, np.inf)


def pd_term(constants, mu1, eta0=DEFAULT_ETA0, variant="printed") -> np.ndarray:
    """PD term of (25) per robot, (p,) [1/s^2]: printed for ``"printed"``, corrected
    (docs/bounds.md, "The PD term of (25)") otherwise."""
    check_variant(variant)
    return pd_formula(as_numpy_constants(constants), mu1, eta0, variant)


def eta0_max(constants, K_d, mu1, K=None, variant="printed") -> float:
    """Upper end of the feasible eta0 interval (0, min_i eta_max,i) at mu1 (mu1 > mu1*(eta0))."""
    c, K_d, Kc, M12, s22, _ = _prep(constants, K_d, K, variant)
    _, emax = eta0_closed_form(K_d, M12, c0_term(c, mu1, s22), np)
    return float(np.min(emax))


def _mu2_required(c, K_d, M12, s22, s33, mu1, eta0, variant):
    """max_i max(mu2*_i, PD_i) at (mu1, eta0); +inf if infeasible. Returns (req, mu2*, pd)."""
    m2, D2 = mu2_star_formula(K_d, M12, s33, c0_term(c, mu1, s22), mu1, eta0)
    m2 = np.where((D2 > 0) & (eta0 > 0), m2, np.inf)
    pd = pd_formula(c, mu1, eta0, variant)
    return float(max(np.max(m2), np.max(pd))), m2, pd


def optimal_eta0(constants, K_d, mu1, K=None, variant="printed") -> dict:
    """Least-conservative eta0 at the chosen mu1 (docs/bounds.md).

    Minimises F(eta0) = max_i max(mu2*_i(eta0), PD_i(eta0)) over (0, min_i eta_max,i). Each
    mu2*_i is quasi-convex with the closed-form minimiser eta0*_i = (c0 - b sqrt(c0/K))/2; F is
    evaluated at those candidates and minimised by bounded scalar minimisation (scipy, Brent),
    and the best point is returned (for identical robots the closed form is exact).

    Returns dict(eta0, mu2 (= F at eta0), method, eta0_max, candidates); eta0 = None and mu2 =
    inf when mu1 <= max_i mu1_inf,i (no feasible eta0).
    """
    from scipy.optimize import minimize_scalar
    c, K_d, Kc, M12, s22, s33 = _prep(constants, K_d, K, variant)
    c0 = c0_term(c, mu1, s22)
    cand, emax = eta0_closed_form(K_d, M12, c0, np)
    hi = float(np.min(emax))
    if not hi > 0:
        return dict(eta0=None, mu2=math.inf, method="infeasible: mu1 <= max mu1_inf",
                    eta0_max=hi, candidates=[])
    F = lambda e: _mu2_required(c, K_d, M12, s22, s33, mu1, e, variant)[0]  # noqa: E731
    best_e, best_f, how = None, math.inf, ""
    for e in cand:
        if 0 < e < hi:
            f = F(float(e))
            if f < best_f:
                best_e, best_f, how = float(e), f, "closed form (docs/bounds.md)"
    if c.p > 1 or best_e is None:
        r = minimize_scalar(F, bounds=(0.0, hi), method="bounded",
                            options={"xatol": _XATOL_REL * hi, "maxiter": 500})
        if r.fun < best_f * (1 - 1e-13):
            best_e, best_f, how = float(r.x), float(r.fun), "bounded scalar minimisation"
    return dict(eta0=best_e, mu2=best_f, method=how, eta0_max=hi,
                candidates=[float(e) for e in cand])


def global_optimum(constants, K_d, K=None, variant="printed", n_grid: int = 161) -> dict:
    """Global minimum of the mu2 requirement over (mu1, eta0) (docs/bounds.md).

    G(mu1) = min_eta0 F(mu1, eta0) (:func:`optimal_eta0`) on mu1 in (max_i mu1_inf,i, inf):
    a log-spaced scan of mu1 = mu1_inf (1 + 10^t), t in [-4, 3], then bounded scalar
    minimisation between the neighbours of the best grid point. Returns dict(mu1, eta0, mu2).
    """
    from scipy.optimize import minimize_scalar
    m_inf = float(np.max(mu1_inf(constants, K_d, K, variant)))
    c, K_d_, *_ = _prep(constants, K_d, K, variant)
    scale = m_inf if m_inf > 0 else float(np.max(K_d_) / np.min(c.M_m))
    base = max(m_inf, 0.0)
    ts = np.linspace(-4.0, 3.0, n_grid)
    G = lambda t: optimal_eta0(constants, K_d, base + scale * 10.0**t, K, variant)["mu2"]  # noqa
    vals = np.array([G(t) for t in ts])
    k = int(np.argmin(vals))
    lo_t, hi_t = ts[max(k - 1, 0)], ts[min(k + 1, n_grid - 1)]
    r = minimize_scalar(G, bounds=(lo_t, hi_t), method="bounded", options={"xatol": 1e-10})
    t = float(r.x) if r.fun <= vals[k] else float(ts[k])
    mu1 = base + scale * 10.0**t
    o = optimal_eta0(constants, K_d, mu1, K, variant)
    return dict(mu1=mu1, eta0=o["eta0"], mu2=o["mu2"], mu1_inf=m_inf,
                method=f"log scan of {n_grid} mu1 values + bounded minimisation; inner: "
                       f"{o['method']}")


def tune_gains(constants, K_d, K=None, variant="printed", eta0=DEFAULT_ETA0,
               mu1=None, mu1_factor=DEFAULT_MU1_FACTOR) -> dict:
    """The Section V procedure (docs/bounds.md) at a fixed eta0.

    mu1 defaults to ``mu1_factor`` x max_i mu1*_i (docs/bounds.md uses 2). Returns per-robot and
    maximal mu1_inf, mu1*, mu2*, PD terms, and the mu2 requirement with which term binds."""
    m1s = mu1_star(constants, K_d, K, eta0, variant)
    m1i = mu1_inf(constants, K_d, K, variant)
    mu1_used = float(mu1_factor * np.max(m1s)) if mu1 is None else float(mu1)
    m2s = mu2_star(constants, K_d, mu1_used, K, eta0, variant)
    pd = pd_term(constants, mu1_used, eta0, variant)
    req = max(float(np.max(m2s)), float(np.max(pd)))
    return dict(eta0=float(eta0), mu1_inf=m1i, mu1_inf_max=float(np.max(m1i)), mu1_star=m1s,
                mu1_star_max=float(np.max(m1s)), mu1=mu1_used,
                mu1_rule="given" if mu1 is not None else f"{mu1_factor:g} x max mu1*",
                mu2_star=m2s, mu2_star_max=float(np.max(m2s)), pd_term=pd,
                pd_term_max=float(np.max(pd)), mu2_required=req,
                mu2_binding="PD term" if np.max(pd) > np.max(m2s) else "mu2*")
